"""The relay's logic: the gates, the state machine and the timers, with sockets injected.

`Relay` is what `groundstation/teleop/relay/loop.py` (the relay process) runs; it knows no process,
no asyncio and no bus, so it can also be driven in-process (tests, benchmarks): feed it
`on_leader_datagram`, `on_feedback_datagram` and `on_main_message`, call `timers(now)` by
`next_deadline(now)`. States and data flow: docs/teleop.md and `loop.py`'s docstring.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from typing import TYPE_CHECKING, Any

from groundstation.devices.licas.codec import (
    FB_Q,
    KEEPALIVE_DATAGRAM,
    MODE_JOINT_POSITION,
    OPCODE_TERMINATE,
    REF_PLAY_TIME,
    REF_Q,
    REF_TIMESTAMP,
    LicasDecodeError,
    encode_opcode,
    pack_joint_reference,
    unpack_feedback,
    unpack_reference,
)
from groundstation.devices.udp import send_quietly
from groundstation.teleop import channel as ch
from groundstation.teleop.settings import TeleopSettings, parse_allow

if TYPE_CHECKING:
    from groundstation.teleop.relay.command_port import CommandPort

log = logging.getLogger("groundstation.teleop.relay")

LEADER_MODES = frozenset({MODE_JOINT_POSITION})
VIRTUAL = "virtual"
STATES = ("disabled", "aligning", "tracking", "hold", "estop")
KINDS = ("leader", "reference", "feedback")


UNITS_FAR = 2 * math.pi  # rad: no A1 joint goes there; a leader there is in another unit
UNITS_STEADY = 50  # consecutive samples (0.05 s at 1 kHz, 0.5 s at 100 Hz) before the alarm
FEEDBACK_MARGIN = 0.5  # rad past the A1's joint limits that a measured pose may still be (overshoot)
# the leader clock's offset estimate may grow this fast (s per s: 1000 ppm, far above any clock's
# drift), so a leader clock that runs slow is followed while a delayed sample still shows its age
TS_CREEP = 1e-3
JOINTS = tuple(f"{side} q{i}" for side in ("left", "right") for i in range(1, 5))

_fmt = ch.fmt_addr


class _Rate:
    """A token bucket (burst 2): at most `rate_hz` on average; 0 lets everything through."""

    __slots__ = ("period", "tokens", "t")

    def __init__(self, rate_hz: float) -> None:
        self.period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.tokens = 2.0
        self.t = 0.0

    def take(self, now: float) -> bool:
        if not self.period:
            return True
        tokens = self.tokens + (now - self.t) / self.period
        self.t = now
        if tokens > 2.0:
            tokens = 2.0
        if tokens >= 1.0:
            self.tokens = tokens - 1.0
            return True
        self.tokens = tokens
        return False


class Relay:
    """The relay proper: gates, state machine, timers. Sockets and the channel are injected.

    Args:
        settings: the `[teleop]` table.
        ref_sock: connected UDP socket to the LiCAS reference port.
        op_sock: connected UDP socket to the LiCAS op-code port.
        chan: the relay's end of the channel to main, or None (no main: in-process use).
        reason: the first state's reason (e.g. "restarted after a failure").
        feedback_from: the LiCAS host's addresses (`--licas`): feedback from any other sender is
            rejected (`foreign_source`); None takes any (in-process use).
    """

    def __init__(self, settings: TeleopSettings, ref_sock: socket.socket, op_sock: socket.socket,
                 chan: socket.socket | None = None, reason: str = "",
                 feedback_from: frozenset[str] | None = None) -> None:
        self.s = settings
        self.ref_sock = ref_sock
        self.op_sock = op_sock
        self.chan = chan
        lo = [math.radians(x) for x in settings.left_min_deg + settings.right_min_deg]
        hi = [math.radians(x) for x in settings.left_max_deg + settings.right_max_deg]
        self._lo, self._hi = lo, hi
        # the leader's unit is converted once, at the input, folded into the per-joint map
        unit = math.pi / 180.0 if settings.leader_unit == "deg" else 1.0
        self._gain = [a * b * unit for a, b in zip(settings.left_sign + settings.right_sign,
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
        allow = [parse_allow(e) for e in settings.leader_allow]
        self._allow_hostports = {(h, p) for h, p in allow if p is not None}
        self._allow_hosts = {h for h, p in allow if p is None}
        self._fb_from = feedback_from
        self._fb_from_text = ", ".join(sorted(feedback_from)) if feedback_from else ""
        # state
        self.state: ch.State = "disabled"
        self.reason = reason
        self.selected = "leader"  # or VIRTUAL
        self.locked: tuple[str, int] | None = None
        self._locked_rx = 0.0
        # the locked leader's timeStamp: the newest seen, and its clock's offset to ours (min of
        # arrival - timeStamp, allowed to creep up at TS_CREEP): docs/teleop.md "Stale and reordered"
        self._ts_newest = -math.inf
        self._ts_off = math.inf
        self._ts_t = 0.0
        self._last_rx: float | None = None  # monotonic, the selected source's last valid sample
        self.period_s: float | None = None
        self._target: list[float] | None = None  # mapped + clamped leader pose, 8 joints
        self._target_ts = 0.0
        self._target_clamped = False
        self._last_sent: list[float] | None = None
        self._last_sent_t = 0.0
        self.follower_q: tuple[float, ...] | None = None
        self._follower_t: float | None = None
        self._align_ref: list[float] = []
        self._align_dist0 = 0.0
        self._align_next = 0.0
        self._align_prev = 0.0
        self._align_ticks = 0
        self._align_deadline = math.inf
        self.align_progress = 0.0
        self._limit_alarm = False
        self._rejoin_blocked = False  # a hold that only a new enable ends (main was lost)
        # the main process
        self.main_rx = time.monotonic()
        self.main_stale = False
        self._main_armed = False  # the watchdog runs from main's first message (start-up is slow)
        self.exit = False
        # alarms this relay has active: id -> [severity, text] (main mirrors them)
        self.alarms: dict[str, tuple[ch.Severity, str]] = {}
        # timers
        self._next_keepalive = time.monotonic()
        self._next_status = 0.0
        self._status_period = 1.0 / settings.status_hz
        self._opcode_queue: list[tuple[float, bytes]] = []  # (when, datagram): terminate repeats
        self._opcode_done: tuple[int, int] | None = None  # (answer id, sent) once the queue is empty
        # the stream to main
        self._rates = {k: _Rate(settings.bus_rate_hz) for k in ("leader", "reference")}
        self._rates["feedback"] = _Rate(settings.feedback_publish_hz)
        self._pending: dict[str, bytes | None] = dict.fromkeys(KINDS)
        self.dropped = dict.fromkeys(KINDS, 0)  # samples main did not get (rate limit, full channel)
        self._dirty = True
        self._rx_delay: float | None = None
        # counters
        self.rejected: dict[str, int] = {}
        self.feedback_rejected: dict[str, int] = {}
        self.counts = dict.fromkeys(ch.COUNTERS[:-1], 0)  # and tcp_non_finite, below
        # link counters (main turns them into its `leader` and `licas` link monitors)
        self.leader_rx = 0
        self.leader_rejected = 0
        self.leader_last_rx: float | None = None
        self.licas_rx = 0
        self.licas_rejected = 0
        self.tcp_non_finite = [0]  # joint-mode leader packets whose unused TCP fields were NaN/Inf
        self._far_run = 0  # consecutive leader samples far outside every joint's range
        self.command_port: CommandPort | None = None  # the relay's own HTTP command port (relay.py sets it)

    # ------------------------------------------------------------ the hot path

    def on_leader_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram on the leader port: validate, gate, forward at once, then report."""
        now = time.monotonic()
        try:
            v = unpack_reference(data, LEADER_MODES, self.tcp_non_finite)
        except LicasDecodeError as exc:
            self._reject(exc.reason)
            return
        if addr != self.locked and not self._admit(addr, now):
            return
        if self.selected == VIRTUAL:
            self._leader_seen(now)
            self._reject("not_selected")  # the virtual leader is driving: ignore the real one
            return
        ts = v[REF_TIMESTAMP]
        if ts != self._ts_newest and not self._fresh(ts, now):
            return
        self._sample(v, now, addr)
        self._locked_rx = now  # bookkeeping after the send (inside _sample)
        self._leader_seen(now)

    def _fresh(self, ts: float, now: float) -> bool:
        """A locked leader's sample whose timeStamp moved: False (counted) if it is older than
        the newest (`reordered`) or arrived later than `hold_timeout_s` after its time
        (`stale`). A leader that never changes its timeStamp skips both (not called)."""
        if ts < self._ts_newest:
            self._reject("reordered")
            if self.state not in ("tracking", "aligning"):  # a restarted leader clock: follow it
                self._ts_newest, self._ts_off, self._ts_t = ts, now - ts, now
            return False
        self._ts_newest = ts
        lag = now - ts
        off = self._ts_off + (now - self._ts_t) * TS_CREEP
        if lag < off:
            off = lag
        self._ts_off, self._ts_t = off, now
        if lag - off > self._hold_s:
            self._reject("stale")
            return False
        return True

    def _ts_reset(self) -> None:
        self._ts_newest, self._ts_off = -math.inf, math.inf

    def _units_check(self, raw: list[float]) -> None:
        """A leader far outside every joint's range, steadily, is in the other unit (degrees read
        as radians): say so, rather than clamp it silently (docs/teleop.md "Units")."""
        if max(abs(x) for x in raw) <= UNITS_FAR:
            self._far_run = 0
            return
        self._far_run += 1
        if self._far_run == UNITS_STEADY:
            other = "degrees" if self.s.leader_unit == "rad" else "a unit larger than degrees"
            self._alarm("teleop.leader_units", "warning",
                        f"leader joint values look like {other} (|q| up to {max(abs(x) for x in raw):.0f} "
                        f"after the {self.s.leader_unit} -> rad map): set [teleop] leader_unit")

    def _leader_seen(self, now: float) -> None:
        self.leader_rx += 1
        self.leader_last_rx = now

    def _reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.leader_rejected += 1

    def _admit(self, addr: tuple[str, int], now: float) -> bool:
        """Source control for a sender that is not the locked one.

        With an allow-list only listed senders qualify; either way the first qualifying sender is
        locked in (so two allowed leaders never fight). The lock survives disable, enable, hold
        and e-stop: only the operator's `release` frees it, or, for a sender on a non-empty
        allow-list, the locked one's silence for `lock_release_s` outside tracking/aligning.
        `locked` keeps the address tuple exactly as the socket reports it (IPv6 gives 4-tuples),
        so the hot path's `!=` is exact.
        """
        listed = bool(self._allow_hostports or self._allow_hosts)
        if listed and not ((addr[0], addr[1]) in self._allow_hostports or addr[0] in self._allow_hosts):
            self._foreign(addr)
            return False
        if self.locked is None or (
            listed and self.state not in ("tracking", "aligning") and now - self._locked_rx > self.s.lock_release_s
        ):
            self.locked = addr
            self._ts_reset()
            self._locked_rx = now
            log.info("teleop: leader locked to %s", _fmt(addr))
            self._clear("teleop.leader_foreign")
            self._dirty = True
            return True
        self._foreign(addr)
        return False

    def _foreign(self, addr: tuple[str, int]) -> None:
        self._reject("foreign_source")
        locked = _fmt(self.locked) if self.locked else "the allow-list"
        self._alarm("teleop.leader_foreign", "warning",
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
        raw = list(v[REF_Q])
        if not self._identity:
            raw = [g * x + o for g, x, o in zip(self._gain, raw, self._offset, strict=True)]
        q = [a if x < a else (b if x > b else x) for x, a, b in zip(raw, self._lo, self._hi, strict=True)]
        clamped = q != raw
        ts = v[REF_TIMESTAMP]
        self._target = q
        self._target_ts = ts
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
                self.ref_sock.send(pack_joint_reference(self._play, ref, ts))
            except OSError:  # no follower listening, a full buffer: counted, never raised
                self.counts["send_errors"] += 1
            self._last_sent = ref
            self._last_sent_t = now
            self.counts["forwarded"] += 1
        elif self.state == "hold" and not self._rejoin_blocked:
            self._begin_align(now)
        # everything below runs after the send: bookkeeping and the stream to main
        counts = self.counts
        counts["leader_valid"] += 1
        if clamped:
            counts["clamped"] += 1
            self._units_check(raw)
        elif self._far_run:
            self._far_run = 0
        if limited:
            counts["speed_limited"] += 1
        if clamped != self._limit_alarm:
            self._limit_alarm = clamped
            if clamped:
                self._alarm("teleop.joint_limit", "warning",
                            "leader beyond the LiCAS A1 joint limits: references clamped")
            else:
                self._clear("teleop.joint_limit")
        if self.chan is None:
            return
        t = time.time()
        src = source if isinstance(source, str) else _fmt(source)
        self._stream("leader", ch.leader_message(t, now, v[REF_PLAY_TIME], v[REF_Q], ts, src), now)
        if ref is not None:
            self._stream("reference", ch.ref_message(t, now, self._play, ref, clamped or limited), now)

    def play_time(self) -> float:
        """playTime sent with references: the configured override, else the leader's period."""
        return self._play

    # ------------------------------------------------------------ feedback

    def on_feedback_datagram(self, data: bytes, addr: tuple[str, int]) -> None:
        """One datagram on the feedback port: decode, keep the latest, report (rate-limited)."""
        now = time.monotonic()
        if self._fb_from is not None and addr[0] not in self._fb_from:
            self.feedback_rejected["foreign_source"] = self.feedback_rejected.get("foreign_source", 0) + 1
            self.licas_rejected += 1
            if "teleop.feedback_foreign" not in self.alarms:
                self._alarm("teleop.feedback_foreign", "warning",
                            f"LiCAS feedback from {_fmt(addr)} ignored: only the LiCAS host "
                            f"({self._fb_from_text}, --licas) is taken")
            return
        try:
            v = unpack_feedback(data)
        except LicasDecodeError as exc:
            self.feedback_rejected[exc.reason] = self.feedback_rejected.get(exc.reason, 0) + 1
            self.licas_rejected += 1
            return
        q = v[FB_Q]
        if any(x < a - FEEDBACK_MARGIN or x > b + FEEDBACK_MARGIN
               for x, a, b in zip(q, self._lo, self._hi, strict=True)):
            # a pose no A1 can be in (a corrupted or forged datagram): aligning would start from it
            self.feedback_rejected["out_of_range"] = self.feedback_rejected.get("out_of_range", 0) + 1
            self.licas_rejected += 1
            return
        self.licas_rx += 1
        self.counts["feedback"] += 1
        self.follower_q = q
        self._follower_t = now
        if "teleop.feedback_lost" in self.alarms:
            self._clear("teleop.feedback_lost")
        if self.chan is not None:
            self._stream("feedback", ch.feedback_message(time.time(), data), now)

    def feedback_fresh(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        return self._follower_t is not None and now - self._follower_t <= self.s.feedback_max_age_s

    # ------------------------------------------------------------ states

    def _set_state(self, state: ch.State, reason: str = "") -> None:
        changed = state != self.state or reason != self.reason
        self.state = state
        self.reason = reason
        if state != "aligning":
            self.align_progress = 1.0 if state == "tracking" else 0.0
        if changed:
            if state == "hold" and reason.startswith("leader silent"):
                self.counts["holds"] += 1
            log.info("teleop: %s%s", state, f" ({reason})" if reason else "")
            self._dirty = True
            self.flush_status()  # every transition reaches main, even one that lasts a tick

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
        # from the measured pose, inside the limits: nothing past them is ever sent to the arms
        self._align_ref = [a if x < a else (b if x > b else x)
                           for x, a, b in zip(self.follower_q, self._lo, self._hi, strict=True)]
        self._align_dist0 = max(abs(a - b) for a, b in zip(self._target, self._align_ref, strict=True))
        self.align_progress = 0.0
        self._set_state("aligning", "moving the follower to the leader's pose")
        self._align_next = now
        self._align_ticks = 0
        # the time the reference needs from here at align_speed, plus align_timeout_s to settle
        speed = min(self.s.align_speed, self.s.max_speed)
        self._align_deadline = now + self._align_dist0 / speed + self.s.align_timeout_s

    def _align_due(self, now: float) -> None:
        """The aligning timer at `align_rate_hz` (was the `teleop.align` task)."""
        period = 1.0 / self.s.align_rate_hz
        dt = min(now - self._align_prev, 2 * period) if self._align_ticks else period
        self._align_prev = now
        self._align_ticks += 1
        self._align_tick(now, dt)
        if self._align_ticks % 10 == 0 and self.state == "aligning":
            self._dirty = True  # the progress, to main
        self._align_next += period
        if self._align_next < now - period:  # fell far behind (a stall): do not burst to catch up
            self._align_next = now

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
        if not send_quietly(self.ref_sock, pack_joint_reference(play, ref, self._target_ts)):
            self.counts["send_errors"] += 1
        self._last_sent = list(ref)
        self._last_sent_t = now
        self.counts["aligning_refs"] += 1
        if self.chan is not None:
            self._stream("reference", ch.ref_message(time.time(), now, play, ref, self._target_clamped), now)
        d_ref = max(abs(a - b) for a, b in zip(target, ref, strict=True))
        d_meas = max(abs(a - b) for a, b in zip(target, self.follower_q, strict=True))
        if self._align_dist0 > 0:
            self.align_progress = max(0.0, min(1.0, 1.0 - d_meas / self._align_dist0))
        if d_ref <= self.s.align_tolerance and d_meas <= self.s.align_tolerance:
            self._set_state("tracking", "")
            self._clear("teleop.align_timeout")
        elif now > self._align_deadline:
            self._align_timed_out(target, now)

    def _align_timed_out(self, target: list[float], now: float) -> None:
        """Aligning that did not converge: hold, with the joint that lags, until a new enable."""
        q = self.follower_q or ()
        errs = [abs(a - b) for a, b in zip(target, q, strict=False)]
        j = max(range(len(errs)), key=errs.__getitem__) if errs else 0
        lag = (f"{JOINTS[j]} is {errs[j]:.3f} rad from the leader (measured {q[j]:.3f}, leader "
               f"{target[j]:.3f})") if errs else "no measured pose"
        text = (f"aligning did not converge {self.s.align_timeout_s:g} s after the reference could have "
                f"arrived ([teleop] align_timeout_s): {lag}")
        self._rejoin_blocked = True
        self._set_state("hold", f"{text}: enable again to retry")
        self._alarm("teleop.align_timeout", "warning", text)

    # ------------------------------------------------------------ timers

    def timers(self, now: float) -> None:
        """Every deadline that has passed: watchdogs, aligning, keep-alive, op-codes, status."""
        state = self.state
        # the selected leader silent: hold (was the `teleop.watchdog` task)
        if state in ("tracking", "aligning") and self._last_rx is not None:
            silent = now - self._last_rx
            if silent > self._hold_timeout():
                self._set_state("hold", f"leader silent for {silent * 1000:.0f} ms")
        # the follower's feedback lost while tracking: hold (issue 14 item 5)
        if self.state == "tracking" and not self.feedback_fresh(now):
            age = "never" if self._follower_t is None else f"{(now - self._follower_t) * 1000:.0f} ms"
            self._set_state("hold", f"follower feedback lost ({age}): holding")
            self._alarm("teleop.feedback_lost", "warning",
                        "no LiCAS feedback while tracking: teleop holds until it is back")
        # main silent (hung or stalled): hold, and stay there until a new enable
        if self._main_armed and not self.main_stale and self.chan is not None and \
                now - self.main_rx > self.s.main_watchdog_s:
            self.main_stale = True
            self.counts["main_lost"] += 1
            ms = (now - self.main_rx) * 1000
            log.warning("teleop relay: the main process is silent for %.0f ms", ms)
            if self.state in ("tracking", "aligning", "hold"):
                self._rejoin_blocked = True
                self._set_state("hold", f"ground station main process silent for {ms:.0f} ms: "
                                "enable again to resume")
                self._alarm("teleop.main_stalled", "warning",
                            "the ground station stalled: teleop held; enable again to resume")
        if self.state == "aligning" and now >= self._align_next:
            self._align_due(now)
        if now >= self._next_keepalive:
            send_quietly(self.op_sock, KEEPALIVE_DATAGRAM)
            self.counts["keepalive"] += 1
            self._next_keepalive += self.s.keepalive_period_s
            if self._next_keepalive < now:
                self._next_keepalive = now + self.s.keepalive_period_s
        while self._opcode_queue and now >= self._opcode_queue[0][0]:
            _, datagram = self._opcode_queue.pop(0)
            send_quietly(self.op_sock, datagram)
            self.counts["opcodes"] += 1
            if not self._opcode_queue:
                self._terminated()
        if now >= self._next_status:
            self._next_status = now + self._status_period
            self._flush_pending(now)
            self._dirty = True

    def next_deadline(self, now: float) -> float:
        """The earliest moment `timers` has something to do (the select timeout)."""
        t = min(self._next_keepalive, self._next_status, now + 0.05)
        if self.state in ("tracking", "aligning") and self._last_rx is not None:
            t = min(t, self._last_rx + self._hold_timeout() + 0.0005)
        if self.state == "tracking" and self._follower_t is not None:
            t = min(t, self._follower_t + self.s.feedback_max_age_s + 0.0005)
        if self.state == "aligning":
            t = min(t, self._align_next)
        if self._main_armed and not self.main_stale and self.chan is not None:
            t = min(t, self.main_rx + self.s.main_watchdog_s + 0.0005)
        if self._opcode_queue:
            t = min(t, self._opcode_queue[0][0])
        return t

    # ------------------------------------------------------------ commands from main

    def on_main_message(self, msg: bytes, now: float) -> None:
        """A message from main: any message proves main alive; commands are answered."""
        self.main_rx = now
        self._main_armed = True
        if self.main_stale:
            self.main_stale = False
            log.info("teleop relay: the main process is back")
        if msg[:1] == ch.HEARTBEAT:
            return
        try:
            cmd = ch.decode_json(msg)
        except ValueError:
            log.warning("teleop relay: undecodable message from main (%d bytes)", len(msg))
            return
        op, mid = cmd.get("op"), cmd.get("id", 0)
        sent = cmd.get("t_mono")
        self._rx_delay = (now - sent) * 1e3 if isinstance(sent, float) else None  # main -> here, ms
        if op in ("enable", "disable", "estop", "release"):
            self._answer(mid, *self.command(op, str(cmd.get("source", "api")), now))
        elif op == "auth":  # the API's token, for the relay's own command port (never on the command line)
            if self.command_port is not None:
                self.command_port.set_access(cmd.get("token"), cmd.get("http_port"), cmd.get("http_loopback"))
        elif op == "virtual":
            self._answer(mid, *self._virtual(cmd.get("q"), now))
        elif op == "opcode":
            self._opcode(mid, cmd.get("code"))
        elif op == "stop":
            self.exit = True
        else:
            self._answer(mid, False, "invalid", f"unknown relay command {op!r}")

    def command(self, op: str, source: str, now: float) -> tuple[bool, str, str, dict[str, Any] | None]:
        """enable / disable / estop, from main's channel or the relay's own command port:
        (ok, status, detail, data). The new state reaches main with the next status."""
        if op == "enable":
            return self._enable(source, now)
        if op == "disable":  # the source lock stays: a disable hands the arms to nobody new
            self._set_state("disabled", f"disabled ({source})")
            self._rejoin_blocked = False
            return True, "accepted", "teleoperation disabled", {"state": self.state}
        if op == "release":
            if self.state in ("tracking", "aligning"):
                return False, "refused", (f"the leader lock cannot be released while {self.state}: "
                                          "disable (or e-stop) first"), None
            old = _fmt(self.locked) if self.locked else None
            self.locked = None
            self._ts_reset()
            self._clear("teleop.leader_foreign")
            self._dirty = True
            log.info("teleop: leader lock released (%s, was %s)", source, old)
            return True, "accepted", (f"leader lock released (was {old}): the next valid sender is locked"
                                      if old else "no leader was locked"), {"released": old}
        if op == "estop":
            self._set_state("estop", f"emergency stop ({source})")
            return True, "accepted", "teleoperation emergency stop: no references sent", {"state": self.state}
        return False, "invalid", f"unknown relay command {op!r}", None

    def port_command(self, op: str, source: str, now: float) -> tuple[bool, str, str, dict[str, Any] | None]:
        """A command from the relay's own command port, carried out before its answer is
        written: an enable that starts aligning sends its first reference at once."""
        res = self.command(op, source, now)
        if self.state == "aligning":
            self.timers(now)
        return res

    def port_command_done(self, op: str, source: str, res: tuple[Any, ...]) -> None:
        """After the answer: the new state to main, and the command, which main records (`cmd/teleop`)."""
        self._dirty = True
        self.flush_status()
        self._send(ch.encode_json(ch.PORT_COMMAND, {"op": op, "source": source, "ok": res[0], "status": res[1],
                                                    "detail": res[2]}))

    def _enable(self, src: str, now: float) -> tuple[bool, str, str, dict[str, Any] | None]:
        if not self.feedback_fresh(now):
            age = "never" if self._follower_t is None else f"{now - self._follower_t:.1f} s ago"
            return False, "refused", f"no feedback from the LiCAS follower (last {age}): cannot align safely", None
        self._rejoin_blocked = False
        self._clear("teleop.main_stalled")
        self._clear("teleop.align_timeout")
        source = VIRTUAL if src == VIRTUAL else "leader"
        if source == self.selected and self.state in ("tracking", "aligning"):
            return True, "accepted", f"already {self.state}", {"state": self.state}
        if source != self.selected:
            self.selected = source
            self._hold_s = self._hold_timeout()  # the period filter follows the source's timeout
            self._last_rx = None
            self.period_s = None
            self._target = None
            if not self._play_fixed:
                self._play = 1.0 / self.s.align_rate_hz
            self._dirty = True
        if self._last_rx is not None and now - self._last_rx <= self._hold_timeout():
            self._begin_align(now)
        else:
            self._set_state("hold", "enabled, waiting for the leader")
        return True, "accepted", f"teleoperation enabled ({source}): {self.state}", {"state": self.state}

    def _virtual(self, q: Any, now: float) -> tuple[bool, str, str, dict[str, Any] | None]:
        """A dashboard sample through the same relay and gates (main has checked the values)."""
        if self.selected != VIRTUAL:
            return False, "refused", "the virtual leader is not selected: enable with source 'virtual'", None
        try:
            qs = [float(x) for x in q]
        except (TypeError, ValueError):
            return False, "invalid", "q_left and q_right must be 4 numbers each", None
        if len(qs) != 8 or not math.isfinite(sum(qs)):
            return False, "invalid", "q_left and q_right must be 4 finite numbers each", None
        self.counts["virtual"] += 1
        self._sample((MODE_JOINT_POSITION, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *qs, 0.0), now, VIRTUAL)
        return True, "accepted", f"virtual leader sample ({self.state})", {"state": self.state}

    def _opcode(self, mid: int, code: Any) -> None:
        """Terminate (-1) is sent `opcode_repeat` times `opcode_repeat_interval_s` apart (main
        has asked for the confirmation); the answer comes after the last one."""
        try:
            datagram = encode_opcode(code)
        except ValueError as exc:
            self._answer(mid, False, "invalid", str(exc))
            return
        if code < OPCODE_TERMINATE:
            self._answer(mid, False, "invalid", f"op-code {code}: use 0 keep-alive, -1 terminate or > 0 a task")
            return
        if code == OPCODE_TERMINATE:
            if self._opcode_queue:
                self._answer(mid, False, "refused", "a terminate is already being sent")
                return
            now = time.monotonic()
            n = max(1, self.s.opcode_repeat)
            send_quietly(self.op_sock, datagram)
            self.counts["opcodes"] += 1
            self._opcode_queue = [(now + i * self.s.opcode_repeat_interval_s, datagram) for i in range(1, n)]
            self._opcode_done = (mid, n)
            if not self._opcode_queue:
                self._terminated()
            return
        ok = send_quietly(self.op_sock, datagram)
        self.counts["opcodes"] += 1
        if not ok:
            self._answer(mid, False, "unavailable", f"op-code {code}: the LiCAS port refused it")
            return
        self._answer(mid, True, "accepted", f"op-code {code} sent", {"sent": 1})

    def _terminated(self) -> None:
        if self.state != "disabled":
            self._set_state("disabled", "LiCAS control program terminated")
        if self._opcode_done is not None:
            mid, n = self._opcode_done
            self._opcode_done = None
            self._answer(mid, True, "accepted", f"terminate sent {n} times", {"sent": n})

    def main_gone(self) -> None:
        """EOF on the channel: main died. Hold, and exit (the caller closes the sockets)."""
        if self.state in ("tracking", "aligning"):
            self._set_state("hold", "ground station main process gone")
        log.warning("teleop relay: the main process is gone: holding and exiting")
        self.chan = None
        self.exit = True

    # ------------------------------------------------------------ the stream to main

    def _alarm(self, alarm_id: str, severity: ch.Severity, text: str) -> None:
        old = self.alarms.get(alarm_id)
        if old is None or old[1] != text:
            self.alarms[alarm_id] = (severity, text)
            self._dirty = True

    def _clear(self, alarm_id: str) -> None:
        if self.alarms.pop(alarm_id, None) is not None:
            self._dirty = True

    def _send(self, msg: bytes) -> bool:
        if self.chan is None:
            return False
        try:
            self.chan.send(msg)
            return True
        except (BlockingIOError, InterruptedError):
            return False  # main is not reading (hung): counted by the caller
        except OSError:
            return False  # main gone: the read side sees EOF

    def _stream(self, kind: str, msg: bytes, now: float) -> None:
        """A sample to main, at most at its kind's rate; the newest waits for the next slot."""
        if self._rates[kind].take(now):
            if not self._send(msg):
                self.dropped[kind] += 1
            if self._pending[kind] is not None:
                self._pending[kind] = None
                self.dropped[kind] += 1
            return
        if self._pending[kind] is not None:
            self.dropped[kind] += 1
        self._pending[kind] = msg

    def _flush_pending(self, now: float) -> None:
        """A rate-limited kind's last sample reaches main once its rate allows (the latest
        values on main's bus are then the relay's latest, also after the stream stops)."""
        for kind, msg in self._pending.items():
            if msg is not None and self._rates[kind].take(now):
                self._pending[kind] = None
                if not self._send(msg):
                    self.dropped[kind] += 1

    def status(self) -> ch.RelayStatus:
        return ch.RelayStatus(
            state=self.state, reason=self.reason, selected=self.selected, locked=self.locked,
            align_progress=self.align_progress, period_s=self.period_s, play=self._play,
            last_rx=self._last_rx, last_sent_t=self._last_sent_t, follower_t=self._follower_t,
            counts={**self.counts, "tcp_non_finite": self.tcp_non_finite[0]}, rejected=self.rejected,
            feedback_rejected=self.feedback_rejected, dropped=self.dropped,
            leader_link=ch.LinkCounters(self.leader_rx, self.leader_rejected, self.leader_last_rx),
            licas_link=ch.LinkCounters(self.licas_rx, self.licas_rejected, self._follower_t),
            alarms=self.alarms, main_stale=self.main_stale,
            command_port=self.command_port.stats() if self.command_port is not None else None,
            t_mono=time.monotonic())

    def flush_status(self) -> None:
        """Send the status if something changed since the last one (or the period is due)."""
        if self._dirty and self.chan is not None:
            if self._send(self.status().encode()):
                self._dirty = False

    def _answer(self, mid: int, ok: bool, status: str, detail: str, data: dict[str, Any] | None = None) -> None:
        self._dirty = True
        self.flush_status()  # the new state reaches main before the answer does
        self._send(ch.encode_json(ch.ANSWER, {"id": mid, "ok": ok, "status": status, "detail": detail,
                                              "data": data, "rx_delay_ms": self._rx_delay}))
