"""The wire format between the main process and the relay process (one `SOCK_SEQPACKET` pair).

A Unix `SOCK_SEQPACKET` socketpair keeps message boundaries, is reliable and ordered, and
reports the peer's death as EOF (a `recv` of b""): the relay's proof that main is gone. The
relay's end is passed to it with `subprocess.Popen(pass_fds=...)` (`devices/process.py`'s `Helper`). Every message starts with a
one-byte tag:

| tag | direction | body |
| --- | --- | --- |
| `H` | main -> relay | nothing: the heartbeat (`[teleop] heartbeat_hz`) |
| `I` | main -> relay | JSON: the init, first (`devices/process.py`'s helper kit): settings, endpoints, ports to bind |
| `C` | main -> relay | JSON `{"op": ..., "id": n, ...}`: a command (`enable`, `disable`, `estop`, `opcode`, `virtual`, `stop`), or `auth` (the token and the API's port, for the command port) |
| `P` | relay -> main | READY, JSON `{"leader": port, "feedback": port, "command": port, "pid": n}` once bound, or `{"error": text}` |
| `A` | relay -> main | JSON `{"id": n, "ok", "status", "detail", "data"}`: the answer to a command |
| `S` | relay -> main | JSON `RelayStatus`: state, counters, alarms, link counters (`status_hz`, and at once on a change) |
| `L` | relay -> main | `LEADER` struct + the source as UTF-8: a leader sample (rate-limited, `bus_rate_hz`); main reads a `LeaderFrame` |
| `R` | relay -> main | `REF` struct: a reference sent to LiCAS (rate-limited, `bus_rate_hz`); main reads a `FollowerFrame` |
| `F` | relay -> main | `FB_T` struct (wall time) + the raw 153-byte feedback datagram (`feedback_publish_hz`) |
| `X` | relay -> main | JSON `{"op", "source", "ok", "status", "detail"}`: a command the relay took on its own command port (main records it on `cmd/teleop`) |

Main reads what the relay sends as frozen dataclasses (`RelayStatus`, `LeaderFrame`,
`FollowerFrame`), each decoded and checked here, once; the relay's hot path packs its structs
as before. The counter keys (`COUNTERS`) are listed here and nowhere else.

Times: `t` is wall-clock (`time.time()`, for the bus messages), `t_mono` is `time.monotonic()`,
which is the same clock in both processes on Linux.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Literal

# the channel's primitives are shared with the MAVLink forwarder's: their one home is devices/channel.py
from groundstation.devices.channel import MAX_MESSAGE, decode_json, encode_json, receive, socketpair  # noqa: F401
from groundstation.devices.process import INIT, READY  # noqa: F401  (the helper kit's two tags)

HEARTBEAT = b"H"
CMD = b"C"
PORTS = READY
ANSWER = b"A"
STATUS = b"S"
LEADER_TAG = b"L"
REF_TAG = b"R"
FEEDBACK_TAG = b"F"
PORT_COMMAND = b"X"

# t, t_mono, playTime, q[8], timeStamp (the leader's)
LEADER = struct.Struct("<ddd8dd")
# t, t_mono (when it was sent), playTime, q[8], clamped-or-limited
REF = struct.Struct("<ddd8d?")
FB_T = struct.Struct("<d")

State = Literal["disabled", "aligning", "tracking", "hold", "estop"]
Severity = Literal["info", "warning", "critical"]
_STATES: dict[Any, State] = {s: s for s in ("disabled", "aligning", "tracking", "hold", "estop")}
_SEVERITIES: dict[Any, Severity] = {s: s for s in ("info", "warning", "critical")}

# the relay's counters, in `RelayStatus.counts` and the `teleop_stats` section of /api/state
COUNTERS = ("leader_valid", "forwarded", "aligning_refs", "clamped", "speed_limited", "send_errors",
            "feedback", "keepalive", "opcodes", "virtual", "holds", "main_lost", "tcp_non_finite")


def fmt_addr(addr: tuple[Any, ...]) -> str:
    """A source address as text: "host:port"."""
    return f"{addr[0]}:{addr[1]}"


@dataclass(frozen=True, slots=True)
class LinkCounters:
    """What the relay counted on one of its ports (main's link monitors are fed with them)."""

    rx: int = 0
    rejected: int = 0
    last_rx: float | None = None


@dataclass(frozen=True)
class RelayStatus:
    """The relay's state as main knows it: one `S` message (`Relay.status()` builds it)."""

    state: State = "disabled"
    reason: str = ""
    selected: str = "leader"
    locked: tuple[str, int] | None = None  # the leader source the relay is locked to
    align_progress: float = 0.0
    period_s: float | None = None
    play: float | None = None  # playTime sent with references (None: no status yet)
    last_rx: float | None = None
    last_sent_t: float = 0.0
    follower_t: float | None = None  # the LiCAS feedback's last arrival (monotonic)
    counts: Mapping[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))
    rejected: Mapping[str, int] = field(default_factory=dict)
    feedback_rejected: Mapping[str, int] = field(default_factory=dict)
    dropped: Mapping[str, int] = field(default_factory=dict)  # samples the relay did not pass to main
    leader_link: LinkCounters = LinkCounters()
    licas_link: LinkCounters = LinkCounters()
    alarms: Mapping[str, tuple[Severity, str]] = field(default_factory=dict)
    main_stale: bool = False
    command_port: Mapping[str, Any] | None = None  # the command port's counters
    t_mono: float = 0.0

    @property
    def locked_text(self) -> str | None:
        return fmt_addr(self.locked) if self.locked else None

    def encode(self) -> bytes:
        # by hand, not `asdict` (its deep copy is 4x the cost): the relay sends one at status_hz
        d = {name: getattr(self, name) for name in _STATUS_FIELDS}
        d["leader_link"] = _link_json(self.leader_link)
        d["licas_link"] = _link_json(self.licas_link)
        return encode_json(STATUS, d)

    @classmethod
    def decode(cls, msg: bytes) -> RelayStatus:
        """An `S` message (ValueError, KeyError or TypeError: not one)."""
        d = decode_json(msg)
        locked = d["locked"]

        def link(v: Mapping[str, Any]) -> LinkCounters:
            last = v["last_rx"]
            return LinkCounters(int(v["rx"]), int(v["rejected"]), None if last is None else float(last))

        def opt(v: Any) -> float | None:
            return None if v is None else float(v)

        def ints(v: Mapping[str, Any]) -> dict[str, int]:
            return {str(k): int(n) for k, n in v.items()}

        return cls(
            state=_STATES[d["state"]], reason=str(d["reason"]), selected=str(d["selected"]),
            locked=(str(locked[0]), int(locked[1])) if locked else None,
            align_progress=float(d["align_progress"]), period_s=opt(d["period_s"]), play=opt(d["play"]),
            last_rx=opt(d["last_rx"]), last_sent_t=float(d["last_sent_t"]), follower_t=opt(d["follower_t"]),
            counts=ints(d["counts"]), rejected=ints(d["rejected"]), feedback_rejected=ints(d["feedback_rejected"]),
            dropped=ints(d["dropped"]), leader_link=link(d["leader_link"]), licas_link=link(d["licas_link"]),
            alarms={str(k): (_SEVERITIES[v[0]], str(v[1])) for k, v in d["alarms"].items()},
            main_stale=bool(d["main_stale"]), command_port=d.get("command_port"), t_mono=float(d["t_mono"]))


