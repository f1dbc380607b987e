"""The autopilot's own stamps on our clock, for the exports (`groundstation export --autopilot-time`).

A MAVLink message with `time_boot_ms` (or a `time_usec` below 10^15 µs, i.e. counted from the
autopilot's boot, not from 1970) was sampled at `boot_unix_s + time_boot_ms / 1000` on our
clock, `boot_unix_s` being the autopilot's boot on our clock that TIMESYNC measures
(`vehicle/timesync.py`), to within half the probe's round trip. A recording holds that
estimate as it went (`vehicle/clock` messages, the last one also as the metadata
`autopilot_clock`) and every received packet (`mavlink/raw`); the bus messages made from a
packet (`vehicle/attitude` from ATTITUDE, ...) carry the packet's receive time `t` exactly, which
pairs them with it. `AutopilotTime.from_log` reads both; `wall(...)` uses the estimate nearest
in time (a long flight's clocks drift apart by tens of ppm; the estimate follows at 1 Hz).
"""

from __future__ import annotations

import bisect
import math
import os
from dataclasses import dataclass, field
from typing import Any

from groundstation.core.messages import decode_bytes
from groundstation.recording.reader import LogError, LogReader

# bus topic -> the MAVLink message it is made of (vehicle/service.py), paired by receive time
PAIRED: dict[str, str] = {
    "vehicle/attitude": "ATTITUDE",
    "vehicle/local_position": "LOCAL_POSITION_NED",
    "vehicle/global_position": "GLOBAL_POSITION_INT",
    "vehicle/gps": "GPS_RAW_INT",
}
BOOT_USEC_MAX = 10**15  # µs: 31.7 years from boot; a larger time_usec is Unix time already
COLUMN = "t_autopilot_wall"


def _mavlink() -> Any:
    from pymavlink.dialects.v20 import ardupilotmega

    return ardupilotmega


def stamped_types() -> frozenset[str]:
    """The MAVLink message names that carry a boot-clock stamp (`time_boot_ms` or `time_usec`)."""
    mav = _mavlink()
    out = set()
    for cls in mav.mavlink_map.values():
        if "time_boot_ms" in cls.fieldnames or "time_usec" in cls.fieldnames:
            out.add(cls.msgname)
    return frozenset(out)


def boot_seconds(fields: Any) -> float | None:
    """A message's (object with attributes, or a dict's) own stamp in seconds since the autopilot's
    boot; None without one (or a `time_usec` that is Unix time)."""
    get = fields.get if isinstance(fields, dict) else (lambda k: getattr(fields, k, None))
    ms = get("time_boot_ms")
    if isinstance(ms, int | float) and not isinstance(ms, bool) and ms >= 0:
        return float(ms) / 1e3
    us = get("time_usec")
    if isinstance(us, int | float) and not isinstance(us, bool) and 0 <= us < BOOT_USEC_MAX:
        return float(us) / 1e6
    return None


class PacketDecoder:
    """Raw MAVLink packets -> pymavlink messages (none for a packet that does not decode)."""

    def __init__(self) -> None:
        mav = _mavlink()
        self._mav = mav.MAVLink(None)
        self._mav.robust_parsing = True
        self.types = stamped_types()

    def decode(self, packet: bytes) -> Any | None:
        try:
            msgs = self._mav.parse_buffer(packet)
        except Exception:  # pymavlink raises its own errors on garbage: not a stamp
            return None
        for m in msgs or ():
            if m.get_type() != "BAD_DATA":
                return m
        return None


