"""UDP floods into the product as a user launches it, while tracking at 1 kHz.

The product and its load as in bench_teleop_latency.py (run + sim, recorder, two dashboard and
one viser client), the leader at `--rate` (1 kHz) with teleop tracking, and the minimal relay
beside it. Then, one port at a time, a flooder process sends `--count` (10^6) datagrams, half
random bytes and half mutated valid packets (bytes flipped, a float replaced by NaN/inf/1e6/3e38,
truncated or extended, the mode or header changed), as fast as it can (at most `--max-time` s),
loopback only:

- leader port: every other datagram from the locked leader's own address (SO_REUSEPORT), the rest
  from a foreign port;
- LiCAS feedback port; MAVLink port (the one the simulated aircraft sends to).

Checked: 0 crashes (the processes stay up, no task restart, the API answers), 0 invalid
references at the follower stub (each one finite, mode 1, playTime in (0, 0.2], every joint
within the A1 limits), rejections counted by reason (the `/api/state` counters' change), and the
relay's latency during each flood against the quiet window before (and the minimal relay's in
the same windows).

    python bench/bench_flood.py --quick            # 2*10^4 per port
    python bench/bench_flood.py                    # 10^6 per port (issue 14)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.harness import (  # noqa: E402
    HERE,
    Flight,
    add_flight_args,
    check,
    clock,
    fmt,
    latency_table,
    log,
    ratio,
    restarts,
    summary,
    teleop_stats,
    udp_drops,
)


def counters(s: dict[str, Any]) -> dict[str, Any]:
    st = teleop_stats(s)
    return {"leader": dict(st.get("leader_rejected") or {}), "feedback": dict(st.get("feedback_rejected") or {}),
            "links": {k: v.get("rejected", 0) for k, v in s["links"].items()}}


def diff(a: dict[str, int], b: dict[str, int]) -> dict[str, int]:
    return {k: b.get(k, 0) - a.get(k, 0) for k in sorted(set(a) | set(b)) if b.get(k, 0) != a.get(k, 0)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=None, help="datagrams per port (default 10^6; --quick 2*10^4)")
    ap.add_argument("--max-time", type=float, default=120.0, help="at most this long per port, s")
    ap.add_argument("--rate", type=float, default=1000.0, help="leader rate, Hz")
    ap.add_argument("--quiet", type=float, default=None, help="seconds of the no-flood window (default 20; --quick 4)")
    ap.add_argument("--ports", default="leader,feedback,mavlink")
    ap.add_argument("--quick", action="store_true")
    add_flight_args(ap)
    a = ap.parse_args()
    count = a.count if a.count is not None else (20000 if a.quick else 10**6)
    quiet = a.quiet if a.quiet is not None else (4.0 if a.quick else 20.0)

    flight = Flight(mavlink_rates=a.mavlink_rates)
    gen, p = flight.gen, flight.product
    rows = []
    report: list[str] = []
    crashes: list[str] = []
    invalid_total = 0
    results: dict[str, dict[str, Any]] = {}
    try:
        flight.start_teleop(a.rate)
        time.sleep(1.0)
        log(f"quiet window: {quiet:g} s")
        res = flight.measure(quiet, "no flood", max(2.0, quiet / 2))
        results["none"] = res
        for n in ("product", "baseline"):
            rows.append(("none", n, summary(res[n]["lat"]), res[n]["sent"], res[n]["dropped"]))
        run_pid = p.run_proc.pid if p.run_proc else None
        for kind in a.ports.split(","):
            port = {"leader": p.leader_port, "feedback": p.feedback_port, "mavlink": p.mavlink_port}[kind]
            s0 = p.state()
            c0, r0 = counters(s0), restarts(s0)
            k0, fw0 = udp_drops(port), teleop_stats(s0).get("forwarded", 0)
            argv = [sys.executable, HERE, "flood", "--kind", kind, "--to", f"127.0.0.1:{port}",
                    "--count", str(count), "--max-time", str(a.max_time)]
            if kind == "leader":
                argv += ["--source-port", str(gen.info["leader_source"])]
            log(f"flooding the {kind} port ({port}) with {count} datagrams")
            gen.call("window", False)
            t0 = clock()
            fl = flight.procs.spawn(f"flood {kind}", argv, stdout=subprocess.PIPE, text=True)
            next_p = t0 + 5
            while fl.poll() is None:
                time.sleep(0.2)
                if clock() >= next_p:
                    pk = gen.call("peek")["product"]
                    log(f"  {kind} flood {clock() - t0:4.0f} s: leader samples {pk.get('got')}/{pk.get('sent')}, "
                        f"p99 {fmt(pk.get('p99', float('nan')))} us")
                    next_p += 5
            out = fl.stdout.read() if fl.stdout else ""
            fres = json.loads(out.strip().splitlines()[-1]) if out.strip() else {"sent": 0, "seconds": 0}
            res = gen.call("end", 0.5)
            results[kind] = res
            for n in ("product", "baseline"):
                rows.append((kind, n, summary(res[n]["lat"]), res[n]["sent"], res[n]["dropped"]))
            time.sleep(1.0)
            alive = p.run_proc is not None and p.run_proc.poll() is None and (p.sim_proc is None or p.sim_proc.poll() is None)
            try:
                s1 = p.state()
            except Exception as exc:  # noqa: BLE001
                crashes.append(f"{kind}: the API does not answer: {exc}")
                break
            if not alive or (p.run_proc and p.run_proc.pid != run_pid):
                crashes.append(f"{kind}: a product process exited")
            r1 = restarts(s1)
            new = {k: v - r0.get(k, 0) for k, v in r1.items() if v - r0.get(k, 0)}
            if new:
                crashes.append(f"{kind}: task restarts {new}")
            c1 = counters(s1)
            kdrops = udp_drops(port) - k0
            fwd = teleop_stats(s1).get("forwarded", 0) - fw0
            invalid_total += res["product"]["invalid"]
            rate = fres["sent"] / fres["seconds"] if fres.get("seconds") else 0.0
            report.append(f"{kind:>8}: sent {fres['sent']} in {fres.get('seconds', 0):.1f} s ({rate / 1e3:.0f}k/s); "
                          f"rejected by reason: leader {diff(c0['leader'], c1['leader']) or '-'}, "
                          f"feedback {diff(c0['feedback'], c1['feedback']) or '-'}, "
                          f"links {diff(c0['links'], c1['links']) or '-'}; dropped by the kernel (socket buffer full) "
                          f"{kdrops}; relay forwarded {fwd} (the leader's {res['product']['sent']} + accepted "
                          f"mutations); invalid references "
                          f"{res['product']['invalid']}; teleop after: {s1['teleop']['state']}")
            log(report[-1])
            if s1["teleop"]["state"] != "tracking":
                log(f"teleop is {s1['teleop']['state']} after the {kind} flood: re-enabling")
                p.enable_teleop()
        print()
        print(f"leader -> follower latency without and during each flood ({count} datagrams per port), "
              f"leader {a.rate:g} Hz; ratios = product / minimal relay in the same window")
        print("(a shared 2-core machine: absolute figures are noisy)")
        print(latency_table(rows))
        print()
        for line in report:
            print(line)
        if invalid_total:
            print("invalid references:", gen.call("invalid_examples")["product"])
        q99 = summary(results["none"]["product"]["lat"])["p99"]
        print()
        print("goal (issue 14):")
        print(check("0 crashes", not crashes, "; ".join(crashes) or "processes up, no restarts, API answering"))
        print(check("0 invalid references forwarded", invalid_total == 0, f"{invalid_total}"))
        for kind in a.ports.split(","):
            if kind in results:
                f99 = summary(results[kind]["product"]["lat"])["p99"]
                r = ratio(f99, q99)
                print(check(f"relay p99 during the {kind} flood within noise (<= 1.5x the quiet one)", r <= 1.5,
                            f"{fmt(f99)} us vs {fmt(q99)} us ({fmt(r, 2)}x); drops {results[kind]['product']['dropped']}"))
        return 0
    except KeyboardInterrupt:
        log("interrupted: cleaning up")
        return 130
    finally:
        flight.close(a.keep)


if __name__ == "__main__":
    sys.exit(main())
