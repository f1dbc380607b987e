"""Real-time factor of the simulator's dynamics at 400 Hz, beside baselines measured in the same run.

    python bench/bench_sim_realtime.py            # ~5 s: 9 repeats of 10 s simulated per case
    python bench/bench_sim_realtime.py --long     # 15 repeats of 60 s simulated (~1 min)
    python bench/bench_sim_realtime.py --wall     # wall-clock instead of CPU time
    python bench/bench_sim_realtime.py --duration 10 --repeats 9

Cases, each stepped at dt = 2.5 ms in a plain Python loop on one core:
- full:   sim.dynamics.FullModel, position hold, rigid link, hit every second, fan gusts on,
          one `step(dt)` call per step;
- full@100Hz: the same stepped with dt = 10 ms (one exact sub-step per controller period);
- many, many@100Hz: the same with `step_many(steps_per_second, dt)` between the hits (the
          headless fast path: no per-call overhead);
- plain, plain@100Hz: the same as full / full@100Hz through `FullModel._substep`, the plain
          per-sub-step code the fast path is tested against (what `step` cost before it);
- paper:  sim.dynamics.PaperModel (the paper's one-axis 4x4 model, exact discretisation);
- numpy:  a bare x = Phi @ x + Gamma @ u loop on 4x4 numpy arrays (what "just use numpy"
          costs per step).
The real-time factor is simulated seconds / seconds: of CPU time of this process (default,
"on one core", steadier on a shared machine) or, with --wall, of wall time. Printed: median and
p10/p90 over the repeats, and the full model's medians as ratios of the baselines'. On a shared
machine (other jobs on the 2 cores) the figures are noisy: compare the ratios, not the absolutes.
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

from groundstation.sim.dynamics import FullModel, PaperModel  # noqa: E402

DT = 0.0025


CLOCK: Callable[[], float] = time.process_time  # --wall: time.perf_counter


def _model(plain: bool) -> FullModel:
    m = FullModel(payload_kg=2.0)
    m._reference = plain  # the plain per-sub-step code (the baseline the fast path replaced)
    m.sigma = 1.0
    m.set_fan([0.5, 0.2], gust_n=0.3, seed=1)
    return m


def run_full(sim_s: float, dt: float = DT, plain: bool = False) -> float:
    m = _model(plain)
    n = int(round(sim_s / dt))
    hit_every = int(round(1.0 / dt))
    step = m.step
    t0 = CLOCK()
    for k in range(n):
        if k % hit_every == 0:
            m.apply_tip_impulse((0.3, -0.2))
        step(dt)
    return CLOCK() - t0


def run_many(sim_s: float, dt: float = DT) -> float:
    m = _model(False)
    n = int(round(sim_s / dt))
    hit_every = int(round(1.0 / dt))
    t0 = CLOCK()
    for k in range(0, n, hit_every):
        m.apply_tip_impulse((0.3, -0.2))
        m.step_many(min(hit_every, n - k), dt)
    return CLOCK() - t0


def run_paper(sim_s: float) -> float:
    m = PaperModel(sigma=1.0)
    n = int(sim_s / DT)
    step = m.step
    t0 = CLOCK()
    for k in range(n):
        step(DT, 0.0, 1.0 if k % 400 < 20 else 0.0)
    return CLOCK() - t0


def run_numpy(sim_s: float) -> float:
    rng = np.random.default_rng(0)
    phi = np.eye(4) + 1e-3 * rng.normal(size=(4, 4))
    gam = 1e-3 * rng.normal(size=(4, 2))
    x = np.zeros(4)
    u = np.array([0.0, 1.0])
    n = int(sim_s / DT)
    t0 = CLOCK()
    for _ in range(n):
        x = phi @ x + gam @ u
    return CLOCK() - t0


def measure(fn: Callable[[float], float], sim_s: float, repeats: int) -> list[float]:
    fn(min(sim_s, 0.5))  # warm the caches (matrix exponentials)
    return [sim_s / fn(sim_s) for _ in range(repeats)]


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--long", action="store_true", help="15 repeats of 60 s simulated")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--wall", action="store_true", help="wall time instead of this process's CPU time")
    a = ap.parse_args()
    global CLOCK
    if a.wall:
        CLOCK = time.perf_counter
    sim_s = a.duration or (60.0 if a.long else 10.0)
    repeats = a.repeats or (15 if a.long else 9)
    print(f"dt {DT * 1e3:g} ms (400 Hz), {repeats} repeats x {sim_s:g} s simulated per case, "
          f"{'wall' if a.wall else 'CPU'} time, load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} cores (noisy if others run)")
    cases: tuple[tuple[str, Callable[[float], float]], ...] = (
        ("full", run_full), ("full@100Hz", lambda s: run_full(s, 0.01)),
        ("many", run_many), ("many@100Hz", lambda s: run_many(s, 0.01)),
        ("plain", lambda s: run_full(s, DT, plain=True)),
        ("plain@100Hz", lambda s: run_full(s, 0.01, plain=True)),
        ("paper", run_paper), ("numpy 4x4", run_numpy))
    results: dict[str, list[float]] = {name: [] for name, _ in cases}
    for _ in range(repeats):  # interleaved, so a burst of load from others hits all cases alike
        for name, fn in cases:
            results[name] += measure(fn, sim_s, 1)
    print(f"{'case':<12} {'median RTF':>11} {'p10':>9} {'p90':>9} {'us/step':>9}")
    med = {name: statistics.median(v) for name, v in results.items()}
    for name, v in results.items():
        dt = 0.01 if name.endswith("100Hz") else DT
        print(f"{name:<12} {med[name]:>10.0f}x {pct(v, 10):>8.0f}x {pct(v, 90):>8.0f}x "
              f"{dt / med[name] * 1e6:>9.2f}")
    for fast, base in (("full", "plain"), ("full@100Hz", "plain@100Hz"), ("many", "plain"),
                       ("many@100Hz", "plain@100Hz"), ("full", "paper"), ("full", "numpy 4x4")):
        print(f"{fast} / {base}: {med[fast] / med[base]:.2f}x as fast")
    for name in ("full", "many", "full@100Hz", "many@100Hz"):
        print(f"target >= 1000x real time, {name}: {'met' if med[name] >= 1000 else 'NOT met'} "
              f"({med[name]:.0f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
