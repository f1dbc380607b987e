"""Leader -> follower latency through the product as a user launches it, beside a minimal relay.

The product: `groundstation run` (embedded MQTT broker, viser 3D view, recorder on, HTTP API) and
`groundstation sim` (the simulated aircraft: MAVLink at ArduPilot rates, mocap at 100 Hz, the VSL
at 25 Hz), as processes; two dashboard `/ws` clients and one viser client reading every message.
Teleop is enabled through `POST /api/teleop/enable` (aligning, then tracking).

A load-generator process (bench/harness.py) plays the AC1 leader and the LiCAS follower: each
leader sample (ECI mode 1, its `timeStamp` = a sequence number, which the relay passes through)
goes both to the ground station's leader port and to a minimal asyncio UDP relay (the baseline,
its own process), in alternating order, so both are measured in the same windows under the same
load. The follower stub replies with 100 Hz feedback and checks every reference it receives.
Latency = follower receive - leader send, one monotonic clock. Drops: samples sent in the
window and never received.

Goal (issue 11): at every rate, 0 drops, p99 <= 1.5x and p99.9 <= 3x the minimal relay's, max < 5 ms.

    python bench/bench_teleop_latency.py --quick             # ~1 min: 5 s per rate
    python bench/bench_teleop_latency.py                     # 60 s per rate (the full figure)
    python bench/bench_teleop_latency.py --rates 1000 --duration 60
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
    teleop_stats,
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="100,500,1000", help="leader rates, Hz (default 100,500,1000)")
    ap.add_argument("--duration", type=float, default=None, help="measured seconds per rate (default 60)")
    ap.add_argument("--warmup", type=float, default=None, help="unmeasured seconds after each rate change (default 3)")
    ap.add_argument("--quick", action="store_true", help="5 s per rate, 1 s warm-up: checks the bench works")
    ap.add_argument("--no-record", action="store_true", help="recorder off (to see its share)")
    ap.add_argument("--progress", type=float, default=5.0, help="seconds between progress lines")
    add_flight_args(ap)
    a = ap.parse_args()
    duration = a.duration if a.duration is not None else (5.0 if a.quick else 60.0)
    warmup = a.warmup if a.warmup is not None else (1.0 if a.quick else 3.0)
    rates = [float(r) for r in a.rates.split(",")]

    flight = Flight(record=not a.no_record, mavlink_rates=a.mavlink_rates,
                    extra_config=settings_toml(a.set))
    try:
        p = flight.product
        flight.start_teleop(rates[0])
        s0 = p.state()
        st0 = teleop_stats(s0)
        log("product processes: " + ", ".join(f"{name} ({pid})" for pid, name in p.pids().items()))
        rows = []
        results = {}
        for rate in rates:
            flight.gen.call("rate", rate)
            log(f"leader at {rate:g} Hz: {warmup:g} s warm-up, then {duration:g} s measured")
            time.sleep(warmup)
            res = flight.measure(duration, f"{rate:g} Hz", a.progress)
            results[rate] = res
            state = p.state()["teleop"]["state"]
            for name in ("product", "baseline"):
                r = res[name]
                rows.append((f"{rate:g} Hz", name, summary(r["lat"]), r["sent"], r["dropped"]))
            log(f"{rate:g} Hz done: teleop {state}, product dropped {res['product']['dropped']}, "
                f"invalid references {res['product']['invalid']}")
        s1 = p.state()
        st1 = teleop_stats(s1)
        print()
        print("leader -> follower latency, product (groundstation run + sim, recorder "
              f"{'off' if a.no_record else 'on'}, 2 dashboard + 1 viser clients) vs minimal asyncio relay, "
              f"same windows; ratios = product / baseline")
        print("(a shared 2-core machine: absolute figures are noisy; compare the ratios within one run)")
        print(latency_table(rows))
        print()
        print("goal (issue 11):")
        ok_all = True
        for rate in rates:
            pr, br = summary(results[rate]["product"]["lat"]), summary(results[rate]["baseline"]["lat"])
            drops = results[rate]["product"]["dropped"]
            r99, r999 = ratio(pr["p99"], br["p99"]), ratio(pr["p99.9"], br["p99.9"])
            checks = [(f"{rate:g} Hz p99 <= 1.5x", r99 <= 1.5, f"{fmt(r99, 2)}x"),
                      (f"{rate:g} Hz p99.9 <= 3x", r999 <= 3.0, f"{fmt(r999, 2)}x"),
                      (f"{rate:g} Hz max < 5 ms", pr["max"] < 5000, f"{fmt(pr['max'])} us"),
                      (f"{rate:g} Hz 0 drops", drops == 0, f"{drops} of {results[rate]['product']['sent']}")]
            for label, ok, detail in checks:
                ok_all &= bool(ok)
                print(check(label, bool(ok), detail))
        invalid = sum(results[r]["product"]["invalid"] for r in rates)
        print(f"product: references received {sum(results[r]['product']['refs'] for r in rates)}, invalid {invalid}; "
              f"teleop_stats forwarded {st1.get('forwarded', '?')}, holds +{st1.get('holds', 0) - st0.get('holds', 0)}, "
              f"leader_rejected {st1.get('leader_rejected')}, send_errors {st1.get('send_errors')}; "
              f"task restarts {restarts(s1) or 'none'}")
        print(main_loop_line(s1))
        health = s1.get("health") or {}
        if health:
            print(f"product health: {health}")
        print(f"clients: {flight.clients.line()}; MAVLink link {s1['links']['mavlink']['rate_hz']:.0f} msg/s, "
              f"mocap {s1['links']['mocap']['rate_hz']:.0f} Hz, VSL {s1['links']['vsl']['rate_hz']:.0f} Hz")
        rec = p.recording()
        if rec:
            print(f"recording {rec}: {os.path.getsize(rec) / 1e6:.1f} MB so far")
        print(f"overall: {'PASS' if ok_all else 'FAIL'}")
        return 0
    except KeyboardInterrupt:
        log("interrupted: cleaning up")
        return 130
    finally:
        flight.close(a.keep)


if __name__ == "__main__":
    sys.exit(main())
