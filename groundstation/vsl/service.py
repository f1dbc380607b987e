"""The stiffness service: VSL commands out, transition progress and VSL alarms in.

- Handles `cmd/vsl` (VslCommand): checks it (exactly one of mode/sigma, finite, 0..1), refuses
  with "unavailable" at once when the VSL node is offline, its state is stale or the broker is
  not connected (never a command queued for later), and otherwise publishes
  `{"mode"|"sigma": ..., "id": ..., "t": sent}` on `vsl/{vehicle}/cmd` at QoS 1 through `cmd/mqtt/publish`
  (accepted once the broker acknowledged it).
- Publishes VslProgress on `vsl/progress` at 10 Hz from `vsl/state`: target, measured sigma,
  progress of the current step, the measured d sigma/dt, and the ETA from the measured rate
  of the rope twist (near-constant while the motor runs, unlike sigma's S-curve).
- Alarms: `vsl.timeout` when a step has not reached its target in `timeout_factor` x the
  expected time (7.8 s for a full flexible <-> rigid step, proportionally less for a partial
  one), `vsl.offline` when the node's status goes "offline", `vsl.fault` while the node reports
  a fault.

Tunables: the `[stiffness]` table (`StiffnessSettings`).
"""

from __future__ import annotations

import asyncio
import time
import uuid
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated

from pydantic import Field

from groundstation.core.messages import (
    CommandResult,
    MqttPublish,
    VslCommand,
    VslNodeStatus,
    VslProgress,
    VslState,
)
from groundstation.devices.tables import NonNegative, Positive
from groundstation.devices.vsl import payloads
from groundstation.devices.vsl.serial import twist_from_sigma
from groundstation.mqtt.claim import VehicleClaim

if TYPE_CHECKING:
    from groundstation.core.station import Station




@dataclass
class StiffnessSettings:
    """The `[stiffness]` table.

    Args:
        transition_s: flexible -> rigid (to 95 %) as the paper measured it.
        timeout_factor: `vsl.timeout` after this many times the expected duration.
        min_timeout_s: a floor for small steps (the PID settles in about a second).
        reached_tolerance: |sigma - target| under which a step is done.
        publish_timeout_s: the broker must acknowledge a command within this.
        progress_hz: VslProgress rate.
    """

    transition_s: Positive = 7.8
    timeout_factor: Positive = 1.5
    min_timeout_s: NonNegative = 3.0
    reached_tolerance: Annotated[float, Field(gt=0, lt=1)] = 0.02
    publish_timeout_s: Positive = 1.0
    progress_hz: Annotated[float, Field(gt=0, le=100)] = 10.0


@dataclass
class _Step:
    """One transition, from the sigma measured when its target appeared."""

    target: float
    start: float
    t0: float  # monotonic
    expected_s: float
    cmd_id: str | None
    reached: bool = False
    confirmed: bool = False  # the node's state shows this target


