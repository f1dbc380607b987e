"""Soak: 30 minutes at 1 kHz through the product as a user launches it.

`groundstation run` (embedded broker, viser, recorder on) and `groundstation sim` (the simulated
aircraft) as processes, one dashboard `/ws` client (`--viser` adds a viser client), the leader
streaming at `--rate` (1 kHz) with teleop tracking (enabled through the API) and the follower stub
replying at 100 Hz (bench/harness.py). Recorded:

- drops: leader samples never forwarded to the follower (and invalid references, if any);
- the latency histogram over the whole soak (p50/p99/p99.9/max);
- RSS of every product process (run, sim and any child) every `--sample` s: at warm-up (5 min,
  or a third of a shorter run), at the end, and the least-squares slope after warm-up in MB
  per 10 minutes;
- task restarts (`/api/state` tasks) and teleop holds;
- the recording's size, and whether the product's own reader (`groundstation export --list`)
  reads it after a clean stop.

Goal (issue 14): 0 drops, RSS growth < 1 MB / 10 min, no restarts.

    python bench/soak.py                    # 30 min
    python bench/soak.py --duration 120     # a quick check
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.harness import (  # noqa: E402
    Flight,
    add_flight_args,
    check,
    clock,
    fmt,
    hist_summary,
    log,
    read_recording,
    restarts,
    rss_mb,
    teleop_stats,
)


def slope_mb_per_10min(series: list[tuple[float, float]]) -> float:
    """Least-squares slope of (t s, MB) in MB per 10 min."""
    if len(series) < 3:
        return math.nan
    n = len(series)
    mt = sum(t for t, _ in series) / n
    mv = sum(v for _, v in series) / n
    den = sum((t - mt) ** 2 for t, _ in series)
    if den == 0:
        return math.nan
    return sum((t - mt) * (v - mv) for t, v in series) / den * 600.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=1800.0, help="seconds (default 1800)")
    ap.add_argument("--rate", type=float, default=1000.0, help="leader rate, Hz")
    ap.add_argument("--sample", type=float, default=10.0, help="seconds between RSS samples")
    ap.add_argument("--progress", type=float, default=30.0, help="seconds between progress lines")
    ap.add_argument("--viser", action="store_true", help="also a viser client")
    add_flight_args(ap)
    a = ap.parse_args()
    warm = min(300.0, a.duration / 3.0)

    flight = Flight(baseline=None, dashboards=1, viser=1 if a.viser else 0, mavlink_rates=a.mavlink_rates)
    gen, p = flight.gen, flight.product
    try:
        flight.start_teleop(a.rate)
        time.sleep(2.0)
        s0 = p.state()
        st0 = teleop_stats(s0)
        gen.call("count_from")
        t0 = clock()
        rss: dict[str, list[tuple[float, float]]] = {}
        next_sample = t0
        next_progress = t0 + a.progress
        log(f"soak: {a.duration:g} s at {a.rate:g} Hz; RSS every {a.sample:g} s, warm-up {warm:g} s")
        while True:
            now = clock()
            el = now - t0
            if el >= a.duration:
                break
            if now >= next_sample:
                for pid, name in p.pids().items():
                    v = rss_mb(pid)
                    if v is not None:
                        rss.setdefault(f"{name} ({pid})", []).append((el, v))
                next_sample += a.sample
            if now >= next_progress:
                c = gen.call("counters")["product"]
                hs = hist_summary(c["hist"])
                st = p.state()
                mem = ", ".join(f"{k.split(' ')[0]} {v[-1][1]:.0f} MB" for k, v in rss.items() if v)
                log(f"soak {el:6.0f}/{a.duration:.0f} s: sent {c['sent']}, forwarded {c['matched']}, "
                    f"never forwarded {c['expired']}, p99 {fmt(hs['p99'])} us, max {fmt(hs['max'])} us; "
                    f"teleop {st['teleop']['state']}; RSS {mem}; {flight.clients.line()}")
                next_progress += a.progress
            time.sleep(max(0.0, min(next_sample, next_progress, t0 + a.duration) - clock()))
        s1 = p.state()
        gen.call("rate", 0)  # stop the leader; let the last samples arrive
        time.sleep(0.5)
        c = gen.call("counters")["product"]
        st1 = teleop_stats(s1)
        invalid = gen.call("peek")["product"]["invalid"]
        rec = p.recording()
        rec_size = os.path.getsize(rec) if rec else 0
        log("stopping the product (SIGINT, as Ctrl-C) to read its recording")
        codes = p.stop()
        readable, detail = read_recording(rec) if rec else (False, "no recording")
        drops = c["sent"] - c["matched"]
        hs = hist_summary(c["hist"])
        print()
        print(f"soak {a.duration:g} s at {a.rate:g} Hz through groundstation run + sim (recorder on, "
              f"1 dashboard{' + 1 viser' if a.viser else ''} client); shared 2-core machine")
        print(f"leader samples {c['sent']}, forwarded {c['matched']}, drops {drops}, invalid references "
              f"{sum(invalid.values()) if invalid else 0}")
        print(f"latency over the soak: p50 {fmt(hs['p50'])} us, p99 {fmt(hs['p99'])} us, "
              f"p99.9 {fmt(hs['p99.9'])} us, max {fmt(hs['max'])} us")
        print(f"teleop holds during the soak: {st1.get('holds', 0) - st0.get('holds', 0)}; "
              f"state at the end {s1['teleop']['state']}")
        worst = 0.0
        print(f"{'process':>40} {'warm-up MB':>10} {'end MB':>8} {'slope MB/10 min':>16}")
        for name, series in rss.items():
            after = [x for x in series if x[0] >= warm]
            at_warm = after[0][1] if after else math.nan
            sl = slope_mb_per_10min(after)
            if math.isfinite(sl):
                worst = max(worst, sl)
            print(f"{name[:40]:>40} {fmt(at_warm, 1):>10} {fmt(series[-1][1], 1):>8} {fmt(sl, 2):>16}")
        r0, r1 = restarts(s0), restarts(s1)
        new = {k: v - r0.get(k, 0) for k, v in r1.items() if v - r0.get(k, 0)}
        print(f"task restarts during the soak: {new or 'none'}")
        print(f"recording {rec}: {rec_size / 1e6:.1f} MB; readable by `groundstation export --list`: "
              f"{'yes' if readable else 'NO'} ({detail}); exit codes {codes}"
              + (" (-9: did not stop within 30 s of SIGINT, killed)" if -9 in codes.values() else ""))
        print()
        print("goal (issue 14):")
        checks = [("0 drops", drops == 0, f"{drops}"),
                  ("RSS growth < 1 MB / 10 min", worst < 1.0, f"worst {fmt(worst, 2)} MB / 10 min"
                   + (" (run shorter than 15 min: slope is noisy)" if a.duration < 900 else "")),
                  ("no restarts", not new, f"{new or 'none'}"),
                  ("recording readable", readable, detail)]
        for label, ok, d in checks:
            print(check(label, bool(ok), d))
        print(f"overall: {'PASS' if all(x[1] for x in checks) else 'FAIL'}")
        return 0
    except KeyboardInterrupt:
        log("interrupted: cleaning up")
        return 130
    finally:
        flight.close(a.keep)


if __name__ == "__main__":
    sys.exit(main())