_STATUS_FIELDS = tuple(f.name for f in fields(RelayStatus))


def _link_json(c: LinkCounters) -> dict[str, Any]:
    return {"rx": c.rx, "rejected": c.rejected, "last_rx": c.last_rx}


@dataclass(frozen=True, slots=True)
class LeaderFrame:
    """An `L` message: a leader sample the relay took."""

    t: float
    t_mono: float
    play: float
    q_left: tuple[float, float, float, float]
    q_right: tuple[float, float, float, float]
    timestamp: float  # the leader's own timeStamp
    source: str


@dataclass(frozen=True, slots=True)
class FollowerFrame:
    """An `R` message: a reference the relay sent to the LiCAS follower."""

    t: float
    t_mono: float
    play: float
    q_left: tuple[float, float, float, float]
    q_right: tuple[float, float, float, float]
    clamped: bool  # clamped to a joint limit or speed-limited


def leader_message(t: float, t_mono: float, play: float, q: tuple[float, ...] | list[float],
                   timestamp: float, source: str) -> bytes:
    return LEADER_TAG + LEADER.pack(t, t_mono, play, *q, timestamp) + source.encode()


def decode_leader(msg: bytes) -> LeaderFrame:
    v = LEADER.unpack_from(msg, 1)
    return LeaderFrame(v[0], v[1], v[2], (v[3], v[4], v[5], v[6]), (v[7], v[8], v[9], v[10]), v[11],
                       msg[1 + LEADER.size:].decode(errors="replace"))


def ref_message(t: float, t_mono: float, play: float, q: list[float], clamped: bool) -> bytes:
    return REF_TAG + REF.pack(t, t_mono, play, *q, clamped)


def decode_ref(msg: bytes) -> FollowerFrame:
    r = REF.unpack_from(msg, 1)
    return FollowerFrame(r[0], r[1], r[2], (r[3], r[4], r[5], r[6]), (r[7], r[8], r[9], r[10]), bool(r[11]))


def feedback_message(t: float, datagram: bytes) -> bytes:
    return FEEDBACK_TAG + FB_T.pack(t) + datagram


def decode_feedback_message(msg: bytes) -> tuple[float, bytes]:
    """(t, the raw feedback datagram)."""
    return FB_T.unpack_from(msg, 1)[0], msg[1 + FB_T.size:]
