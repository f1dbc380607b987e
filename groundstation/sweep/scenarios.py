"""The headless scenarios a sweep runs, and the plain per-run path (the reference).

A scenario is a program: a list of steps (fly to a point, wait for the link, open a measuring
window, a blow at the tip...) that one run's pilot and mission carry out, the same for every
policy; the policy decides what the link does. `Flight` flies one run through it with one
`FullModel` stepped at 10 ms (what `examples/compare_policies.py` always did, that file's
`Flight` generalised to the sweep's axes); `groundstation.sweep.vector` flies N runs at once
through the same program, and the tests hold the two to 1e-9 in every metric.

Scenarios:

- `pickplace`: the paper's pick-and-place (docs/comparison.md): hover at A, descend so the tip
  enters the box, align for 5 s while the pilot nudges the position and the tip touches the box,
  lift the box (`payload_kg`), fly 3 m to B, descend, the box's edge hits the case (a blow at the
  tip, `blow_scale` x 2-3 N s), release, climb. A gust blows throughout.
- `hover_impacts`: the paper's first experiment: hover with the payload at the tip, three blows
  at the tip 4 s apart (`blow_scale` x 1.5-2.5 N s), gusts as in the pick-and-place.
- `fans`: hover with the payload for 20 s in the fan's steady 0.4 N plus its gust.

Policies: `flexible` (never switch), `rigid`, `combined` (the operator: rigid where precision is
needed, flexible in transit, waiting for the link; in a hover: rigid), `scheduler` (the ground
station's `StiffnessPolicy` with its settings, target points A and B, the phase "transit" from
the mission; in a hover the phase "hover").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from groundstation.devices import tables
from groundstation.scheduler.service import Inputs, SchedulerSettings, StiffnessPolicy, Target
from groundstation.sim.dynamics import FullModel

DT = 0.01
POLICY_HZ = 20
A: tuple[float, float] = (0.0, 0.0)
B: tuple[float, float] = (3.0, 0.0)
CRUISE_Z, WORK_Z = 2.0, 1.5
TARGET_RADIUS_M = 0.6
GOTO_TIMEOUT_S = 60.0
WAIT_TIMEOUT_S = 30.0
FAN_N = (0.0, 0.4, 0.0)
SCENARIOS = ("pickplace", "hover_impacts", "fans")
POLICIES = ("flexible", "rigid", "combined", "scheduler")

# the metrics of each scenario's row, in order (all floats)
METRICS: dict[str, tuple[str, ...]] = {
    "pickplace": ("tip_osc_pickup_m", "alpha_rms_pickup_deg", "tilt_rms_transit_deg", "tilt_max_transit_deg",
                  "tilt_max_upset_deg", "tilt_rms_upset_deg", "task_time_s", "switches", "crashed"),
    "hover_impacts": ("tilt_rms_deg", "tilt_max_deg", "alpha_rms_deg", "tip_swing_rms_m", "switches", "crashed"),
    "fans": ("tilt_rms_deg", "tilt_max_deg", "alpha_rms_deg", "tip_swing_rms_m", "switches", "crashed"),
}
METRIC_DOC = {
    "tip_osc_pickup_m": "RMS of the tip's horizontal motion relative to the UAV at pick-up, m",
    "alpha_rms_pickup_deg": "RMS of the tip's angle from the vertical at pick-up, deg",
    "tilt_rms_transit_deg": "RMS of the UAV's attitude deviation in transit, deg",
    "tilt_max_transit_deg": "peak UAV attitude deviation in transit, deg",
    "tilt_max_upset_deg": "peak UAV tilt in the 8 s after the blow at release, deg",
    "tilt_rms_upset_deg": "RMS UAV tilt in the 8 s after the blow at release, deg",
    "task_time_s": "from the approach to A to the climb at B, s",
    "switches": "stiffness switches (the operator's or the scheduler's)",
    "tilt_rms_deg": "RMS UAV tilt over the hover, deg",
    "tilt_max_deg": "peak UAV tilt over the hover, deg",
    "alpha_rms_deg": "RMS tip angle from the vertical over the hover, deg",
    "tip_swing_rms_m": "RMS of the tip's horizontal motion relative to the UAV over the hover, m",
    "crashed": "1 when the UAV hit the ground before the end (the run stops there; its other metrics are NaN)",
}
# the scheduler settings a sweep may vary (numbers of `[scheduler]`)
SCHEDULER_AXES = ("attitude_on_rad", "attitude_off_rad", "swing_on_j_per_kg", "swing_off_j_per_kg",
                  "load_on_n", "load_off_n", "load_baseline_tau_s", "settle_s", "min_dwell_s")


@dataclass(frozen=True)
class RunParams:
    """One run: the scenario, the policy and the value of every axis.

    Args:
        scenario: "pickplace", "hover_impacts" or "fans".
        policy: "flexible", "rigid", "combined" or "scheduler".
        seed: draws the gust, the pilot's nudges, the contacts and the blows.
        payload_kg: the box (pick-and-place) or the payload at the tip (hovers), kg.
        gust_scale: times the seed's gust amplitude (0.5-1.2 N at 1).
        blow_scale: times the seed's blow at the tip.
        transition_s: the VSL's full transition time (the paper: 7.8 s).
        scheduler: `[scheduler]` settings that differ from the defaults (name, value) pairs.
    """

    scenario: str = "pickplace"
    policy: str = "scheduler"
    seed: int = 0
    payload_kg: float = 2.0
    gust_scale: float = 1.0
    blow_scale: float = 1.0
    transition_s: float = 7.8
    scheduler: tuple[tuple[str, float], ...] = ()

    def settings(self) -> SchedulerSettings:
        """The scheduler's settings of this run (policy "combined", enabled)."""
        return tables.revalidate(SchedulerSettings(policy="combined", enabled=True), "[scheduler]",
                                 **dict(self.scheduler))


