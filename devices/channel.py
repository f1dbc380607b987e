"""The channel between a ground station and a helper process it starts (the teleop relay, the
MAVLink forwarder): a Unix SOCK_SEQPACKET socket pair, so every send is one whole message.

Each message starts with a one-byte tag that the two sides agree on (their formats live with
them: groundstation/teleop/channel.py, groundstation/vehicle/forwarder.py); JSON bodies go
through `encode_json` / `decode_json`. An empty read means the other side is gone.
"""

from __future__ import annotations

import contextlib
import json
import socket
from collections.abc import Callable, Iterator
from typing import Any

MAX_MESSAGE = 65536 + 2  # a UDP datagram's largest payload, with a tag (and an index byte)


def socketpair(buffer: int | None = None) -> tuple[socket.socket, socket.socket]:
    """(the parent's end, the child's end): non-blocking on the parent's, inheritable on the child's.

    Args:
        buffer: SO_SNDBUF / SO_RCVBUF for both ends (None: the system's default), how much a
            stalled reader may fall behind before sends fail.
    """
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    if buffer is not None:
        for s in (a, b):
            for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
                with contextlib.suppress(OSError):
                    s.setsockopt(socket.SOL_SOCKET, opt, buffer)
    a.setblocking(False)
    b.set_inheritable(True)
    return a, b


def receive(sock: socket.socket, limit: int) -> Iterator[bytes]:
    """The messages queued on a non-blocking end, at most `limit`; b"" (last) means the peer is gone."""
    for _ in range(limit):
        try:
            msg = sock.recv(MAX_MESSAGE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            msg = b""
        yield msg
        if not msg:
            return


def serve(sock: socket.socket, limit: int, dispatch: Callable[[bytes], None],
          on_eof: Callable[[], None], on_error: Callable[[bytes], None]) -> None:
    """Hand the queued messages (at most `limit`) to `dispatch`, for a reader callback.

    `on_eof()` when the peer is gone; `on_error(msg)` when `dispatch` raised (called inside the
    `except`, so `log.exception` there shows the cause): one bad message never stops the stream.
    """
    for msg in receive(sock, limit):
        if not msg:
            on_eof()
            return
        try:
            dispatch(msg)
        except Exception:
            on_error(msg)


def encode_json(tag: bytes, obj: dict[str, Any]) -> bytes:
    return tag + json.dumps(obj, separators=(",", ":")).encode()


def decode_json(msg: bytes) -> dict[str, Any]:
    """The JSON body of a tagged message (ValueError if it is not a JSON object)."""
    obj = json.loads(msg[1:])
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    return obj
