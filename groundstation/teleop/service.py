"""LiCAS teleoperation: the AC1 leader -> LiCAS A1 relay, its safety gates, op-codes, feedback.

Data flow (see docs/teleop.md):

    leader UDP (ECI mode 1) --datagram_received--> validate -> source gate -> map -> joint limits
        -> speed limit -> sendto LiCAS (ECI mode 1) -> publish teleop/leader, teleop/reference
    LiCAS feedback UDP --> decode -> latest pose (for aligning) -> licas/feedback (rate-limited)
    keep-alive task: op-code 0 every 0.5 s; cmd/licas/opcode: other op-codes

The relay is event-driven and 1:1: each valid leader sample is forwarded inside the socket
callback itself, before anything is published on the bus, so nothing queues between the
leader and the follower. States (`teleop/state`):

    disabled --enable--> aligning --(within tolerance)--> tracking
    tracking/aligning --(leader silent > hold_timeout_s)--> hold --(leader back)--> aligning
    any --estop--> estop (nothing is sent) --enable--> aligning
    any --disable--> disabled

`aligning` moves the follower from its measured pose (feedback) to the leader's at
`align_speed` rad/s per joint, from a supervised task at `align_rate_hz`, so the arms never jump.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from devices.licas.codec import (
    KEEPALIVE_DATAGRAM,
    MODE_JOINT_POSITION,
    OPCODE_TERMINATE,
    REFERENCE,
    LicasDecodeError,
    decode_feedback,
    encode_opcode,
    unpack_reference,
)
from devices.udp import DrainingReceiver, bind_udp, open_sender, send_quietly
from groundstation.core.config import ConfigError, split_hostport
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import (
    CommandResult,
    FollowerReference,
    LeaderSample,
    LicasFeedback,
    OpcodeCommand,
    TeleopCommand,
    TeleopState,
)

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

LEADER_MODES = frozenset({MODE_JOINT_POSITION})
VIRTUAL = "virtual"
_ZERO_TCP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass
class TeleopSettings:
    """The `[teleop]` table. Angles in rad unless the name says `_deg`.

    Joint vectors are [q1, q2, q3, q4] per arm (LiCAS A1: shoulder pitch, shoulder roll,
    shoulder yaw, elbow; see docs/teleop.md). The leader -> follower map is
    `follower = sign * scale * leader + offset`, per joint.
    """

    leader_allow: list[str] = field(default_factory=list)  # "host:port" or "host"; empty: lock first
    play_time_s: float = 0.0  # 0: the measured leader period (EWMA)
    play_time_min_s: float = 0.001
    play_time_max_s: float = 0.2
    period_ewma_alpha: float = 0.1
    hold_timeout_s: float = 0.1
    virtual_hold_timeout_s: float = 0.5  # the dashboard's virtual leader streams slower
    max_speed: float = 6.0  # rad/s, relative to the last sent reference
    align_speed: float = 0.5  # rad/s per joint while aligning
    align_tolerance: float = 0.05  # rad, max joint error to enter tracking
    align_rate_hz: float = 100.0
    feedback_max_age_s: float = 0.5  # older feedback cannot be aligned from
    feedback_publish_hz: float = 50.0  # licas/feedback bus rate; 0: every packet
    leader_timeout_s: float = 0.5  # link monitor "leader"
    licas_timeout_s: float = 0.5  # link monitor "licas"
    keepalive_period_s: float = 0.5
    opcode_repeat: int = 3  # terminate (-1) is sent this many times ...
    opcode_repeat_interval_s: float = 0.1  # ... this far apart
    lock_release_s: float = 5.0  # a locked leader silent this long may be replaced (not while tracking)
    left_min_deg: list[float] = field(default_factory=lambda: [-90.0, -20.0, -90.0, -150.0])
    left_max_deg: list[float] = field(default_factory=lambda: [90.0, 90.0, 90.0, 150.0])
    right_min_deg: list[float] = field(default_factory=lambda: [-90.0, -90.0, -90.0, -150.0])
    right_max_deg: list[float] = field(default_factory=lambda: [90.0, 20.0, 90.0, 150.0])
    left_sign: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_sign: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    right_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])

    def check(self) -> None:
        """Raise ConfigError naming the `[teleop]` key that is wrong."""
        for name in ("left_min_deg", "left_max_deg", "right_min_deg", "right_max_deg", "left_sign",
                     "right_sign", "left_scale", "right_scale", "left_offset", "right_offset"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) for x in v):
                raise ConfigError(f"[teleop].{name}: expected 4 finite numbers (q1..q4), got {v!r}")
        for side in ("left", "right"):
            lo, hi = getattr(self, f"{side}_min_deg"), getattr(self, f"{side}_max_deg")
            if any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ConfigError(f"[teleop].{side}_min_deg must be below {side}_max_deg joint by joint")
            if any(s not in (1.0, -1.0) for s in getattr(self, f"{side}_sign")):
                raise ConfigError(f"[teleop].{side}_sign: each entry must be 1 or -1")
        for name in ("hold_timeout_s", "virtual_hold_timeout_s", "max_speed", "align_speed",
                     "align_tolerance", "align_rate_hz", "feedback_max_age_s", "leader_timeout_s",
                     "licas_timeout_s", "keepalive_period_s", "play_time_min_s", "play_time_max_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"[teleop].{name}: must be a positive number, got {v!r}")
        if not 0 < self.period_ewma_alpha <= 1:
            raise ConfigError("[teleop].period_ewma_alpha: must be in (0, 1]")
        if self.play_time_s < 0:
            raise ConfigError("[teleop].play_time_s: must be >= 0 (0 = measured leader period)")
        for entry in self.leader_allow:
            _parse_allow(entry)


def _parse_allow(entry: str) -> tuple[str, int | None]:
    host, sep, port = entry.rpartition(":")
    if not sep:
        return entry, None
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        raise ConfigError(f"[teleop].leader_allow: {entry!r} is not 'host' or 'host:port'") from None


def _fmt(addr: tuple[Any, ...]) -> str:
    return f"{addr[0]}:{addr[1]}"


class Teleop:
    """The teleoperation service of one ground station.

    Args:
        gs: the ground station (config, bus, alarms, links, supervisor).
        settings: the `[teleop]` table.
    """

    def __init__(self, gs: Station, settings: TeleopSettings) -> None:
        self.gs = gs
        self.bus = gs.bus
        self.s = settings
        lo = [math.radians(x) for x in settings.left_min_deg + settings.right_min_deg]
        hi = [math.radians(x) for x in settings.left_max_deg + settings.right_max_deg]
        self._lo, self._hi = lo, hi
        self._gain = [a * b for a, b in zip(settings.left_sign + settings.right_sign,
                                            settings.left_scale + settings.right_scale, strict=True)]
        self._offset = list(settings.left_offset + settings.right_offset)
        self._identity = all(g == 1.0 for g in self._gain) and not any(self._offset)
        # hot-path copies of the settings (attribute reads of a dataclass cost on every packet)
        self._max_speed = settings.max_speed
        self._hold_s = settings.hold_timeout_s
        self._alpha = settings.period_ewma_alpha
        self._pt_min, self._pt_max = settings.play_time_min_s, settings.play_time_max_s
        self._play_fixed = settings.play_time_s > 0
        self._play = settings.play_time_s if self._play_fixed else 1.0 / settings.align_rate_hz
        allow = [_parse_allow(e) for e in settings.leader_allow]
        self._allow_hostports = {(h, p) for h, p in allow if p is not None}
        self._allow_hosts = {h for h, p in allow if p is None}
        # state
        self.state = "disabled"
        self.reason = ""
        self.selected = "leader"  # or VIRTUAL
        self.locked: tuple[str, int] | None = None
        self._locked_rx = 0.0
        self._last_rx: float | None = None  # monotonic, the selected source's last valid sample
        self.period_s: float | None = None
        self._target: list[float] | None = None  # mapped + clamped leader pose, 8 joints
        self._target_ts = 0.0
        self._target_clamped = False
        self._last_sent: list[float] | None = None
        self._last_sent_t = 0.0
        self.follower_q: tuple[float, ...] | None = None
        self._follower_t: float | None = None
        self._fb_pub_t = 0.0
        self._fb_pub_period = 1.0 / settings.feedback_publish_hz if settings.feedback_publish_hz > 0 else 0.0
        self._align_ref: list[float] = []
        self._align_dist0 = 0.0
        self.align_progress = 0.0
        self._align_event = asyncio.Event()
        self._limit_alarm = False
        # counters
        self.rejected: dict[str, int] = {}
        self.feedback_rejected: dict[str, int] = {}
        self.counts = {"leader_valid": 0, "forwarded": 0, "aligning_refs": 0, "clamped": 0,
                       "speed_limited": 0, "send_errors": 0, "feedback": 0, "keepalive": 0,
                       "opcodes": 0, "virtual": 0, "holds": 0}
        # links
        self.leader_link = gs.links.add(LinkMonitor("leader", settings.leader_timeout_s))
        self.licas_link = gs.links.add(LinkMonitor("licas", settings.licas_timeout_s))
        # sockets: bound now, so a busy port is an error at start-up, and the real ports are known
        cfg = gs.config
        self.leader_sock = self._bind(cfg.leader, "leader")
        self.feedback_sock = self._bind(cfg.licas_feedback, "licas_feedback")
        self.ref_sock = open_sender(split_hostport(cfg.licas, "licas"))
        self.op_sock = open_sender(split_hostport(cfg.licas_keepalive, "licas_keepalive"))
        self.leader_port = self.leader_sock.getsockname()[1]
        self.feedback_port = self.feedback_sock.getsockname()[1]
        self._receivers: list[DrainingReceiver] = []

    @staticmethod
    def _bind(value: str, name: str) -> socket.socket:
        host, port = split_hostport(value, name)
        try:
            return bind_udp((host, port))
        except OSError as exc:
            raise ConfigError(
                f"{name}: cannot listen on UDP {host}:{port} ({exc.strerror}); another groundstation "
                f"may be running: stop it or pick another address with --{name.replace('_', '-')}"
            ) from None

    # ------------------------------------------------------------ the hot path

    def on_leader_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram on the leader port: validate, gate, forward at once, then publish."""
        now = time.monotonic()
        try:
            v = unpack_reference(data, LEADER_MODES)
        except LicasDecodeError as exc:
            self._reject(exc.reason)
            return
        if addr != self.locked and not self._admit(addr, now):
            return
        if self.selected == VIRTUAL:
            self.leader_link.rx(now)
            self._reject("not_selected")  # the virtual leader is driving: ignore the real one
            return
        self._sample(v, now, addr)
        self._locked_rx = now  # bookkeeping after the send (inside _sample)
        self.leader_link.rx(now)

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.leader_link.reject()

    def _admit(self, addr: tuple[str, int], now: float) -> bool:
        """Source control for a sender that is not the locked one.

        With an allow-list only listed senders qualify; either way the first qualifying sender is
        locked in (so two allowed leaders never fight), until `disable`, or until it has been
        silent for `lock_release_s` outside tracking/aligning. `locked` keeps the address tuple
        exactly as the socket reports it (IPv6 gives 4-tuples), so the hot path's `!=` is exact.
        """
        if (self._allow_hostports or self._allow_hosts) and not (
            (addr[0], addr[1]) in self._allow_hostports or addr[0] in self._allow_hosts
        ):
            self._foreign(addr)
            return False
        if self.locked is None or (
            self.state not in ("tracking", "aligning") and now - self._locked_rx > self.s.lock_release_s
        ):
            self.locked = addr
            self._locked_rx = now
            log.info("teleop: leader locked to %s", _fmt(addr))
            self.gs.alarms.clear("teleop.leader_foreign")
            return True
        self._foreign(addr)
        return False

    def _foreign(self, addr: tuple[str, int]) -> None:
        self._reject("foreign_source")
        locked = _fmt(self.locked) if self.locked else "the allow-list"
        self.gs.alarms.raise_("teleop.leader_foreign", "warning", "teleop",
                              f"leader packets from {_fmt(addr)} ignored: locked to {locked}")

    def _sample(self, v: tuple[float, ...], now: float, source: tuple[str, int] | str) -> None:
        """A valid sample of the selected source (network or virtual): the relay proper.

        Written for speed (list comprehensions, list equality in C, one pack, one send): in
        tracking, the reference is on the wire before anything else is done.
        """
        last = self._last_rx
        self._last_rx = now
        if last is not None:
            dt = now - last
            if 0.0 < dt < self._hold_s:
                p = self.period_s
                self.period_s = p = dt if p is None else p + self._alpha * (dt - p)
                if not self._play_fixed:
                    self._play = self._pt_min if p < self._pt_min else (self._pt_max if p > self._pt_max else p)
        raw = list(v[8:16])
        if not self._identity:
            raw = [g * x + o for g, x, o in zip(self._gain, raw, self._offset, strict=True)]
        q = [a if x < a else (b if x > b else x) for x, a, b in zip(raw, self._lo, self._hi, strict=True)]
        clamped = q != raw
        self._target = q
        self._target_ts = v[16]
        self._target_clamped = clamped
        ref: list[float] | None = None
        limited = False
        if self.state == "tracking":
            ref = q
            last_ref = self._last_sent
            if last_ref is not None:
                step = self._max_speed * (now - self._last_sent_t)
                ref = [a + step if x - a > step else (a - step if a - x > step else x)
                       for x, a in zip(q, last_ref, strict=True)]
                limited = ref != q
            try:
                self.ref_sock.send(REFERENCE.pack(MODE_JOINT_POSITION, self._play, *_ZERO_TCP, *ref, v[16]))
            except OSError:  # no follower listening, a full buffer: counted, never raised
                self.counts["send_errors"] += 1
            self._last_sent = ref
            self._last_sent_t = now
            self.counts["forwarded"] += 1
        elif self.state == "hold":
            self._begin_align(now)
        # everything below runs after the send: bookkeeping and the bus
        counts = self.counts
        counts["leader_valid"] += 1
        if clamped:
            counts["clamped"] += 1
        if limited:
            counts["speed_limited"] += 1
        if clamped != self._limit_alarm:
            self._limit_alarm = clamped
            if clamped:
                self.gs.alarms.raise_("teleop.joint_limit", "warning", "teleop",
                                      "leader beyond the LiCAS A1 joint limits: references clamped")
            else:
                self.gs.alarms.clear("teleop.joint_limit")
        t = time.time()
        src = source if isinstance(source, str) else _fmt(source)
        self.bus.publish("teleop/leader", LeaderSample(t, src, v[1], v[8:12], v[12:16], v[16]))  # type: ignore[arg-type]
        if ref is not None:
            self.bus.publish("teleop/reference", FollowerReference(
                t, MODE_JOINT_POSITION, self._play, (ref[0], ref[1], ref[2], ref[3]),
                (ref[4], ref[5], ref[6], ref[7]), clamped or limited))

    def play_time(self) -> float:
        """playTime sent with references: the configured override, else the leader's period."""
        return self._play

    # ------------------------------------------------------------ feedback

    def on_feedback_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram on the feedback port: decode, keep the latest, publish (rate-limited)."""
        now = time.monotonic()
        try:
            fb = decode_feedback(data)
        except LicasDecodeError as exc:
            self.feedback_rejected[exc.reason] = self.feedback_rejected.get(exc.reason, 0) + 1
            self.licas_link.reject()
            return
        self.licas_link.rx(now)
        self.counts["feedback"] += 1
        self.follower_q = fb.q_left + fb.q_right
        self._follower_t = now
        if now - self._fb_pub_t >= self._fb_pub_period:
            self._fb_pub_t = now
            self.bus.publish("licas/feedback", LicasFeedback(
                time.time(), fb.packet_id, fb.p_left, fb.p_right, fb.q_left, fb.q_right, fb.dq_left,
                fb.dq_right, fb.tau_left, fb.tau_right, fb.pwm_left, fb.pwm_right))

    def feedback_fresh(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self._follower_t is not None and now - self._follower_t <= self.s.feedback_max_age_s

    # ------------------------------------------------------------ states

    def _set_state(self, state: str, reason: str = "") -> None:
        changed = state != self.state or reason != self.reason
        self.state = state
        self.reason = reason
        if state != "aligning":
            self.align_progress = 1.0 if state == "tracking" else 0.0
        if changed:
            if state == "hold" and reason.startswith("leader silent"):
                self.counts["holds"] += 1
            log.info("teleop: %s%s", state, f" ({reason})" if reason else "")
            self._publish_state()

    def _publish_state(self) -> None:
        source = VIRTUAL if self.selected == VIRTUAL else (_fmt(self.locked) if self.locked else None)
        self.bus.publish("teleop/state", TeleopState(time.time(), self.state, self.reason,  # type: ignore[arg-type]
                                                     source, self.align_progress))

    def _hold_timeout(self) -> float:
        return self.s.virtual_hold_timeout_s if self.selected == VIRTUAL else self.s.hold_timeout_s

    def _begin_align(self, now: float) -> None:
        """Start aligning from the measured pose; stay in hold if there is none to start from."""
        if self._target is None:
            self._set_state("hold", "waiting for the leader")
            return
        if not self.feedback_fresh(now) or self.follower_q is None:
            self._set_state("hold", "no follower feedback: cannot align safely")
            return
        # from the measured pose, but never from outside the joint limits: a corrupt (finite)
        # feedback packet would otherwise start the alignment, and its references, out there
        self._align_ref = [a if x < a else (b if x > b else x)
                           for x, a, b in zip(self.follower_q, self._lo, self._hi, strict=True)]
        self._align_dist0 = max(abs(a - b) for a, b in zip(self._target, self._align_ref, strict=True))
        self.align_progress = 0.0
        self._set_state("aligning", "moving the follower to the leader's pose")
        self._align_event.set()

    async def align_task(self) -> None:
        """Generates the aligning references at `align_rate_hz` whenever the state is aligning."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.s.align_rate_hz
        while True:
            self._align_event.clear()
            if self.state != "aligning":
                await self._align_event.wait()
                continue
            prev = time.monotonic()
            next_t = loop.time()
            ticks = 0
            while self.state == "aligning":
                now = time.monotonic()
                self._align_tick(now, min(now - prev, 2 * period) if ticks else period)
                prev = now
                ticks += 1
                if ticks % 10 == 0 and self.state == "aligning":
                    self._publish_state()
                next_t += period
                delay = next_t - loop.time()
                if delay < -period:  # fell far behind (a stalled loop): do not burst to catch up
                    next_t = loop.time()
                    delay = 0.0
                await asyncio.sleep(max(delay, 0.0))

    def _align_tick(self, now: float, dt: float) -> None:
        target = self._target
        if target is None:
            return
        if not self.feedback_fresh(now) or self.follower_q is None:
            self._set_state("hold", "follower feedback lost while aligning")
            return
        step = min(self.s.align_speed, self.s.max_speed) * dt
        ref = self._align_ref
        for i in range(8):
            d = target[i] - ref[i]
            ref[i] += step if d > step else (-step if d < -step else d)
        play = 1.0 / self.s.align_rate_hz
        if not send_quietly(self.ref_sock, REFERENCE.pack(MODE_JOINT_POSITION, play, *_ZERO_TCP, *ref,
                                                          self._target_ts)):
            self.counts["send_errors"] += 1
        self._last_sent = list(ref)
        self._last_sent_t = now
        self.counts["aligning_refs"] += 1
        self.bus.publish("teleop/reference", FollowerReference(
            time.time(), MODE_JOINT_POSITION, play, (ref[0], ref[1], ref[2], ref[3]),
            (ref[4], ref[5], ref[6], ref[7]), self._target_clamped))
        d_ref = max(abs(a - b) for a, b in zip(target, ref, strict=True))
        d_meas = max(abs(a - b) for a, b in zip(target, self.follower_q, strict=True))
        if self._align_dist0 > 0:
            self.align_progress = max(0.0, min(1.0, 1.0 - d_meas / self._align_dist0))
        if d_ref <= self.s.align_tolerance and d_meas <= self.s.align_tolerance:
            self._set_state("tracking", "")

    async def watchdog_task(self) -> None:
        """Hold when the selected leader has been silent longer than the hold timeout."""
        while True:
            if self.state in ("tracking", "aligning") and self._last_rx is not None:
                timeout = self._hold_timeout()
                silent = time.monotonic() - self._last_rx
                if silent > timeout:
                    self._set_state("hold", f"leader silent for {silent * 1000:.0f} ms")
                else:
                    # sleep to the deadline: one wake-up per timeout while the leader streams
                    await asyncio.sleep(timeout - silent + 0.001)
                    continue
            await asyncio.sleep(0.01)

    # ------------------------------------------------------------ requests

    async def on_teleop_command(self, cmd: TeleopCommand) -> CommandResult:
        """`cmd/teleop`: enable (source "virtual" selects the virtual leader), disable, estop."""
        action = getattr(cmd, "action", None)
        if action == "estop":
            self._set_state("estop", f"emergency stop ({cmd.source})")
            return CommandResult(True, "accepted", "teleoperation emergency stop: no references sent",
                                 data={"state": self.state})
        if action == "disable":
            self._set_state("disabled", f"disabled ({cmd.source})")
            self.locked = None
            self.gs.alarms.clear("teleop.leader_foreign")
            return CommandResult(True, "accepted", "teleoperation disabled", data={"state": self.state})
        if action != "enable":
            return CommandResult(False, "invalid", f"unknown teleop action {action!r}")
        now = time.monotonic()
        if not self.feedback_fresh(now):
            age = "never" if self._follower_t is None else f"{now - self._follower_t:.1f} s ago"
            return CommandResult(False, "refused",
                                 f"no feedback from the LiCAS follower (last {age}): cannot align safely")
        source = VIRTUAL if cmd.source == VIRTUAL else "leader"
        if source == self.selected and self.state in ("tracking", "aligning"):
            return CommandResult(True, "accepted", f"already {self.state}", data={"state": self.state})
        if source != self.selected:
            self.selected = source
            self._hold_s = self._hold_timeout()  # the period filter follows the source's timeout
            self._last_rx = None
            self.period_s = None
            self._target = None
            if not self._play_fixed:
                self._play = 1.0 / self.s.align_rate_hz
        if self._last_rx is not None and now - self._last_rx <= self._hold_timeout():
            self._begin_align(now)
        else:
            self._set_state("hold", "enabled, waiting for the leader")
        return CommandResult(True, "accepted", f"teleoperation enabled ({source}): {self.state}",
                             data={"state": self.state})

    async def on_virtual_leader(self, sample: LeaderSample) -> CommandResult:
        """`cmd/teleop/virtual_leader`: a dashboard sample through the same relay and gates."""
        if self.selected != VIRTUAL:
            return CommandResult(False, "refused",
                                 "the virtual leader is not selected: enable with source 'virtual'")
        try:
            ql = tuple(float(x) for x in sample.q_left)
            qr = tuple(float(x) for x in sample.q_right)
        except (TypeError, ValueError):
            return CommandResult(False, "invalid", "q_left and q_right must be 4 numbers each")
        if len(ql) != 4 or len(qr) != 4 or not math.isfinite(sum(ql) + sum(qr)):
            return CommandResult(False, "invalid", "q_left and q_right must be 4 finite numbers each")
        self.counts["virtual"] += 1
        self._sample((MODE_JOINT_POSITION, 0.0, *_ZERO_TCP, *ql, *qr, 0.0), time.monotonic(), VIRTUAL)
        return CommandResult(True, "accepted", f"virtual leader sample ({self.state})",
                             data={"state": self.state})

    async def on_opcode(self, cmd: OpcodeCommand) -> CommandResult:
        """`cmd/licas/opcode`: terminate (-1) needs confirm and is sent 3 times 100 ms apart."""
        code = getattr(cmd, "code", None)
        try:
            datagram = encode_opcode(code)  # type: ignore[arg-type]
        except ValueError as exc:
            return CommandResult(False, "invalid", str(exc))
        if code is None or code < OPCODE_TERMINATE:
            return CommandResult(False, "invalid",
                                 f"op-code {code}: use 0 keep-alive, -1 terminate or > 0 a task")
        if code == OPCODE_TERMINATE:
            if not cmd.confirm:
                return CommandResult(False, "refused", "terminate (-1) stops the LiCAS control program; "
                                     "send it again with confirm=true")
            for i in range(self.s.opcode_repeat):
                send_quietly(self.op_sock, datagram)
                self.counts["opcodes"] += 1
                if i + 1 < self.s.opcode_repeat:
                    await asyncio.sleep(self.s.opcode_repeat_interval_s)
            if self.state != "disabled":
                self._set_state("disabled", "LiCAS control program terminated")
            self.gs.alarms.event("teleop.terminated", "warning", "teleop",
                                 "LiCAS control program terminated by the operator")
            return CommandResult(True, "accepted", f"terminate sent {self.s.opcode_repeat} times",
                                 data={"sent": self.s.opcode_repeat})
        ok = send_quietly(self.op_sock, datagram)
        self.counts["opcodes"] += 1
        if not ok:
            return CommandResult(False, "unavailable", f"op-code {code}: the LiCAS port refused it")
        return CommandResult(True, "accepted", f"op-code {code} sent", data={"sent": 1})

    async def keepalive_task(self) -> None:
        """Op-code 0 every `keepalive_period_s`, so the arms detect a lost ground station."""
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            send_quietly(self.op_sock, KEEPALIVE_DATAGRAM)
            self.counts["keepalive"] += 1
            next_t += self.s.keepalive_period_s
            delay = next_t - loop.time()
            if delay < 0:
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(delay)

    # ------------------------------------------------------------ plumbing

    async def io_task(self) -> None:
        """Serve the leader and feedback sockets on the loop (for the lifetime of the task)."""
        for name in ("leader", "feedback"):
            sock: socket.socket = getattr(self, f"{name}_sock")
            if sock.fileno() < 0:  # a restart after a failure: bind the same port again
                cfg = self.gs.config.leader if name == "leader" else self.gs.config.licas_feedback
                host = split_hostport(cfg, name)[0]
                sock = bind_udp((host, getattr(self, f"{name}_port")))
                setattr(self, f"{name}_sock", sock)
        # our own reader, draining the socket per wake-up (see DrainingReceiver)
        receivers = [DrainingReceiver(self.leader_sock, self.on_leader_datagram),
                     DrainingReceiver(self.feedback_sock, self.on_feedback_datagram)]
        for r in receivers:
            r.start()
        self._receivers = receivers
        try:
            await asyncio.Event().wait()
        finally:
            for r in receivers:
                r.close()
            self._receivers = []

    async def close(self) -> None:
        for r in self._receivers:
            r.close()
        for s in (self.leader_sock, self.feedback_sock, self.ref_sock, self.op_sock):
            s.close()

    def stats(self) -> dict[str, Any]:
        """The `teleop_stats` section of `/api/state`."""
        now = time.monotonic()
        return {
            "state": self.state,
            "selected": self.selected,
            "locked": _fmt(self.locked) if self.locked else None,
            "period_s": self.period_s,
            "play_time_s": self.play_time(),
            "leader_rejected": dict(self.rejected),
            "feedback_rejected": dict(self.feedback_rejected),
            "feedback_age_s": None if self._follower_t is None else now - self._follower_t,
            "ports": {"leader": self.leader_port, "feedback": self.feedback_port},
            **self.counts,
        }
