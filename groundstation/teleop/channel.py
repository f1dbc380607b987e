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
| `S` | relay -> main | JSON status: state, counters, alarms, link counters (`status_hz`, and at once on a change) |
| `L` | relay -> main | `LEADER` struct + the source as UTF-8: a leader sample (rate-limited, `bus_rate_hz`) |
| `R` | relay -> main | `REF` struct: a reference sent to LiCAS (rate-limited, `bus_rate_hz`) |
| `F` | relay -> main | `FB_T` struct (wall time) + the raw 153-byte feedback datagram (`feedback_publish_hz`) |
| `X` | relay -> main | JSON `{"op", "source", "ok", "status", "detail"}`: a command the relay took on its own command port (main records it on `cmd/teleop`) |

Times: `t` is wall-clock (`time.time()`, for the bus messages), `t_mono` is `time.monotonic()`,
which is the same clock in both processes on Linux.
"""

from __future__ import annotations

import struct
from typing import Any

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

def leader_message(t: float, t_mono: float, play: float, q: tuple[float, ...] | list[float],
                   timestamp: float, source: str) -> bytes:
    return LEADER_TAG + LEADER.pack(t, t_mono, play, *q, timestamp) + source.encode()


def decode_leader(msg: bytes) -> tuple[tuple[float, ...], str]:
    """(t, t_mono, play, q1..q8, timestamp), source."""
    n = 1 + LEADER.size
    return LEADER.unpack_from(msg, 1), msg[n:].decode(errors="replace")


def ref_message(t: float, t_mono: float, play: float, q: list[float], clamped: bool) -> bytes:
    return REF_TAG + REF.pack(t, t_mono, play, *q, clamped)


def decode_ref(msg: bytes) -> tuple[Any, ...]:
    """(t, t_mono, play, q1..q8, clamped)."""
    return REF.unpack_from(msg, 1)


def feedback_message(t: float, datagram: bytes) -> bytes:
    return FEEDBACK_TAG + FB_T.pack(t) + datagram


def decode_feedback_message(msg: bytes) -> tuple[float, bytes]:
    """(t, the raw feedback datagram)."""
    return FB_T.unpack_from(msg, 1)[0], msg[1 + FB_T.size:]