def program(scenario: str) -> list[tuple[Any, ...]]:
    """The steps of a scenario (see the module's doc), interpreted by `Flight` and the vector path."""
    if scenario == "pickplace":
        return [("run", 200), ("t0",), ("goto", *A, CRUISE_Z, 0.1), ("operator", "rigid", None),
                ("goto", *A, WORK_Z, 0.1), ("label", "pickup"), ("window", 5.0), ("label", None),
                ("payload", "box"), ("goto", *A, CRUISE_Z, 0.1), ("operator", "flexible", "transit"),
                ("label", "transit"), ("goto", *B, CRUISE_Z, 0.15), ("label", None),
                ("operator", "rigid", None), ("goto", *B, WORK_Z, 0.1), ("run", 200), ("blow", 2.0, 3.0, 0.5),
                ("label", "upset"), ("run", 800), ("label", None), ("payload", 0.0),
                ("goto", *B, CRUISE_Z, 0.1), ("end",)]
    if scenario == "hover_impacts":
        steps: list[tuple[Any, ...]] = [("run", 200), ("t0",), ("label", "hover")]
        for _ in range(3):
            steps += [("blow", 1.5, 2.5, 0.3), ("run", 400)]
        return steps + [("label", None), ("end",)]
    if scenario == "fans":
        return [("run", 200), ("t0",), ("label", "hover"), ("run", 2000), ("label", None), ("end",)]
    raise ValueError(f"unknown scenario {scenario!r} (one of {', '.join(SCENARIOS)})")


def initial_sigma(scenario: str, policy: str) -> float:
    """The link's stiffness at the start of a run (and the target it ramps to)."""
    if scenario == "pickplace":
        return 1.0 if policy == "rigid" else 0.0
    return 0.0 if policy == "flexible" else 1.0


def initial_payload(p: RunParams) -> float:
    return 0.0 if p.scenario == "pickplace" else p.payload_kg


@dataclass
class Window:
    """The samples of one measuring window: tip relative to the UAV (x, y), |alpha|, tilt."""

    rel: list[tuple[float, float]] = field(default_factory=list)
    alpha: list[float] = field(default_factory=list)
    tilt: list[float] = field(default_factory=list)


class Crash(Exception):
    """The UAV touched the ground before the end of the program (a lean-limit transit with a
    heavy box in a strong gust can do that): the run stops."""


def crashed_row(scenario: str) -> dict[str, float]:
    """A crashed run's metrics: NaN, and `crashed` 1."""
    return {k: (1.0 if k == "crashed" else math.nan) for k in METRICS[scenario]}


def metrics(scenario: str, windows: dict[str, Window], task_s: float, switches: int) -> dict[str, float]:
    """A run's row of metrics from its windows (the definitions of compare_policies)."""
    def swing(w: Window | None) -> float:
        if w is None or not w.rel:
            return 0.0
        rel = np.array(w.rel)
        rel = rel - rel.mean(axis=0)
        return float(np.sqrt((rel ** 2).sum(axis=1).mean()))

    def rms(xs: list[float] | None) -> float:
        return float(np.sqrt(np.mean(np.square(xs)))) if xs else 0.0

    if scenario == "pickplace":
        pick, tr, up = windows.get("pickup"), windows.get("transit"), windows.get("upset")
        return {
            "tip_osc_pickup_m": swing(pick),
            "alpha_rms_pickup_deg": math.degrees(rms(pick.alpha if pick else None)),
            "tilt_rms_transit_deg": math.degrees(rms(tr.tilt if tr else None)),
            "tilt_max_transit_deg": math.degrees(max(tr.tilt) if tr and tr.tilt else 0.0),
            "tilt_max_upset_deg": math.degrees(max(up.tilt) if up and up.tilt else 0.0),
            "tilt_rms_upset_deg": math.degrees(rms(up.tilt if up else None)),
            "task_time_s": task_s,
            "switches": float(switches),
            "crashed": 0.0,
        }
    hv = windows.get("hover")
    return {
        "tilt_rms_deg": math.degrees(rms(hv.tilt if hv else None)),
        "tilt_max_deg": math.degrees(max(hv.tilt) if hv and hv.tilt else 0.0),
        "alpha_rms_deg": math.degrees(rms(hv.alpha if hv else None)),
        "tip_swing_rms_m": swing(hv),
        "switches": float(switches),
        "crashed": 0.0,
    }


