"""Real-time factor of the simulator's dynamics at 400 Hz, beside baselines measured in the same run.

    python bench/bench_sim_realtime.py            # ~20 s: 7 repeats of 4 s simulated per case
    python bench/bench_sim_realtime.py --long     # 15 repeats of 30 s simulated
    python bench/bench_sim_realtime.py --duration 10 --repeats 9

Cases, each stepped at dt = 2.5 ms in a plain Python loop on one core:
- full:   sim.dynamics.FullModel, position hold, rigid link, hit every second, fan gusts on;
- full@100Hz: the same stepped with dt = 10 ms (one exact sub-step per controller period);
- paper:  sim.dynamics.PaperModel (the paper's one-axis 4x4 model, exact discretisation);
- numpy:  a bare x = Phi @ x + Gamma @ u loop on 4x4 numpy arrays (what "just use numpy"
          costs per step).
The real-time factor is simulated seconds / wall seconds. Printed: median and p10/p90 over
the repeats, and the full model's median as a ratio of each baseline's. On a shared machine
(other jobs on the 2 cores) the figures are noisy: compare the ratios, not the absolutes.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from sim.dynamics import FullModel, PaperModel  # noqa: E402

DT = 0.0025


def run_full(sim_s: float, dt: float = DT) -> float:
    m = FullModel(payload_kg=2.0)
    m.sigma = 1.0
    m.set_fan([0.5, 0.2], gust_n=0.3, seed=1)
    n = int(round(sim_s / dt))
    hit_every = int(round(1.0 / dt))
    step = m.step
    t0 = time.perf_counter()
    for k in range(n):
        if k % hit_every == 0:
            m.apply_tip_impulse((0.3, -0.2))
        step(dt)
    return time.perf_counter() - t0


def run_full_100hz(sim_s: float) -> float:
    return run_full(sim_s, 0.01)


def run_paper(sim_s: float) -> float:
    m = PaperModel(sigma=1.0)
    n = int(sim_s / DT)
    step = m.step
    t0 = time.perf_counter()
    for k in range(n):
        step(DT, 0.0, 1.0 if k % 400 < 20 else 0.0)
    return time.perf_counter() - t0


def run_numpy(sim_s: float) -> float:
    rng = np.random.default_rng(0)
    phi = np.eye(4) + 1e-3 * rng.normal(size=(4, 4))
    gam = 1e-3 * rng.normal(size=(4, 2))
    x = np.zeros(4)
    u = np.array([0.0, 1.0])
    n = int(sim_s / DT)
    t0 = time.perf_counter()
    for _ in range(n):
        x = phi @ x + gam @ u
    return time.perf_counter() - t0


def measure(fn: Callable[[float], float], sim_s: float, repeats: int) -> list[float]:
    fn(min(sim_s, 0.5))  # warm the caches (matrix exponentials)
    return [sim_s / fn(sim_s) for _ in range(repeats)]


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--long", action="store_true", help="15 repeats of 30 s simulated")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=None)
    a = ap.parse_args()
    sim_s = a.duration or (30.0 if a.long else 4.0)
    repeats = a.repeats or (15 if a.long else 7)
    print(f"dt {DT * 1e3:g} ms (400 Hz), {repeats} repeats x {sim_s:g} s simulated per case, "
          f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores (noisy if others run)")
    cases = (("full", run_full), ("full@100Hz", run_full_100hz), ("paper", run_paper),
             ("numpy 4x4", run_numpy))
    results: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(repeats):  # interleaved, so a burst of load from others hits all cases alike
        for name, fn in cases:
            results[name] += measure(fn, sim_s, 1)
    print(f"{'case':<11} {'median RTF':>11} {'p10':>9} {'p90':>9} {'us/step':>9}")
    for name, v in results.items():
        med = statistics.median(v)
        dt = 0.01 if name.endswith("100Hz") else DT
        print(f"{name:<11} {med:>10.0f}x {pct(v, 10):>8.0f}x {pct(v, 90):>8.0f}x {dt / med * 1e6:>9.2f}")
    full = statistics.median(results["full"])
    for name in ("paper", "numpy 4x4"):
        print(f"full / {name}: {full / statistics.median(results[name]):.2f} "
              f"(the full model costs {statistics.median(results[name]) / full:.1f}x a {name} step)")
    print(f"target >= 1000x real time at 400 Hz: {'met' if full >= 1000 else 'NOT met'} ({full:.0f}x); "
          f"stepped at 100 Hz (same accuracy class, docs/model.md): "
          f"{statistics.median(results['full@100Hz']):.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
