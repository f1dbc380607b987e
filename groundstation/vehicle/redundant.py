"""Several MAVLink links to one autopilot (a repeated `--mavlink`: a telemetry radio plus LTE).

Every link's frames pass through here before the vehicle service sees them:

- Each link's health is measured on what it carries: the message rate, the loss by sequence
  number (per source system/component: the gaps in `seq`), and the round trip by TIMESYNC (we
  send `tc1 = 0, ts1 = our ns` on each link once a second; the autopilot answers on the same link).
- A frame that another link already delivered (the same sysid, compid, seq, message id and CRC:
  two radios fed by one router carry the same bytes) is dropped and counted (`duplicates`).
- Links that carry such copies are "mirrored": every frame that is not a copy is delivered, so
  a frame lost on one link arrives by the other and cutting one leaves no gap. Links that carry
  their own streams (ArduPilot's SERIAL1 and SERIAL2: each channel its own sequence numbers)
  are not: then only the active link's frames are delivered, and another link's only after the
  active one has been silent for `failover_s`.
- Commands go out on the active link: the best live one (heard within `link_timeout_s`; the
  lowest loss, then the configured order). The e-stop class (kill, land) and the stream
  requests go out on every live link; heartbeats on every link.
- A link that goes silent while another still hears the vehicle raises the warning
  `mavlink.link_lost` naming it, not `mavlink.lost`; it clears when the link is back.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from groundstation.devices.mavlink.link import MavlinkLink, mavlink
from groundstation.devices.mavlink.transport import transport_state

__all__ = ["LinkHealth", "RedundantLinks", "frame_key"]

MessageCallback = Callable[[Any], None]

# frames remembered per source (sysid, compid) for de-duplication: fewer than the 256 sequence
# numbers, so one source's own frames never meet an earlier one with the same seq and bytes (a
# heartbeat repeats its bytes), while a copy on a slower link has 128 of that source's frames
# (about 1.3 s at ArduPilot's rates) to arrive
DEDUP_WINDOW = 128
MAX_SOURCES = 64  # sources remembered (a flood of made-up sysids cannot grow the table)
# a link is mirrored while this share of its frames (a running mean) are copies of another's, or
# were copied: a heartbeat's bytes can repeat by chance on channels of their own (no timestamp in
# it, and the two sequence numbers meet now and then), a mirrored link copies nearly every frame
MIRROR_ALPHA = 0.05
MIRROR_SHARE = 0.25
TIMESYNC_PERIOD_S = 1.0
LOSS_WINDOW_S = 10.0  # the loss shown and compared is over the last one or two of these windows


def frame_key(m: Any) -> tuple[int, int, int, int, int]:
    """(sysid, compid, seq, msgid, crc) of a decoded frame: equal for the same frame's copies."""
    h = m._header
    buf = m._msgbuf
    # the CRC sits before the signature (13 bytes) when the frame is signed (MAVLink 2 flag 1)
    sig = 13 if buf[0] == 0xFD and buf[2] & 1 else 0
    crc = buf[-2 - sig] | (buf[-1 - sig] << 8)
    return (h.srcSystem, h.srcComponent, h.seq, h.msgId, crc)


