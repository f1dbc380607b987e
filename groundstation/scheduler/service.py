"""Autonomous stiffness regulation: the VSL made rigid or flexible by mission phase and disturbance.

Two parts, so the decisions can be tested on scripted traces without any I/O:

- `StiffnessPolicy`: the pure decision logic. Feed it `Inputs` (time, attitude, alpha,
  alpha_dot, load, phase, position, operator override) with `step()`; it answers a `Decision`
  (the mode to command and why) or None.
- `SchedulerService` (`install(gs)`): reads the bus (vehicle attitude, tip state, VSL state,
  operator commands), runs the policy at 20 Hz, and sends each automatic switch as a bus
  request `cmd/vsl` with `VslCommand(source="scheduler", reason=...)` plus an info alarm event.
  Routes: `POST /api/scheduler`, `POST /api/scheduler/phase`, `GET /api/scheduler`
  (groundstation/api/scheduler.py); state in `/api/state` under `scheduler`.

Policies (the paper's use of the VSL, section EXPERIMENTS):

- `phase`: rigid in the precise phases (pick-up, release: "the pilot requires more accuracy"),
  flexible in transit ("minimize coupling of the payload with the UAV"). A phase comes from
  `POST /api/scheduler/phase` or from target points: within `radius` of a pick-up or release
  target the phase is that target's kind, elsewhere it is `transit`.
- `disturbance`: rigid by default, flexible when the UAV's attitude deviation, the tip's swing
  energy or the load cell's deviation cross their `*_on` thresholds, rigid again once all of
  them stayed under their `*_off` thresholds for `settle_s` (the paper: "the transitions to
  flexible attenuates the oscillations").
- `combined` (default): the phase decides, and a disturbance turns the link flexible whatever
  the phase; it turns rigid again after settling only where the phase wants rigid.

Every automatic switch waits `min_dwell_s` after the previous one (the VSL needs ~7.8 s for a
full transition; switching faster only chatters). The operator always wins: a `cmd/vsl` from any
source but the scheduler suspends automatic switching for `override_s` (0: until re-enabled).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
import uuid
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field

from groundstation.core.messages import Attitude, CommandResult, TipState, VehiclePose, VslCommand, VslState
from groundstation.devices import tables
from groundstation.devices.tables import NonNegative

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

Mode = Literal["flexible", "rigid"]
POLICIES = ("phase", "disturbance", "combined")
# Phases where the task needs precision at the tip (rigid); every other phase is "transit-like".
DEFAULT_RIGID_PHASES = ("pickup", "release", "hover", "inspect")
G = 9.81


@dataclass
class SchedulerSettings:
    """The `[scheduler]` table of the config file.

    Args:
        enabled: start with automatic switching on.
        policy: "phase", "disturbance" or "combined".
        rigid_phases: phases that want a rigid link; every other phase wants it flexible.
        attitude_on_rad / attitude_off_rad: UAV tilt (sqrt(roll^2 + pitch^2)) thresholds.
        swing_on_j_per_kg / swing_off_j_per_kg: the tip's specific swing energy
            g l (1 - cos|alpha|) + l^2 |alpha_dot|^2 / 2, J/kg (independent of the payload).
        load_on_n / load_off_n: |load - baseline| of the load cell, N; the baseline follows the
            load with the time constant `load_baseline_tau_s` (the rigid link's own pull, a parcel).
        settle_s: how long every signal must stay under its `*_off` threshold before rigid again.
        min_dwell_s: minimum time between two automatic switches (>= the 7.8 s transition).
        override_s: how long an operator's command suspends switching (0: until re-enabled).
        link_length_m: VSL length l for the swing energy.
        rate_hz: policy evaluation rate of the service.
    """

    enabled: bool = False
    policy: Literal["phase", "disturbance", "combined"] = "combined"
    rigid_phases: list[str] = field(default_factory=lambda: list(DEFAULT_RIGID_PHASES))
    attitude_on_rad: NonNegative = 0.10
    attitude_off_rad: NonNegative = 0.04
    swing_on_j_per_kg: NonNegative = 0.25
    swing_off_j_per_kg: NonNegative = 0.05
    # Well above a 2 kg parcel (19.6 N static, ~26 N measured at the lift in the simulator):
    # picking up or releasing the box is no disturbance, a snag is.
    load_on_n: NonNegative = 40.0
    load_off_n: NonNegative = 10.0
    load_baseline_tau_s: NonNegative = 3.0
    settle_s: NonNegative = 3.0
    min_dwell_s: NonNegative = 9.0
    override_s: NonNegative = 60.0
    link_length_m: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 1.0
    rate_hz: Annotated[float, Field(gt=0, le=200)] = 20.0

    def __post_init__(self) -> None:
        for on, off in (("attitude_on_rad", "attitude_off_rad"),
                        ("swing_on_j_per_kg", "swing_off_j_per_kg"), ("load_on_n", "load_off_n")):
            a, b = getattr(self, on), getattr(self, off)
            if not b < a:
                raise ValueError(f"{off} must be >= 0 and below {on} (hysteresis), got {b} and {a}")


@dataclass(frozen=True)
class Target:
    """A pick-up or release point: within `radius_m` (horizontal) the phase is `kind`."""

    kind: str
    x: float
    y: float
    z: float
    radius_m: float = 0.5
    name: str = ""


@dataclass(frozen=True)
class Inputs:
    """One sample of what the policy looks at. Any field may be None when not known yet.

    Args:
        t: time, s (any monotonic clock).
        attitude: (roll, pitch) rad, FLU.
        alpha / alpha_dot: tip deflection [alpha_x, alpha_y] rad and its rate rad/s.
        load_n: load cell tension, N.
        phase: the mission phase, if one was set explicitly.
        position: UAV position ENU m, for target points.
        sigma: the measured stiffness, to know the starting mode.
        operator: True on the sample where an operator's stiffness command was seen.
    """

    t: float
    attitude: tuple[float, float] | None = None
    alpha: tuple[float, float] | None = None
    alpha_dot: tuple[float, float] | None = None
    load_n: float | None = None
    phase: str | None = None
    position: tuple[float, float, float] | None = None
    sigma: float | None = None
    operator: bool = False


@dataclass(frozen=True)
class Decision:
    """An automatic switch: command `mode` because `reason`."""

    t: float
    mode: Mode
    reason: str


def swing_energy(alpha: Sequence[float], alpha_dot: Sequence[float], length_m: float) -> float:
    """Specific (per kg) energy of the tip pendulum, J/kg.

    Args:
        alpha: [alpha_x, alpha_y] rad.
        alpha_dot: their rates, rad/s.
        length_m: link length.
    """
    a = math.hypot(alpha[0], alpha[1])
    v2 = alpha_dot[0] ** 2 + alpha_dot[1] ** 2
    return G * length_m * (1.0 - math.cos(a)) + 0.5 * length_m**2 * v2


class StiffnessPolicy:
    """The scheduler's decision logic, pure: no clock, no I/O, only `step(inputs)`.

    Args:
        config: thresholds, dwell, override, policy.
        targets: pick-up / release points for the phase policy.
    """

    def __init__(self, config: SchedulerSettings | None = None, targets: Sequence[Target] = ()) -> None:
        self.config = tables.revalidate(config or SchedulerSettings(), "[scheduler]")
        self.targets: list[Target] = list(targets)
        self.phase: str | None = None  # set explicitly (API); wins over target points
        self.commanded: Mode | None = None  # what the link was last told (by anyone)
        self.last_switch_t: float | None = None
        self.disturbed = False
        self.disturbed_reason = ""
        self.calm_since: float | None = None
        self.override_until: float | None = None  # math.inf: until re-enabled
        self.load_baseline: float | None = None
        self._last_t: float | None = None
        self.last_signals: dict[str, float | None] = {}
        self.switches = 0

    # ------------------------------------------------------------ control

    def set_phase(self, phase: str | None) -> None:
        self.phase = phase or None

    def operator_command(self, t: float, mode: Mode | None) -> None:
        """The operator commanded the link: suspend switching and remember its mode."""
        c = self.config
        self.override_until = math.inf if c.override_s <= 0 else t + c.override_s
        if mode is not None:
            self.commanded = mode
        self.last_switch_t = t  # the link is moving now: the dwell starts over

    def resume(self) -> None:
        """End an operator override (re-enabled from the API)."""
        self.override_until = None

    def overridden(self, t: float) -> bool:
        return self.override_until is not None and t < self.override_until

    def current_phase(self, position: tuple[float, float, float] | None) -> str | None:
        """The explicit phase, else the kind of the target the UAV is over, else transit."""
        if self.phase is not None:
            return self.phase
        if not self.targets or position is None:
            return None
        for tg in self.targets:
            if math.hypot(position[0] - tg.x, position[1] - tg.y) <= tg.radius_m:
                return tg.kind
        return "transit"

    # ------------------------------------------------------------ decision

    def _disturbance(self, i: Inputs, dt: float) -> None:
        """Update the disturbed flag with hysteresis and the settling timer."""
        c = self.config
        tilt = math.hypot(*i.attitude) if i.attitude is not None else None
        swing = (swing_energy(i.alpha, i.alpha_dot, c.link_length_m)
                 if i.alpha is not None and i.alpha_dot is not None else None)
        load_dev = None
        if i.load_n is not None and math.isfinite(i.load_n):
            if self.load_baseline is None:
                self.load_baseline = i.load_n
            load_dev = abs(i.load_n - self.load_baseline)
            if c.load_baseline_tau_s > 0:
                # Follow slow changes (a parcel picked up, the rigid link's own pull) so a new
                # steady load settles again; a jump shows for about a time constant.
                k = min(1.0, dt / c.load_baseline_tau_s)
                self.load_baseline += k * (i.load_n - self.load_baseline)
        self.last_signals = {"tilt_rad": tilt, "swing_j_per_kg": swing, "load_dev_n": load_dev}
        over = []
        if tilt is not None and tilt > c.attitude_on_rad:
            over.append(f"attitude deviation {math.degrees(tilt):.1f} deg > "
                        f"{math.degrees(c.attitude_on_rad):.1f} deg")
        if swing is not None and swing > c.swing_on_j_per_kg:
            over.append(f"tip swing energy {swing:.2f} J/kg > {c.swing_on_j_per_kg:.2f} J/kg")
        if load_dev is not None and load_dev > c.load_on_n:
            over.append(f"load cell deviation {load_dev:.1f} N > {c.load_on_n:.1f} N")
        calm = ((tilt is None or tilt < c.attitude_off_rad)
                and (swing is None or swing < c.swing_off_j_per_kg)
                and (load_dev is None or load_dev < c.load_off_n))
        if over:
            if not self.disturbed:
                self.disturbed_reason = "; ".join(over)
            self.disturbed = True
            self.calm_since = None
        elif self.disturbed:
            if not calm:
                self.calm_since = None
            elif self.calm_since is None:
                self.calm_since = i.t
            elif i.t - self.calm_since >= c.settle_s:
                self.disturbed = False
                self.calm_since = None

    def desired(self, i: Inputs) -> tuple[Mode | None, str]:
        """The mode the policy wants now and why (None: no opinion)."""
        c = self.config
        phase = i.phase if i.phase is not None else self.current_phase(i.position)
        if c.policy in ("disturbance", "combined") and self.disturbed:
            return "flexible", f"disturbance: {self.disturbed_reason}"
        if c.policy == "disturbance":
            return "rigid", "settled: all signals under their thresholds for " f"{c.settle_s:g} s"
        if phase is None:
            return None, "no phase"
        want: Mode = "rigid" if phase in c.rigid_phases else "flexible"
        why = "precision needed at the tip" if want == "rigid" else "decouple the payload"
        return want, f"phase {phase}: {why}"

    def step(self, i: Inputs, act: bool = True) -> Decision | None:
        """Advance the policy by one sample; a `Decision` when the link must switch now.

        Args:
            i: the sample.
            act: False to only track the signals (scheduler disabled): nothing is decided.
        """
        dt = 0.0 if self._last_t is None else max(0.0, i.t - self._last_t)
        self._last_t = i.t
        if self.commanded is None and i.sigma is not None and math.isfinite(i.sigma):
            self.commanded = "rigid" if i.sigma >= 0.5 else "flexible"
        if i.operator:
            self.operator_command(i.t, None)
        self._disturbance(i, dt)
        if self.overridden(i.t) or not act:
            return None
        want, reason = self.desired(i)
        if want is None or want == self.commanded:
            return None
        if self.last_switch_t is not None and i.t - self.last_switch_t < self.config.min_dwell_s:
            return None
        self.commanded = want
        self.last_switch_t = i.t
        self.switches += 1
        return Decision(i.t, want, reason)

    def status(self, t: float) -> dict[str, Any]:
        """A JSON-ready view for `/api/state`."""
        ou = self.override_until
        return {
            "policy": self.config.policy,
            "phase": self.phase,
            "targets": [asdict(tg) for tg in self.targets],
            "commanded": self.commanded,
            "disturbed": self.disturbed,
            "disturbed_reason": self.disturbed_reason if self.disturbed else "",
            "overridden": self.overridden(t),
            "override_remaining_s": (None if ou is None or not self.overridden(t)
                                     else (None if ou == math.inf else round(ou - t, 1))),
            "switches": self.switches,
            "signals": {k: (round(v, 4) if v is not None else None)
                        for k, v in self.last_signals.items()},
        }


# ---------------------------------------------------------------- the service


class SchedulerService:
    """The policy on the bus: inputs from the latest messages, switches as `cmd/vsl` requests.

    Args:
        gs: the ground station.
        config: the `[scheduler]` table.
    """

    def __init__(self, gs: Station, config: SchedulerSettings) -> None:
        self.gs = gs
        self.config = config
        self.enabled = config.enabled
        self.policy = StiffnessPolicy(config)
        self.history: list[dict[str, Any]] = []  # the last automatic switches, newest last
        self._operator_seen = False
        self._prev_tip: TipState | None = None
        self._alpha_dot: tuple[float, float] = (0.0, 0.0)
        self._pending: asyncio.Task[CommandResult] | None = None
        gs.bus.listen("cmd/vsl", self._on_vsl_cmd)
        gs.bus.listen("tip/state", self._on_tip)

    # Operator commands arrive on the bus topic `cmd/vsl` (bus.request publishes each one).
    def _on_vsl_cmd(self, _topic: str, cmd: Any) -> None:
        if isinstance(cmd, VslCommand) and cmd.source != "scheduler":
            mode: Mode | None = cmd.mode
            if mode is None and cmd.sigma is not None:
                mode = "rigid" if cmd.sigma >= 0.5 else "flexible"
            self.policy.operator_command(time.monotonic(), mode)
            self._operator_seen = True

    def _on_tip(self, _topic: str, tip: Any) -> None:
        # alpha_dot by finite differences, low-passed: mocap at 50-120 Hz is noisy when derived.
        if not isinstance(tip, TipState):
            return
        prev, self._prev_tip = self._prev_tip, tip
        if prev is None:
            return
        dt = tip.t - prev.t
        if not (1e-4 < dt < 0.5):
            return
        raw = ((tip.alpha[0] - prev.alpha[0]) / dt, (tip.alpha[1] - prev.alpha[1]) / dt)
        k = min(1.0, dt / 0.05)
        self._alpha_dot = (self._alpha_dot[0] + k * (raw[0] - self._alpha_dot[0]),
                           self._alpha_dot[1] + k * (raw[1] - self._alpha_dot[1]))

    def inputs(self, t: float) -> Inputs:
        bus = self.gs.bus
        att: Attitude | None = bus.latest("vehicle/attitude")
        tip: TipState | None = bus.latest("tip/state")
        vs: VslState | None = bus.latest("vsl/state")
        pose: VehiclePose | None = bus.latest("vehicle/pose")
        fresh_tip = tip is not None and (bus.age_s("tip/state") or 0.0) < 1.0
        return Inputs(
            t=t,
            attitude=(att.roll, att.pitch) if att else None,
            alpha=tip.alpha if fresh_tip and tip else None,
            alpha_dot=self._alpha_dot if fresh_tip else None,
            load_n=vs.load_n if vs else None,
            position=pose.position if pose else None,
            sigma=vs.sigma if vs else None,
        )

    def tick(self, t: float | None = None) -> Decision | None:
        """One evaluation; sends the switch when the policy decides one."""
        t = time.monotonic() if t is None else t
        decision = self.policy.step(self.inputs(t), act=self.enabled)
        if decision is None:
            return None
        self.send(decision)
        return decision

    def send(self, d: Decision) -> None:
        cmd = VslCommand(id=f"sched-{uuid.uuid4().hex[:8]}", t=time.time(), mode=d.mode,
                         source="scheduler", reason=d.reason)
        entry = {"t": cmd.t, "mode": d.mode, "reason": d.reason, "id": cmd.id, "result": None}
        self.history = (self.history + [entry])[-20:]
        log.info("scheduler: %s (%s)", d.mode, d.reason)
        self.gs.alarms.event("scheduler.switch", "info", "scheduler",
                             f"automatic stiffness switch to {d.mode}: {d.reason}")

        async def request() -> CommandResult:
            res = await self.gs.bus.request("cmd/vsl", cmd, timeout_s=5.0)
            entry["result"] = res.status
            if not res.ok and self.policy.commanded == d.mode:
                # the link was never told: forget the switch, so the policy decides again from the
                # measured sigma (and retries after the dwell) instead of believing it switched
                self.policy.commanded = None
            if not res.ok:
                self.gs.alarms.event("scheduler.failed", "warning", "scheduler",
                                     f"automatic switch to {d.mode} failed: {res.status} {res.detail}")
            return res

        # A request, not a long-lived job: it is awaited by the tick loop's next round.
        self._pending = asyncio.get_running_loop().create_task(request())

    async def run(self) -> None:
        period = 1.0 / self.config.rate_hz
        while True:
            self.tick()
            if self._pending is not None and self._pending.done():
                self._pending = None
            await asyncio.sleep(period)

    # ------------------------------------------------------------ API

    def configure(self, enabled: bool | None = None, policy: str | None = None,
                  **thresholds: float) -> None:
        """Switch on/off, change policy or thresholds (ValueError on a bad value)."""
        if policy is not None or thresholds:
            changes: dict[str, Any] = dict(thresholds)
            if policy:
                changes["policy"] = policy
            self.policy.config = tables.revalidate(self.policy.config, "[scheduler]", **changes)
        if enabled is not None:
            if enabled:
                # Enabling (again) is the operator handing control back: the override ends and
                # the link's real state is read again.
                self.policy.resume()
                self.policy.commanded = None
            self.enabled = enabled

    def status(self) -> dict[str, Any]:
        st = self.policy.status(time.monotonic())
        st["enabled"] = self.enabled
        st["phase"] = self.policy.phase
        st["effective_phase"] = self.policy.current_phase(self.inputs(time.monotonic()).position)
        st["history"] = list(self.history)
        st["config"] = asdict(self.policy.config)
        return st