class Flight:
    """One run stepped alone: one `FullModel`, the policy as the ground station runs it."""

    def __init__(self, p: RunParams) -> None:
        self.p = p
        self.rng = np.random.default_rng(p.seed)
        self.m = FullModel(payload_kg=initial_payload(p), start="air")
        self.m.position_setpoint = np.array([A[0], A[1], CRUISE_Z])
        gust_n = float(self.rng.uniform(0.5, 1.2))
        gust_hz = float(self.rng.uniform(0.3, 0.8))
        self.m.set_fan(list(FAN_N), gust_n=gust_n * p.gust_scale, gust_hz=gust_hz, seed=p.seed)
        self.sigma_target = initial_sigma(p.scenario, p.policy)
        self.m.sigma = self.sigma_target
        self.policy: StiffnessPolicy | None = None
        if p.policy == "scheduler":
            targets = ([Target("pickup", *A, 0.0, TARGET_RADIUS_M), Target("release", *B, 0.0, TARGET_RADIUS_M)]
                       if p.scenario == "pickplace" else [])
            self.policy = StiffnessPolicy(p.settings(), targets)
            if p.scenario != "pickplace":
                self.policy.set_phase("hover")
        self.k = 0
        self.windows: dict[str, Window] = {}
        self.label: str | None = None
        self.switches = 0
        self.t0 = 0.0

    def step(self) -> None:
        m = self.m
        rate = DT / self.p.transition_s
        m.sigma = m.sigma + max(-rate, min(rate, self.sigma_target - m.sigma))
        m.step(DT)
        if m.on_ground:
            raise Crash(f"touched the ground at t = {m.t:.2f} s")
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
            w = self.windows.setdefault(self.label, Window())
            w.rel.append((float(rel[0]), float(rel[1])))
            w.alpha.append(float(math.hypot(*m.alpha)))
            w.tilt.append(float(math.hypot(m.attitude[0], m.attitude[1])))

    def run_for(self, steps: int) -> None:
        for _ in range(steps):
            self.step()

    def goto(self, x: float, y: float, z: float, tol: float) -> None:
        self.m.position_setpoint = np.array([x, y, z])
        t_end = self.m.t + GOTO_TIMEOUT_S
        while self.m.t < t_end:
            self.step()
            if (np.linalg.norm(self.m.position - self.m.position_setpoint) < tol
                    and np.linalg.norm(self.m.velocity) < 0.15):
                return

    def wait_sigma(self, low: float, high: float) -> None:
        t_end = self.m.t + WAIT_TIMEOUT_S
        while self.m.t < t_end and not (low <= self.m.sigma <= high):
            self.step()

    def operator(self, mode: str, phase: str | None) -> None:
        """The operator switches (combined), or the mission tells the scheduler its phase; either
        way the pilot waits for the link before moving on."""
        if self.p.policy == "combined":
            self.sigma_target = 1.0 if mode == "rigid" else 0.0
            self.switches += 1
        elif self.policy is not None:
            self.policy.set_phase(phase)
        else:
            return
        self.wait_sigma(0.95, 1.0) if mode == "rigid" else self.wait_sigma(0.0, 0.05)

    def window(self, seconds: float) -> None:
        """Aligning the tip with the box: pilot nudges (1 s each) and light contacts."""
        base = self.m.position_setpoint.copy()
        t_end = self.m.t + seconds
        while self.m.t < t_end:
            nudge = self.rng.normal(0.0, 0.04, 2)
            self.m.position_setpoint = np.array([base[0] + nudge[0], base[1] + nudge[1], base[2]])
            if self.rng.random() < 0.5:
                self.m.apply_tip_impulse(self.rng.normal(0.0, 0.4, 2))
            self.run_for(100)
        self.m.position_setpoint = base

    def fly(self) -> dict[str, float]:
        """The whole program; the run's metrics (`crashed_row` when the UAV hit the ground)."""
        try:
            self._program()
        except Crash:
            return crashed_row(self.p.scenario)
        return metrics(self.p.scenario, self.windows, self.m.t - self.t0, self.switches)

    def _program(self) -> None:
        for op, *args in program(self.p.scenario):
            if op == "run":
                self.run_for(args[0])
            elif op == "t0":
                self.t0 = self.m.t
            elif op == "goto":
                self.goto(*args)
            elif op == "operator":
                self.operator(*args)
            elif op == "label":
                self.label = args[0]
            elif op == "window":
                self.window(args[0])
            elif op == "payload":
                self.m.payload_kg = self.p.payload_kg if args[0] == "box" else args[0]
            elif op == "blow":
                lo, hi, side = args
                self.m.apply_tip_impulse([float(self.rng.uniform(lo, hi)) * self.p.blow_scale,
                                          float(self.rng.normal(0, side)) * self.p.blow_scale])
            elif op == "end":
                break


def run_serial(runs: list[RunParams]) -> list[dict[str, float]]:
    """The plain path: each run alone, one after the other."""
    return [Flight(p).fly() for p in runs]