class LinkHealth:
    """One link's counters: rate, loss by sequence, latency by TIMESYNC."""

    def __init__(self, index: int, url: str) -> None:
        self.index = index
        self.url = url
        self.rx = 0  # frames decoded on this link
        self.delivered = 0  # of which passed on to the vehicle service
        self.duplicates = 0  # copies of a frame another link delivered first
        self.lost = 0  # frames missing in the sequence numbers
        self.last_rx: float | None = None  # monotonic
        self.rtt_ms: float | None = None
        self.timesync_sent = 0
        self.timesync_answered = 0
        self.tx_commands = 0
        self.mirror = 0.0  # running share of this link's frames that are (or got) copies
        self.was_live = False
        self.live_before = False  # live at the last newly_live() call
        self._seq: dict[tuple[int, int], int] = {}
        self._stamps: deque[float] = deque(maxlen=1000)
        self._ts1: dict[int, float] = {}  # our TIMESYNC ts1 -> monotonic sent
        # (rx, lost) of the current and the previous LOSS_WINDOW_S, and when the current began
        self._win = [0, 0]
        self._prev_win = [0, 0]
        self._win_start = 0.0

    def copied(self, is_copy: bool) -> None:
        self.mirror += MIRROR_ALPHA * ((1.0 if is_copy else 0.0) - self.mirror)

    @property
    def mirrored(self) -> bool:
        return self.mirror > MIRROR_SHARE

    def on_frame(self, m: Any, now: float) -> None:
        self.rx += 1
        self.last_rx = now
        self._stamps.append(now)
        if now - self._win_start >= LOSS_WINDOW_S:
            self._prev_win, self._win, self._win_start = self._win, [0, 0], now
        self._win[0] += 1
        h = m._header
        src = (h.srcSystem, h.srcComponent)
        last = self._seq.get(src)
        if last is not None:
            gap = (h.seq - last - 1) % 256
            if gap < 128:  # a big jump backwards is a reboot or a reorder, not loss
                self.lost += gap
                self._win[1] += gap
        self._seq[src] = h.seq

    def rate_hz(self, now: float, window_s: float = 2.0) -> float:
        n = 0
        for t in reversed(self._stamps):
            if now - t > window_s:
                break
            n += 1
        return n / window_s

    def loss_pct(self) -> float:
        """Frames missing by sequence, % of those sent, over the last 10 to 20 s."""
        rx = self._win[0] + self._prev_win[0]
        lost = self._win[1] + self._prev_win[1]
        return 100.0 * lost / (rx + lost) if rx + lost else 0.0

    def live(self, now: float, timeout_s: float) -> bool:
        return self.last_rx is not None and now - self.last_rx <= timeout_s

    def as_dict(self, now: float, timeout_s: float, active: bool) -> dict[str, Any]:
        return {"index": self.index, "url": self.url, "live": self.live(now, timeout_s), "active": active,
                "rate_hz": round(self.rate_hz(now), 1), "rx": self.rx, "delivered": self.delivered,
                "duplicates": self.duplicates, "lost": self.lost, "loss_pct": round(self.loss_pct(), 2),
                "rtt_ms": None if self.rtt_ms is None else round(self.rtt_ms, 2),
                "age_s": None if self.last_rx is None else round(now - self.last_rx, 2),
                "mirrored": self.mirrored,
                "tx_commands": self.tx_commands}