@dataclass
class AutopilotTime:
    """The recorded boot-clock estimates, and the receive times of the stamped packets."""

    estimates: list[tuple[float, float, float]] = field(default_factory=list)  # (t, boot_unix_s, rtt_ms)
    packets: dict[tuple[str, float], float] = field(default_factory=dict)  # (type, receive t) -> boot s

    @classmethod
    def from_log(cls, path: str | os.PathLike[str], strict: bool = False, salvage: bool = False) -> AutopilotTime:
        """Read the estimates and the stamped packets of an MCAP recording; `LogError` if it has
        no estimate (the autopilot never answered TIMESYNC)."""
        reader = LogReader(path, strict, salvage=salvage)
        at = cls()
        dec = PacketDecoder()
        for rec in reader.messages(["vehicle/clock", "mavlink/raw"]):
            try:
                d = rec.json()
            except ValueError:
                continue
            if not isinstance(d, dict):
                continue
            if rec.topic == "vehicle/clock":
                at.add_estimate(d.get("t"), d.get("boot_unix_s"), d.get("rtt_ms"))
                continue
            if d.get("direction", "in") != "in" or d.get("msg_type") not in dec.types:
                continue
            enc = reader.metadata.get("groundstation", {}).get("bytes_encoding", "hex")
            try:
                m = dec.decode(decode_bytes(str(d.get("data")), enc))
            except ValueError:
                continue
            b = boot_seconds(m) if m is not None else None
            if b is not None and isinstance(d.get("t"), float):
                at.packets[(str(d["msg_type"]), d["t"])] = b
        c = reader.metadata.get("autopilot_clock")
        if not at.estimates and c:
            at.add_estimate(c.get("t"), c.get("boot_unix_s"), c.get("rtt_ms"))
        if not at.estimates:
            raise LogError(f"{path}: no autopilot clock in the recording (no TIMESYNC answer)")
        at.estimates.sort()
        return at

    def add_estimate(self, t: Any, boot: Any, rtt: Any) -> None:
        try:
            tf, bf, rf = float(t), float(boot), float(rtt)
        except (TypeError, ValueError):
            return
        if math.isfinite(tf) and math.isfinite(bf) and bf > 0:
            self.estimates.append((tf, bf, rf))

    def estimate_at(self, t: float) -> tuple[float, float]:
        """(boot_unix_s, rtt_ms) of the estimate nearest to our time `t`."""
        i = bisect.bisect_left(self.estimates, (t,))
        near = [e for e in self.estimates[max(0, i - 1):i + 1]]
        e = min(near, key=lambda e: abs(e[0] - t))
        return e[1], e[2]

    def wall(self, boot_s: float, t: float) -> float:
        """A stamp `boot_s` seconds from the autopilot's boot, received at our `t`, on our clock."""
        return self.estimate_at(t)[0] + boot_s

    def for_record(self, topic: str, d: dict[str, Any]) -> float | None:
        """A recorded message's autopilot stamp on our clock: its own `time_boot_ms`/`time_usec`,
        or the one of the packet it was made of; None when it has none."""
        t = d.get("t")
        if not isinstance(t, int | float) or isinstance(t, bool):
            return None
        b = boot_seconds(d)
        if b is None:
            kind = PAIRED.get(topic)
            b = self.packets.get((kind, float(t))) if kind else None
        return None if b is None else self.wall(b, float(t))


@dataclass(frozen=True)
class TlogClock:
    """The boot clock as a `.tlog` shows it by itself (`clock_from_tlog`)."""

    boot_unix_s: float
    rtt_ms: float
    samples: int
    system_boot_unix_s: float


def clock_from_tlog(path: str | os.PathLike[str], max_rtt_s: float = 2.0) -> TlogClock | None:
    """The autopilot's boot on our clock from a `.tlog` alone, read with pymavlink's mavutil.

    A tlog holds the received packets, among them the autopilot's TIMESYNC answers to our probes
    (`tc1` its boot clock in ns, `ts1` our Unix ns when we sent the probe), each stamped with
    when it arrived; so `(ts1 + arrival) / 2 - tc1` is the boot epoch, to within half the round
    trip `arrival - ts1`, and the shortest round trip wins (as `vehicle/timesync.py` does live).
    An answer to another party's probe on a clock not ours shows a round trip outside
    [0, `max_rtt_s`] and is left out. SYSTEM_TIME gives the autopilot's own (GPS) idea.
    None without an answer.
    """
    from groundstation.devices.mavlink.link import _mavutil

    best: tuple[float, float] | None = None  # (rtt s, boot epoch s)
    n = 0
    system = math.nan
    conn = _mavutil().mavlink_connection(str(path), robust_parsing=True)
    try:
        while True:
            m = conn.recv_match(type=["TIMESYNC", "SYSTEM_TIME"])
            if m is None:
                break
            if m.get_type() == "SYSTEM_TIME":
                if int(m.time_unix_usec) > 0:
                    system = int(m.time_unix_usec) / 1e6 - int(m.time_boot_ms) / 1e3
                continue
            if int(m.tc1) <= 0:
                continue  # a request, not an answer
            arrival = float(m._timestamp)
            rtt = arrival - int(m.ts1) / 1e9
            if not 0 <= rtt <= max_rtt_s:
                continue
            n += 1
            boot = (int(m.ts1) / 1e9 + arrival) / 2 - int(m.tc1) / 1e9
            if best is None or rtt < best[0]:
                best = (rtt, boot)
    finally:
        conn.close()
    return None if best is None else TlogClock(best[1], best[0] * 1e3, n, system)
