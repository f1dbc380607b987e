"""Flexible only, rigid only, operator-combined and the scheduler on the pick-and-place scenario.

Headless and reproducible: the simulator's `groundstation.sim.dynamics.FullModel` stepped as fast as the
machine allows, the scheduler's pure `StiffnessPolicy` deciding (exactly the code the ground
station runs), no sockets. Produces the table of docs/comparison.md:

    python examples/compare_policies.py              # 5 seeds per strategy (~1 min)
    python examples/compare_policies.py --seeds 10 --csv runs.csv

The scenario (VSL standalone, as the paper's): hover at A, descend so the tip enters the box,
align for 5 s while the pilot nudges the position and the tip touches the box (small random
impulses), lift the 2 kg box, fly 3 m to B, descend; the box's edge hits the case (a 2-3 N s
blow at the tip, the paper's LiCAS collision test), release. A random gust (fans) blows
throughout. Each seed draws the nudges, the contacts and the gust.

The VSL is modelled as a sigma ramp at 1/7.8 per second (the paper's measured transition); a
strategy that waits for the link (combined, scheduler) waits for the measured sigma.
"""

from __future__ import annotations

import argparse
import csv
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.scheduler.service import Inputs, SchedulerSettings, StiffnessPolicy, Target  # noqa: E402
from groundstation.sim.dynamics import FullModel  # noqa: E402

DT = 0.01
POLICY_HZ = 20
TRANSITION_S = 7.8
A: tuple[float, float] = (0.0, 0.0)
B: tuple[float, float] = (3.0, 0.0)
CRUISE_Z, WORK_Z = 2.0, 1.5
BOX_KG = 2.0
STRATEGIES = ("flexible", "rigid", "combined", "scheduler")


@dataclass
class Run:
    strategy: str
    seed: int
    tip_osc_pickup_m: float  # RMS of the tip's horizontal motion relative to the UAV, at pick-up
    alpha_rms_pickup_deg: float
    tilt_rms_transit_deg: float  # UAV attitude deviation in transit
    tilt_max_transit_deg: float
    tilt_max_upset_deg: float  # UAV attitude after a blow at the tip over the release point
    tilt_rms_upset_deg: float  # ... RMS over the 8 s after it
    task_time_s: float
    switches: int


