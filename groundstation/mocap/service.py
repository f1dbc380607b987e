"""Motion capture in the ground station: UAV pose, VSL tip and alpha, and mocap to the autopilot.

Consumes `mocap/uav` and `mocap/tip` (`MocapPose`, ENU, put on the bus by the MQTT link from
`mocap/{vehicle}/+/pose`) and publishes:

- `vehicle/pose` (`VehiclePose`, source "mocap") for every fresh UAV pose. When motion capture
  goes quiet it publishes nothing, and `/api/state` falls back to the autopilot's position.
- `tip/state` (`TipState`): the tip position and alpha (docs/frames.md) from the tip pose, the
  UAV pose and the UAV's heading, whenever both bodies are fresh.

Health: the link monitor `mocap` (down after `timeout_s` of silence), a per-body dropout after
`body_timeout_s` without a pose (shown at once: `tracking` false, counted in `dropouts`), and
rejected poses (non-finite, wrong body, out of order) counted on the link. A dropout becomes
the alarm `mocap.<body>.lost` only once it has lasted `dropout_debounce_s` (a shorter one is
counted in `short_dropouts` and leaves nothing to acknowledge: a loaded machine or a busy
broker delays a few poses, and that is not something the operator must act on), and not within
`grace_s` of the start (motion capture finding its bodies); a body still lost when the grace
ends alarms then. The `mocap` link's own alarm (`mocap.lost`, the whole stream) has the same
debounce.

With `--mocap-to-autopilot` the UAV pose goes to ArduPilot at `vision_rate_hz` (rate limited
from the mocap stream) through `cmd/vehicle/vision`, sent from its own supervised task through a
small queue so a slow autopilot link never holds up the pose stream. Settings: `[mocap]`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from groundstation.core.config import ConfigError
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import MocapPose, TipState, VehiclePose, VisionPoseCommand
from groundstation.devices.frames import alpha_from_poses, quat_normalize
from groundstation.devices.tables import NonNegative, Positive

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

BODIES = ("uav", "tip")
# A pose stamped further ahead of our clock than this is refused ("future"): one forged pose
# from the far future would otherwise make every real one "out of order" (and, with
# --mocap-to-autopilot, leave the attacker's pose the EKF's). `t` is Unix time; the motion-capture
# computer's clock must agree with ours to within this (NTP/chrony).
MAX_FUTURE_S = 0.5


@dataclass
class MocapSettings:
    """The `[mocap]` table.

    Args:
        timeout_s: silence after which the `mocap` link is down.
        body_timeout_s: silence of one body after which it is not tracked (a dropout, counted).
        dropout_debounce_s: a dropout (of a body, or of the whole stream) that lasts this long
            is an alarm; a shorter one is only counted.
        grace_s: no per-body dropout alarm this long after the start (a body still lost at its
            end alarms then).
        vision_rate_hz: poses per second forwarded to the autopilot (ArduPilot wants >= 30).
        max_skew_s: largest time difference between the UAV and tip poses combined into alpha.
        attach_offset_m: the link's attachment point in the UAV body frame (FLU, m) relative to
            the UAV rigid body's pivot; zero when the pivot is at the attachment (the CoM).
    """

    timeout_s: Positive = 0.3
    body_timeout_s: Positive = 0.25
    dropout_debounce_s: NonNegative = 1.0
    grace_s: NonNegative = 20.0
    vision_rate_hz: Positive = 50.0
    max_skew_s: Positive = 0.05
    attach_offset_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        if len(self.attach_offset_m) != 3 or not all(math.isfinite(v) for v in self.attach_offset_m):
            raise ConfigError("attach_offset_m: give three numbers (FLU metres), e.g. [0, 0, -0.05]")


@dataclass
class VisionStats:
    """What `--mocap-to-autopilot` did: poses queued, sent, refused, dropped (queue full)."""

    queued: int = 0
    sent: int = 0
    failed: int = 0
    dropped: int = 0
    last: str = ""  # the last refusal


@dataclass
class _Body:
    name: str
    t: float = -math.inf  # the last accepted pose's own timestamp
    seen: float | None = None  # monotonic reception of that pose
    p: tuple[float, float, float] = (0.0, 0.0, 0.0)
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    rx: int = 0
    dropouts: int = 0
    short_dropouts: int = 0  # over within the debounce: no alarm
    dropout_since: float | None = None  # monotonic: when the current dropout began
    lost: bool = False  # its alarm is raised


class MocapService:
    """The ground station's motion-capture consumer (see the module docstring).

    Args:
        gs: the ground station.
        settings: the `[mocap]` table.
    """

    def __init__(self, gs: Station, settings: MocapSettings) -> None:
        self.gs = gs
        self.s = settings
        self.monitor = gs.links.add(LinkMonitor("mocap", settings.timeout_s, "warning",
                                                debounce_s=settings.dropout_debounce_s))
        self.started = time.monotonic()  # the start-up grace's origin
        self.bodies = {b: _Body(b) for b in BODIES}
        self.rejected: dict[str, int] = {}
        self.offset = tuple(settings.attach_offset_m)
        self.vision_enabled = bool(gs.config.mocap_to_autopilot)
        self.vision_interval_s = 1.0 / settings.vision_rate_hz
        self._vision_due = 0.0
        self._vision_q: asyncio.Queue[VisionPoseCommand] = asyncio.Queue(maxsize=4)
        self.vision = VisionStats()
        self._vision_stamps: list[float] = []
        self._vision_fail_run = 0
        self._vision_fail_since = 0.0

    # ------------------------------------------------------------------ poses

    def on_pose(self, topic: str, msg: Any) -> None:
        """Take one `mocap/<body>` message: check it, then update the pose, the tip, the autopilot."""
        body_name = topic.rpartition("/")[2]
        body = self.bodies.get(body_name)
        if body is None or not isinstance(msg, MocapPose) or msg.body != body_name:
            self._reject("wrong body")
            return
        try:
            t = float(msg.t)
            p = (float(msg.p[0]), float(msg.p[1]), float(msg.p[2]))
            q = quat_normalize(msg.q)
        except (TypeError, ValueError, IndexError):
            self._reject("malformed")
            return
        if not (math.isfinite(t) and all(math.isfinite(v) for v in p)):
            self._reject("not finite")
            return
        if t > time.time() + MAX_FUTURE_S:
            self._reject("future")
            return
        now = time.monotonic()
        fresh = body.seen is not None and now - body.seen <= self.s.body_timeout_s
        # a duplicate or a late QoS-0 packet: never step back in time; but after a dropout a
        # restarted source whose clock went back is taken as it is, not shut out for good
        if t <= body.t and fresh:
            self._reject("out of order")
            return
        body.t, body.seen, body.p, body.q = t, now, p, q
        body.rx += 1
        self.monitor.rx(now)
        if body_name == "uav":
            self.gs.bus.publish("vehicle/pose", VehiclePose(t, p, "mocap"))
            if self.vision_enabled:
                self._queue_vision(t, p, q, now)
        else:
            self._publish_tip(body, now)

    def _publish_tip(self, tip: _Body, now: float) -> None:
        uav = self.bodies["uav"]
        if uav.seen is None or now - uav.seen > self.s.body_timeout_s:
            return  # no alpha without the UAV's pose; better nothing than a wrong angle
        if abs(tip.t - uav.t) > self.s.max_skew_s:
            return
        alpha = alpha_from_poses(uav.p, uav.q, tip.p, self.offset)
        self.gs.bus.publish("tip/state", TipState(tip.t, tip.p, alpha, "mocap"))

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1
        self.monitor.reject()
        if sum(self.rejected.values()) in (1, 100, 10000):
            log.warning("mocap: rejected a pose (%s); %s so far", why, self.rejected)

    # ------------------------------------------------------------------ dropouts

    def poll(self, now: float | None = None) -> None:
        """Count each body's dropouts; raise or clear its alarm (called every 50 ms)."""
        now = time.monotonic() if now is None else now
        in_grace = now - self.started < self.s.grace_s
        for b in self.bodies.values():
            if b.seen is None:
                continue  # never tracked: the `mocap` link monitor says so, no alarm per body
            stale = now - b.seen > self.s.body_timeout_s
            alarm_id = f"mocap.{b.name}.lost"
            if stale:
                if b.dropout_since is None:
                    b.dropout_since = b.seen + self.s.body_timeout_s
                    b.dropouts += 1
                if b.lost or in_grace or now - b.dropout_since < self.s.dropout_debounce_s:
                    continue  # raised already; or still starting; or not long enough to matter
                b.lost = True
                critical = b.name == "uav" and self.vision_enabled
                self.gs.alarms.raise_(
                    alarm_id, "critical" if critical else "warning", "mocap",
                    f"motion capture lost the {b.name} (no pose for "
                    f"{self.s.body_timeout_s + self.s.dropout_debounce_s:g} s)"
                    + ("; the autopilot has no position source" if critical else ""),
                )
            else:
                if b.dropout_since is not None and not b.lost:
                    b.short_dropouts += 1
                b.dropout_since = None
                if b.lost:
                    b.lost = False
                    self.gs.alarms.clear(alarm_id)

    async def watch(self) -> None:
        while True:
            self.poll()
            await asyncio.sleep(0.05)

    async def consume(self) -> None:
        sub = self.gs.bus.subscribe("mocap/uav", "mocap/tip", maxsize=512)
        try:
            async for topic, msg in sub:
                self.on_pose(topic, msg)
        finally:
            sub.close()

    # ------------------------------------------------------------------ mocap -> autopilot

    def _queue_vision(self, t: float, p: tuple[float, float, float],
                      q: tuple[float, float, float, float], now: float) -> None:
        if now < self._vision_due:
            return
        due = self._vision_due + self.vision_interval_s
        # keep the average rate through jitter, but do not burst after a gap
        self._vision_due = due if now - due < self.vision_interval_s else now + self.vision_interval_s
        cmd = VisionPoseCommand(t, p, q, int(round(t * 1e6)))
        if self._vision_q.full():
            self._vision_q.get_nowait()  # the newest pose is the one worth sending
            self.vision.dropped += 1
        self._vision_q.put_nowait(cmd)
        self.vision.queued += 1

    async def forward_vision(self) -> None:
        while True:
            cmd = await self._vision_q.get()
            result = await self.gs.bus.request("cmd/vehicle/vision", cmd, timeout_s=0.5)
            if result.ok:
                self.vision.sent += 1
                self._vision_stamps.append(time.monotonic())
                del self._vision_stamps[:-200]
                if self._vision_fail_run:
                    self._vision_fail_run = 0
                    self.gs.alarms.clear("mocap.vision")
            else:
                self.vision.failed += 1
                self.vision.last = f"{result.status}: {result.detail}"
                now = time.monotonic()
                if self._vision_fail_run == 0:
                    self._vision_fail_since = now
                self._vision_fail_run += 1
                # ArduPilot's EKF gives up on external navigation after ~0.5 s without it
                if self._vision_fail_run >= 10 or now - self._vision_fail_since >= 0.3:
                    self.gs.alarms.raise_("mocap.vision", "critical", "mocap",
                                          "mocap poses are not reaching the autopilot")

    def vision_rate_hz(self, window_s: float = 2.0) -> float:
        now = time.monotonic()
        return sum(1 for s in self._vision_stamps if now - s <= window_s) / window_s

    # ------------------------------------------------------------------ /api/state

    def state(self) -> dict[str, Any]:
        now = time.monotonic()
        return {
            "bodies": {
                b.name: {"tracking": b.seen is not None and not b.lost
                         and now - b.seen <= self.s.body_timeout_s,
                         "age_s": None if b.seen is None else now - b.seen,
                         "rx": b.rx, "dropouts": b.dropouts, "short_dropouts": b.short_dropouts,
                         "position": list(b.p) if b.seen is not None else None}
                for b in self.bodies.values()
            },
            "rejected": dict(self.rejected),
            "to_autopilot": {"enabled": self.vision_enabled, "rate_hz": self.vision_rate_hz(),
                             **dataclasses.asdict(self.vision)},
        }