class Stiffness:
    """The stiffness service of one ground station.

    Args:
        gs: the ground station.
    """

    def __init__(self, gs: Station) -> None:
        self.gs = gs
        self.settings = gs.config.section("stiffness", StiffnessSettings)
        self.topic_cmd = f"vsl/{gs.config.vehicle}/cmd"
        self.step: _Step | None = None
        self._lost: float | None = None  # the target of a command the node never took (alarmed)
        self._history: deque[tuple[float, float]] = deque(maxlen=64)  # (monotonic, sigma)
        self.sent = 0
        self.refused = 0

    def install(self) -> None:
        gs = self.gs
        gs.bus.handle("cmd/vsl", self.on_command)
        gs.bus.listen("vsl/state", self._on_state)
        gs.bus.listen("vsl/status", self._on_status)
        gs.supervisor.start("stiffness", self.run)

    # ------------------------------------------------------------ commands

    def _unavailable(self) -> str | None:
        links = self.gs.links.monitors
        mqtt, vsl = links.get("mqtt"), links.get("vsl")
        if mqtt is None or vsl is None:
            return "no MQTT service is installed"
        now = time.monotonic()
        if not mqtt.up(now):
            return f"MQTT broker unreachable ({mqtt.forced_down or 'no contact'})"
        if not vsl.up(now):
            if vsl.forced_down:
                return f"VSL node unavailable: {vsl.forced_down}"
            age = vsl.age_s(now)
            return ("VSL node never heard" if age is None
                    else f"VSL node silent for {age:.1f} s")
        return None

    async def on_command(self, cmd: VslCommand) -> CommandResult:
        """Handle `cmd/vsl`: publish the command to the node, or say why not."""
        cmd_id = cmd.id or uuid.uuid4().hex[:12]
        try:
            target = payloads.target_sigma(cmd.mode, cmd.sigma)
            payload = payloads.encode_command(mode=cmd.mode, sigma=cmd.sigma, cmd_id=cmd_id, t=time.time())
        except payloads.CommandError as exc:
            self.refused += 1
            return CommandResult(False, "invalid", str(exc))
        claim = self.gs.services.get("claim", VehicleClaim)
        if claim is not None and (held := claim.refusal()) is not None:
            self.refused += 1  # another ground station commands this vehicle id (mqtt/claim.py)
            return CommandResult(False, "refused", held, id=cmd_id)
        why = self._unavailable()
        if why is not None:
            self.refused += 1
            return CommandResult(False, "unavailable", why)
        res = await self.gs.bus.request(
            "cmd/mqtt/publish",
            MqttPublish(self.topic_cmd, payload, qos=1,
                        timeout_s=self.settings.publish_timeout_s),
            timeout_s=self.settings.publish_timeout_s + 0.5,
        )
        if not res.ok:
            self.refused += 1
            return CommandResult(False, "unavailable", res.detail, id=cmd_id)
        self.sent += 1
        self._begin(target, cmd_id)
        sent = f"mode={cmd.mode}" if cmd.mode is not None else f"sigma={target}"
        return CommandResult(True, "accepted", f"stiffness command sent ({sent})", id=cmd_id,
                             data={"sigma_target": target,
                                   "expected_s": round(self._expected_s(self._measured(), target), 2)})

    # ------------------------------------------------------------ progress

    def _measured(self) -> float:
        st: VslState | None = self.gs.bus.latest("vsl/state")
        return st.sigma if st is not None else 0.0

    def _expected_s(self, start: float, target: float) -> float:
        # the motor runs at a near-constant speed: time goes with the twist, not with sigma
        return self.settings.transition_s * abs(twist_from_sigma(target) - twist_from_sigma(start))

    def _begin(self, target: float, cmd_id: str | None) -> None:
        self._lost = None
        start = self._measured()
        self.step = _Step(target, start, time.monotonic(), self._expected_s(start, target), cmd_id)
        self.gs.alarms.clear("vsl.timeout")

    def _on_state(self, topic: str, st: VslState) -> None:
        self._history.append((time.monotonic(), st.sigma))
        step = self.step
        if step is not None and abs(step.target - st.sigma_target) <= 1e-3:
            step.confirmed = True
        elif step is not None and not step.confirmed and time.monotonic() - step.t0 < 1.0:
            pass  # our command is on its way: states sent before it still show the old target
        else:
            if step is not None and not step.confirmed:
                # our command never showed in the node's state (lost with a broker that died
                # after its PUBACK, or refused): say so, do not silently follow the old target
                self._lost = step.target
                self.gs.alarms.raise_(
                    "vsl.timeout", "warning", "vsl",
                    f"the VSL node did not take the command to sigma {step.target:.2f} "
                    f"(its target is still {st.sigma_target:.2f}): send it again")
            elif self._lost is not None and abs(self._lost - st.sigma_target) <= 1e-3:
                self._lost = None  # it did arrive after all
                self.gs.alarms.clear("vsl.timeout")
            # a target we did not send (a restarted node, another client): follow it
            self.step = _Step(st.sigma_target, st.sigma, time.monotonic(),
                              self._expected_s(st.sigma, st.sigma_target), st.last_cmd_id)
            self.step.confirmed = True
            if step is None and abs(st.sigma - st.sigma_target) <= self.settings.reached_tolerance:
                self.step.reached = True
        if st.fault:
            self.gs.alarms.raise_("vsl.fault", "warning", "vsl", f"VSL node: {st.fault}")
        else:
            self.gs.alarms.clear("vsl.fault")

    def _on_status(self, topic: str, status: VslNodeStatus) -> None:
        if status.online:
            self.gs.alarms.clear("vsl.offline")
        else:
            self.gs.alarms.raise_("vsl.offline", "warning", "vsl",
                                  "VSL node offline: the stiffness cannot be changed")

    def rate_per_s(self, window_s: float = 0.5, twist: bool = False) -> float:
        """d sigma / dt (or, with `twist`, d twist / dt) over the last `window_s` of states."""
        if len(self._history) < 2:
            return 0.0
        t1, s1 = self._history[-1]
        t0, s0 = t1, s1
        for t, s in reversed(self._history):
            if t1 - t > window_s:
                break
            t0, s0 = t, s
        if t1 <= t0:
            return 0.0
        if twist:
            return (twist_from_sigma(s1) - twist_from_sigma(s0)) / (t1 - t0)
        return (s1 - s0) / (t1 - t0)

    def progress(self) -> VslProgress | None:
        """The current VslProgress, also checking the timeout (None before any state)."""
        st: VslState | None = self.gs.bus.latest("vsl/state")
        if st is None:
            return None
        step = self.step
        rate = self.rate_per_s()
        vsl = self.gs.links.monitors.get("vsl")
        online = bool(vsl and vsl.up())
        # until the node's state shows our command, its sigma_target is the old one: judge the
        # step against what we sent, or a state from before the command would mark it done
        target = step.target if step is not None and not step.confirmed else st.sigma_target
        remaining = target - st.sigma
        done = abs(remaining) <= self.settings.reached_tolerance and not st.moving
        if step is None or abs(step.target - step.start) < 1e-6:
            frac = 1.0 if done else 0.0
        else:
            frac = min(1.0, max(0.0, (st.sigma - step.start) / (step.target - step.start)))
        if done:
            eta: float | None = 0.0
            frac = 1.0
        else:
            # the motor turns at a near-constant speed, so the twist (not sigma, which is an
            # S-curve of it) extrapolates well: ETA from the measured twist rate
            x_rate = self.rate_per_s(twist=True)
            x_left = twist_from_sigma(target) - twist_from_sigma(st.sigma)
            eta = abs(x_left / x_rate) if x_rate * x_left > 0 and abs(x_rate) > 1e-3 else None
            elapsed = time.monotonic() - step.t0 if step is not None else None
            if step is not None and elapsed is not None and elapsed < 1.0:
                # while the motor spins up the measured rate under-reads: the expected duration
                # is the better guess for that first second
                eta = max(0.0, step.expected_s - elapsed)
        if step is not None:
            if done:
                step.reached = True
                if self._lost is None:  # a lost command stays alarmed until a new one
                    self.gs.alarms.clear("vsl.timeout")
            elif not step.reached:
                limit = max(self.settings.min_timeout_s, self.settings.timeout_factor * step.expected_s)
                elapsed = time.monotonic() - step.t0
                if elapsed > limit:
                    self.gs.alarms.raise_(
                        "vsl.timeout", "warning", "vsl",
                        f"VSL has not reached sigma {step.target:.2f} in {limit:.1f} s "
                        f"(measured {st.sigma:.2f})")
        return VslProgress(time.time(), target, st.sigma, st.moving, frac, eta, rate, online,
                           st.last_cmd_id, st.fault)

    async def run(self) -> None:
        period = 1.0 / self.settings.progress_hz
        while not self.gs.stopping.is_set():
            p = self.progress()
            if p is not None:
                self.gs.bus.publish("vsl/progress", p)
            await asyncio.sleep(period)