class Flight:
    """One pick-and-place of one strategy with one seed."""

    def __init__(self, strategy: str, seed: int) -> None:
        self.strategy = strategy
        self.rng = np.random.default_rng(seed)
        self.m = FullModel(payload_kg=0.0, start="air")
        self.m.position_setpoint = np.array([A[0], A[1], CRUISE_Z])
        self.m.set_fan([0.0, 0.4, 0.0], gust_n=float(self.rng.uniform(0.5, 1.2)),
                       gust_hz=float(self.rng.uniform(0.3, 0.8)), seed=seed)
        self.sigma_target = 1.0 if strategy == "rigid" else 0.0
        self.m.sigma = self.sigma_target
        self.policy = (StiffnessPolicy(SchedulerSettings(policy="combined", enabled=True),
                                       [Target("pickup", *A, 0.0, 0.6), Target("release", *B, 0.0, 0.6)])
                       if strategy == "scheduler" else None)
        self.k = 0
        self.window: dict[str, list[tuple[float, float, float]]] = {}  # label -> (tip_rel_x, tip_rel_y, alpha)
        self.tilts: dict[str, list[float]] = {}
        self.label: str | None = None
        self.switches = 0

    # ------------------------------------------------------------ the world

    def step(self) -> None:
        m = self.m
        rate = DT / TRANSITION_S
        m.sigma = m.sigma + max(-rate, min(rate, self.sigma_target - m.sigma))
        m.step(DT)
        self.k += 1
        if self.policy is not None and self.k % (100 // POLICY_HZ) == 0:
            d = self.policy.step(Inputs(
                t=m.t, attitude=(float(m.attitude[0]), float(m.attitude[1])),
                alpha=(float(m.alpha[0]), float(m.alpha[1])),
                alpha_dot=(float(m.alpha_dot[0]), float(m.alpha_dot[1])),
                load_n=float(m.link_tension_n()), position=tuple(m.position.tolist()),  # type: ignore[arg-type]
                sigma=m.sigma))
            if d is not None:
                self.sigma_target = 1.0 if d.mode == "rigid" else 0.0
                self.switches += 1
        if self.label is not None:
            rel = m.tip_position() - m.position
            self.window.setdefault(self.label, []).append(
                (float(rel[0]), float(rel[1]), float(math.hypot(*m.alpha))))
            self.tilts.setdefault(self.label, []).append(float(math.hypot(m.attitude[0], m.attitude[1])))

    def run_for(self, seconds: float) -> None:
        for _ in range(int(round(seconds / DT))):
            self.step()

    def goto(self, x: float, y: float, z: float, tol: float = 0.1, timeout_s: float = 60.0) -> None:
        self.m.position_setpoint = np.array([x, y, z])
        t_end = self.m.t + timeout_s
        while self.m.t < t_end:
            self.step()
            if (np.linalg.norm(self.m.position - self.m.position_setpoint) < tol
                    and np.linalg.norm(self.m.velocity) < 0.15):
                return

    def wait_sigma(self, low: float, high: float, timeout_s: float = 30.0) -> None:
        t_end = self.m.t + timeout_s
        while self.m.t < t_end and not (low <= self.m.sigma <= high):
            self.step()

    def operator(self, mode: str, phase: str | None = None) -> None:
        """The step's stiffness: the operator switches (combined), or the mission tells the
        scheduler its phase; either way the pilot waits for the link before moving on."""
        if self.strategy == "combined":
            self.sigma_target = 1.0 if mode == "rigid" else 0.0
            self.switches += 1
        elif self.strategy == "scheduler":
            assert self.policy is not None
            self.policy.set_phase(phase)  # None: the target points decide
        else:
            return
        self.wait_sigma(0.95, 1.0) if mode == "rigid" else self.wait_sigma(0.0, 0.05)

    # ------------------------------------------------------------ the task

    def pickup_window(self, seconds: float) -> None:
        """Aligning the tip with the box: pilot nudges and light contacts."""
        base = self.m.position_setpoint.copy()
        t_end = self.m.t + seconds
        while self.m.t < t_end:
            nudge = self.rng.normal(0.0, 0.04, 2)
            self.m.position_setpoint = np.array([base[0] + nudge[0], base[1] + nudge[1], base[2]])
            if self.rng.random() < 0.5:
                self.m.apply_tip_impulse(self.rng.normal(0.0, 0.4, 2))
            self.run_for(1.0)
        self.m.position_setpoint = base

    def fly(self) -> Run:
        self.run_for(2.0)
        t0 = self.m.t
        self.goto(*A, CRUISE_Z)
        self.operator("rigid")
        self.goto(*A, WORK_Z)
        self.label = "pickup"
        self.pickup_window(5.0)
        self.label = None
        self.m.payload_kg = BOX_KG
        self.goto(*A, CRUISE_Z)
        self.operator("flexible", "transit")
        self.label = "transit"
        self.goto(*B, CRUISE_Z, tol=0.15)
        self.label = None
        self.operator("rigid", None)
        self.goto(*B, WORK_Z)
        self.run_for(2.0)
        # The box's edge hits the case (the paper's LiCAS collision test): a blow at the tip.
        self.m.apply_tip_impulse([float(self.rng.uniform(2.0, 3.0)), float(self.rng.normal(0, 0.5))])
        self.label = "upset"
        self.run_for(8.0)
        self.label = None
        self.m.payload_kg = 0.0
        self.goto(*B, CRUISE_Z)
        task = self.m.t - t0
        pick = np.array(self.window.get("pickup", [(0.0, 0.0, 0.0)]))
        rel = pick[:, :2] - pick[:, :2].mean(axis=0)
        transit = self.tilts.get("transit", [0.0])
        return Run(self.strategy, 0, float(np.sqrt((rel ** 2).sum(axis=1).mean())),
                   math.degrees(float(np.sqrt((pick[:, 2] ** 2).mean()))),
                   math.degrees(float(np.sqrt(np.mean(np.square(transit))))),
                   math.degrees(max(transit)), math.degrees(max(self.tilts.get("upset", [0.0]))),
                   math.degrees(float(np.sqrt(np.mean(np.square(self.tilts.get("upset", [0.0])))))),
                   task, self.switches)


def compare(seeds: int) -> list[Run]:
    runs = []
    for strategy in STRATEGIES:
        for seed in range(seeds):
            r = Flight(strategy, seed).fly()
            r.seed = seed
            runs.append(r)
    return runs


def table(runs: list[Run]) -> str:
    def cell(xs: list[float], nd: int) -> str:
        return f"{statistics.mean(xs):.{nd}f} ± {statistics.pstdev(xs):.{nd}f}"

    lines = ["| strategy | tip oscillation at pick-up, RMS (mm) | tip alpha at pick-up, RMS (deg) | "
             "UAV attitude deviation in transit, RMS / max (deg) | UAV tilt for 8 s after a blow at "
             "release, RMS / max (deg) | task time (s) | switches |",
             "|---|---|---|---|---|---|---|"]
    for s in STRATEGIES:
        rs = [r for r in runs if r.strategy == s]
        lines.append(
            f"| {s} | {cell([1000 * r.tip_osc_pickup_m for r in rs], 1)} | "
            f"{cell([r.alpha_rms_pickup_deg for r in rs], 2)} | "
            f"{cell([r.tilt_rms_transit_deg for r in rs], 2)} / {cell([r.tilt_max_transit_deg for r in rs], 1)} | "
            f"{cell([r.tilt_rms_upset_deg for r in rs], 2)} / {cell([r.tilt_max_upset_deg for r in rs], 1)} | "
            f"{cell([r.task_time_s for r in rs], 1)} | {cell([float(r.switches) for r in rs], 1)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per strategy (default 5)")
    ap.add_argument("--csv", help="also write every run to this CSV")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    runs = compare(args.seeds)
    print(table(runs))
    print(f"\n{len(runs)} runs ({args.seeds} seeds x {len(STRATEGIES)} strategies) in "
          f"{time.perf_counter() - t0:.1f} s wall; mean ± population std over seeds")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(Run.__dataclass_fields__))
            for r in runs:
                w.writerow([getattr(r, k) for k in Run.__dataclass_fields__])
    return 0


if __name__ == "__main__":
    sys.exit(main())
