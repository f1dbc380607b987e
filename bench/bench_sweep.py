"""Runs per second of the sweep's vectorised path against the plain per-run path, same run.

    python bench/bench_sweep.py             # N = 1, 10, 100, 1000, 5000 (~2 min on a loaded 2-core machine)
    python bench/bench_sweep.py --quick     # N = 1, 10, 100, fewer serial runs (~30 s)
    python bench/bench_sweep.py --sizes 2000 --serial-runs 8

The scenario is the pick-and-place (`groundstation.sweep.scenarios`), the four policies in turn,
seeds 0..N-1, in this process on one core. For each N: the vectorised batch of N runs
(`groundstation.sweep.vector.run_batch`, wall time of one batch, median of --repeats) and, in
the same run right before it, the plain path (`Flight`: one FullModel per run, stepped at 10 ms)
on min(N, --serial-runs) of the same runs, whose rate does not depend on N. Printed: runs/s of
each and the ratio vectorised / serial, with the load average (other jobs on the machine slow
both; compare the ratios). CPU time of this process is printed too: steadier than wall time
when the machine is shared.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.sweep.scenarios import POLICIES, Flight, RunParams  # noqa: E402
from groundstation.sweep.vector import run_batch  # noqa: E402


def runs(n: int) -> list[RunParams]:
    return [RunParams(policy=POLICIES[i % len(POLICIES)], seed=i) for i in range(n)]


def timed(fn: object) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()  # type: ignore[operator]
    return time.perf_counter() - w, time.process_time() - c


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1, 10, 100 and 4 serial runs per N")
    ap.add_argument("--sizes", type=int, nargs="+", help="batch sizes (default 1 10 100 1000 5000)")
    ap.add_argument("--serial-runs", type=int, default=None, help="plain-path runs per N (default 12, quick 4)")
    ap.add_argument("--repeats", type=int, default=1, help="batches per N (median)")
    args = ap.parse_args(argv)
    # 5000: the sweep's default batch
    sizes = args.sizes or ([1, 10, 100] if args.quick else [1, 10, 100, 1000, 5000])
    serial_n = args.serial_runs or (4 if args.quick else 12)
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"({os.cpu_count()} cores)")
    print(f"{'N':>6} {'serial runs/s':>14} {'vector runs/s':>14} {'ratio':>7} {'ratio (CPU)':>12}")
    for n in sizes:
        rs = runs(n)
        ser = rs[:min(n, serial_n)]
        sw, sc_ = timed(lambda: [Flight(p).fly() for p in ser])  # noqa: B023
        walls, cpus = [], []
        for _ in range(args.repeats):
            w, c = timed(lambda: run_batch(rs))  # noqa: B023
            walls.append(w)
            cpus.append(c)
        vw, vc = statistics.median(walls), statistics.median(cpus)
        s_rate, v_rate = len(ser) / sw, n / vw
        print(f"{n:>6} {s_rate:>14.1f} {v_rate:>14.1f} {v_rate / s_rate:>6.1f}x "
              f"{(n / vc) / (len(ser) / sc_):>11.1f}x", flush=True)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
