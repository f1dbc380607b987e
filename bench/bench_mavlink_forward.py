"""`--mavlink-out` forwarding latency of the product as a user launches it, beside a minimal forwarder.

The product and its load as in bench_teleop_latency.py: `groundstation run` (embedded broker,
viser, recorder on) with `--mavlink-out udpout:<bench>`, `groundstation sim` (the simulated
aircraft at ArduPilot rates, as the ground station requests them), two dashboard clients and one
viser client, and the leader streaming at `--leader-hz` (1 kHz by default) with teleop tracking.

The aircraft's MAVLink goes through a tap in the load-generator process (bench/harness.py): each
datagram is sent on to the ground station's MAVLink port and to a minimal asyncio UDP forwarder
(the baseline, its own process), in alternating order; the ground station's replies (stream
requests, heartbeats) go back to the aircraft. Latency = the forwarded copy's arrival at the
second-GCS socket - the tap's send, one monotonic clock, matched by the datagram's bytes.

Goal (issue 11): p99 <= 1.5x the minimal forwarder's, p99.9 < 2 ms.

    python bench/bench_mavlink_forward.py --quick      # ~30 s
    python bench/bench_mavlink_forward.py              # 60 s measured
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.harness import (  # noqa: E402
    Flight,
    add_flight_args,
    check,
    fmt,
    latency_table,
    log,
    main_loop_line,
    ratio,
    restarts,
    settings_toml,
    summary,
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=None, help="measured seconds (default 60; --quick 8)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--leader-hz", type=float, default=1000.0, help="teleop leader rate during the run (0: off)")
    ap.add_argument("--progress", type=float, default=5.0)
    add_flight_args(ap)
    a = ap.parse_args()
    duration = a.duration if a.duration is not None else (8.0 if a.quick else 60.0)

    flight = Flight(baseline="mavfwd", mavlink_rates=a.mavlink_rates,
                    extra_config=settings_toml(a.set))
    try:
        p = flight.product
        if a.leader_hz > 0:
            flight.start_teleop(a.leader_hz)
        time.sleep(1.0 if a.quick else 3.0)  # the stream rates the ground station requested settle
        log(f"measuring MAVLink forwarding for {duration:g} s")
        res = flight.measure(duration, "mavlink", a.progress)
        tap = res["tap"]
        s = p.state()
        rows = [("mavlink", n, summary(tap[n]["lat"]), tap[n]["sent"], tap[n]["dropped"]) for n in ("product", "baseline")]
        print()
        print(f"aircraft datagram -> forwarded copy, product (`--mavlink-out`, under flight load, leader "
              f"{a.leader_hz:g} Hz) vs minimal asyncio forwarder, same datagrams; ratios = product / baseline")
        print("(a shared 2-core machine: absolute figures are noisy; compare the ratios within one run)")
        print(latency_table(rows))
        pr, br = summary(tap["product"]["lat"]), summary(tap["baseline"]["lat"])
        r99 = ratio(pr["p99"], br["p99"])
        print()
        print("goal (issue 11):")
        checks = [("p99 <= 1.5x", r99 <= 1.5, f"{fmt(r99, 2)}x"),
                  ("p99.9 < 2 ms", pr["p99.9"] < 2000, f"{fmt(pr['p99.9'])} us"),
                  ("0 drops", tap["product"]["dropped"] == 0, f"{tap['product']['dropped']} of {tap['product']['sent']}")]
        for label, ok, detail in checks:
            print(check(label, bool(ok), detail))
        msgs = tap["product"]["sent"] / duration
        if a.leader_hz > 0:
            lead = res["product"]
            ls = summary(lead["lat"])
            print(f"teleop during the run: {lead['sent']} samples, dropped {lead['dropped']}, "
                  f"p99 {fmt(ls['p99'])} us, max {fmt(ls['max'])} us")
        print(f"aircraft stream {msgs:.0f} datagrams/s; MAVLink link {s['links']['mavlink']['rate_hz']:.0f} msg/s, "
              f"rejected {s['links']['mavlink']['rejected']}; clients: {flight.clients.line()}; "
              f"task restarts {restarts(s) or 'none'}")
        print(main_loop_line(s))
        print(f"overall: {'PASS' if all(c[1] for c in checks) else 'FAIL'}")
        return 0
    except KeyboardInterrupt:
        log("interrupted: cleaning up")
        return 130
    finally:
        flight.close(a.keep)


if __name__ == "__main__":
    sys.exit(main())