class RedundantLinks:
    """The de-duplicating, failing-over front of several `MavlinkLink`s to one autopilot.

    Args:
        links: the links, in the configured order (the first is the preferred one on a tie).
        deliver: the vehicle service's message handler, called once per distinct frame.
        link_timeout_s: a link silent for longer is not live.
        failover_s: how long the active link may be silent before another link's own streams
            are delivered instead.
    """

    def __init__(self, links: list[MavlinkLink], deliver: MessageCallback, link_timeout_s: float = 3.0,
                 failover_s: float = 0.3) -> None:
        self.links = links
        self.deliver = deliver
        self.link_timeout_s = link_timeout_s
        self.failover_s = failover_s
        self.health = [LinkHealth(i, ln.url) for i, ln in enumerate(links)]
        self.active = 0
        self.switches = 0
        # frame key -> (the link it came on first, delivered)
        self._seen: dict[tuple[int, int, int, int, int], tuple[int, bool]] = {}
        self._order: dict[tuple[int, int], deque[tuple[int, int, int, int, int]]] = {}
        self._next_timesync = 0.0
        # inline forwarding (vehicle/service.py): the frames another link delivers while the
        # first one (whose bytes the outputs get) is silent, so a GCS beside us keeps the aircraft
        self.on_failover_bytes: Callable[[bytes], None] | None = None
        for i, ln in enumerate(links):
            ln.on_message = self._handler(i)

    # ------------------------------------------------------------ receive

    def _handler(self, index: int) -> MessageCallback:
        health = self.health[index]

        def on_message(m: Any) -> None:
            now = time.monotonic()
            health.on_frame(m, now)
            if m._type == "TIMESYNC" and m.tc1 != 0:
                sent = health._ts1.pop(int(m.ts1), None)
                if sent is not None:
                    health.timesync_answered += 1
                    health.rtt_ms = (now - sent) * 1000.0
                    return  # the answer to our own probe: health only
            key = frame_key(m)
            entry = self._seen.get(key)
            if entry is not None:
                first, delivered = entry
                if first != index:
                    health.copied(True)
                    self.health[first].copied(True)
                if delivered or first == index:
                    health.duplicates += 1
                    return
                # held back on a standby link, now here too: it has not been delivered yet
                self._seen[key] = (first, True)
            else:
                health.copied(False)
                allowed = index == self.active or health.mirrored \
                    or not self.health[self.active].live(now, self.failover_s)
                self._remember(key, index, allowed)
                if not allowed:
                    return  # the active link carries its own streams: it is the one we follow
            health.delivered += 1
            fwd = self.on_failover_bytes
            if fwd is not None and index != 0 and not self.health[0].live(now, self.failover_s):
                fwd(bytes(m._msgbuf))
            self.deliver(m)
        return on_message

    def _remember(self, key: tuple[int, int, int, int, int], index: int, delivered: bool) -> None:
        self._seen[key] = (index, delivered)
        src = (key[0], key[1])
        order = self._order.get(src)
        if order is None:
            if len(self._order) >= MAX_SOURCES:  # forget the oldest source entirely
                for old in self._order.pop(next(iter(self._order))):
                    self._seen.pop(old, None)
            order = self._order[src] = deque()
        order.append(key)
        if len(order) > DEDUP_WINDOW:
            self._seen.pop(order.popleft(), None)

    # ------------------------------------------------------------ choosing a link

    def choose(self, now: float | None = None) -> int:
        """The active link: the current one while it is live and no better one exists, else the
        best live one (lowest loss in 5 % steps, then the configured order)."""
        now = time.monotonic() if now is None else now
        live = [h for h in self.health if h.live(now, self.failover_s)]
        if not live:
            live = [h for h in self.health if h.live(now, self.link_timeout_s)]
        if not live:
            return self.active

        def score(h: LinkHealth) -> tuple[int, int]:
            return (int(h.loss_pct() // 5), h.index)
        best = min(live, key=score)
        cur = self.health[self.active]
        if cur in live and score(cur)[0] <= score(best)[0]:
            return self.active
        if best.index != self.active:
            self.active = best.index
            self.switches += 1
        return self.active

    def live_links(self, now: float | None = None) -> list[int]:
        now = time.monotonic() if now is None else now
        return [h.index for h in self.health if h.live(now, self.link_timeout_s)]

    # ------------------------------------------------------------ send

    def send(self, msg: Any, everywhere: bool = False) -> bytes:
        """Send on the active link, or on every live link (`everywhere`; every link when none is
        live); the bytes sent on the first of them."""
        now = time.monotonic()
        if everywhere:
            targets = self.live_links(now) or list(range(len(self.links)))
        else:
            targets = [self.choose(now)]
        data = b""
        for i in targets:
            out = self.links[i].send(msg)
            self.health[i].tx_commands += 1
            data = data or out
        return data

    def send_all(self, msg: Any) -> list[bytes]:
        """Send on every link, live or not (heartbeats: a link that comes back hears us at once)."""
        return [ln.send(msg) for ln in self.links]

    def tick(self, now: float | None = None) -> None:
        """Once per watch period: the TIMESYNC probes (1 Hz per link), the active link."""
        now = time.monotonic() if now is None else now
        self.choose(now)
        if now < self._next_timesync:
            return
        self._next_timesync = now + TIMESYNC_PERIOD_S
        for ln, h in zip(self.links, self.health, strict=True):
            ts1 = time.monotonic_ns()
            h._ts1[ts1] = now
            while len(h._ts1) > 8:  # unanswered probes: keep the last few
                h._ts1.pop(next(iter(h._ts1)))
            h.timesync_sent += 1
            ln.send(ln.mav.timesync_encode(0, ts1))

    def newly_live(self, now: float | None = None) -> list[LinkHealth]:
        """Links heard again (or for the first time) since the last call: they need the stream
        requests (ArduPilot keeps message rates per channel)."""
        now = time.monotonic() if now is None else now
        out = []
        for h in self.health:
            live = h.live(now, self.link_timeout_s)
            if live and not h.live_before:
                out.append(h)
            h.live_before = live
        return out

    def lost_links(self, now: float | None = None) -> list[LinkHealth]:
        """Links that were live and are silent now (for the `mavlink.link_lost` warning)."""
        now = time.monotonic() if now is None else now
        out = []
        for h in self.health:
            live = h.live(now, self.link_timeout_s)
            if live:
                h.was_live = True
            elif h.was_live:
                out.append(h)
        return out

    def state(self) -> list[dict[str, Any]]:
        now = time.monotonic()
        out = []
        for ln, h in zip(self.links, self.health, strict=True):
            d = h.as_dict(now, self.link_timeout_s, h.index == self.active)
            d["transport"] = transport_state(ln.transport)
            out.append(d)
        return out


# the commands that go out on every live link (docs/interfaces.md): stop the motors, land, and
# the stream requests (ArduPilot keeps message intervals per channel)
def everywhere_class(msg: Any, force_magic: float) -> bool:
    """True for the e-stop class (kill: a forced disarm; land) and the stream requests."""
    t = msg.get_type()
    if t in ("COMMAND_LONG", "COMMAND_INT"):
        c = msg.command
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            return msg.param1 == 0 and msg.param2 == force_magic
        if c == mavlink.MAV_CMD_NAV_LAND:
            return True
        if c == mavlink.MAV_CMD_DO_SET_MODE:
            return int(msg.param2) == _LAND
        return c in (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,)
    if t == "SET_MODE":
        return int(msg.custom_mode) == _LAND
    return t == "REQUEST_DATA_STREAM"


def _land_mode() -> int:
    from groundstation.devices.mavlink.link import mode_number

    n = mode_number("LAND")
    return -1 if n is None else n


_LAND = _land_mode()
