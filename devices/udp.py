"""Small asyncio UDP helpers shared by the device links and the simulators.

`open_receiver` binds a datagram endpoint that calls a plain function for every datagram (the
call happens inside the protocol's `datagram_received`, so no queue or task sits between the
socket and the handler). `open_sender` returns a connected, non-blocking socket for the hot
path: `sock.send(data)` on a connected UDP socket is the cheapest send Python offers.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Callable

log = logging.getLogger(__name__)

Address = tuple[str, int]
DatagramHandler = Callable[[bytes, Address], None]


class CallbackProtocol(asyncio.DatagramProtocol):
    """Calls `on_datagram(data, addr)` for every datagram; counts socket errors.

    Args:
        on_datagram: the handler; an exception in it is logged and counted, never raised.
    """

    def __init__(self, on_datagram: DatagramHandler) -> None:
        self.on_datagram = on_datagram
        self.errors = 0
        self.handler_errors = 0
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: Address) -> None:
        try:
            self.on_datagram(data, addr)
        except Exception:  # bad input must not take the socket down
            self.handler_errors += 1
            if self.handler_errors < 10:
                log.exception("datagram handler failed on %d bytes from %s", len(data), addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable and the like: the peer is not there yet; nothing to do
        self.errors += 1


def bind_udp(local: Address, rcvbuf: int = 1 << 20) -> socket.socket:
    """A non-blocking UDP socket bound to `local` (port 0: ephemeral). Binding is instant, so
    callers can do it synchronously and fail loudly on a busy port.

    Args:
        local: (host, port) to bind.
        rcvbuf: receive buffer size, large so bursts are not dropped by the kernel.
    Raises:
        OSError: the address cannot be bound.
    """
    family = socket.AF_INET6 if ":" in local[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        sock.bind(local)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


async def attach_receiver(
    sock: socket.socket, on_datagram: DatagramHandler
) -> tuple[asyncio.DatagramTransport, CallbackProtocol]:
    """Serve a bound socket on the running loop: `on_datagram` runs for every datagram.

    Args:
        sock: a bound UDP socket (the transport owns it from now on).
        on_datagram: called with (data, (host, port)) for each datagram.
    """
    loop = asyncio.get_running_loop()
    transport, proto = await loop.create_datagram_endpoint(
        lambda: CallbackProtocol(on_datagram), sock=sock
    )
    return transport, proto  # type: ignore[return-value]


async def open_receiver(
    local: Address, on_datagram: DatagramHandler, rcvbuf: int = 1 << 20
) -> tuple[asyncio.DatagramTransport, CallbackProtocol]:
    """Bind a UDP endpoint on `local` (port 0: ephemeral) that calls `on_datagram`.

    Args:
        local: (host, port) to bind; read the real port with `bound_port(transport)`.
        on_datagram: called with (data, (host, port)) for each datagram.
        rcvbuf: receive buffer size.
    """
    return await attach_receiver(bind_udp(local, rcvbuf), on_datagram)


class DrainingReceiver:
    """Reads a bound socket with `loop.add_reader`, draining every queued datagram per wake-up.

    asyncio's own datagram transport reads one datagram per loop iteration; when the loop has
    other work (a MAVLink stream, the HTTP server), a backlog left by one stall then drains at
    one datagram per iteration, and the latency tail grows by tens of milliseconds. Draining the
    queue in one go clears such a backlog at once.

    Args:
        sock: a bound, non-blocking UDP socket (owned from now on).
        on_datagram: called with (data, (host, port)); its exceptions are logged and counted.
        max_batch: datagrams per wake-up at most, so a flood cannot starve the loop.
    """

    def __init__(self, sock: socket.socket, on_datagram: DatagramHandler, max_batch: int = 256,
                 on_error: Callable[[OSError], None] | None = None) -> None:
        self.sock = sock
        self.on_datagram = on_datagram
        self.max_batch = max_batch
        self.on_error = on_error  # called for a receive error (an ICMP "port unreachable": no peer yet)
        self.errors = 0
        self.handler_errors = 0
        self._loop: asyncio.AbstractEventLoop | None = None

    def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(self.sock.fileno(), self._ready)

    def _ready(self) -> None:
        recv = self.sock.recvfrom
        handler = self.on_datagram
        for _ in range(self.max_batch):
            try:
                data, addr = recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # ICMP errors surface here on some systems: the peer is not there
                self.errors += 1
                if self.on_error is not None:
                    self.on_error(exc)
                return
            try:
                handler(data, addr)
            except Exception:  # bad input must not take the socket down
                self.handler_errors += 1
                if self.handler_errors < 10:
                    log.exception("datagram handler failed on %d bytes from %s", len(data), addr)

    def close(self) -> None:
        if self._loop is not None and self.sock.fileno() >= 0:
            with contextlib.suppress(RuntimeError, ValueError):  # the loop is closed already
                self._loop.remove_reader(self.sock.fileno())
        self._loop = None
        self.sock.close()


def bound_port(transport: asyncio.BaseTransport) -> int:
    """The port a transport is really bound to (after binding port 0)."""
    return int(transport.get_extra_info("sockname")[1])


def open_sender(remote: Address, local: Address | None = None) -> socket.socket:
    """A non-blocking UDP socket connected to `remote`; send with `sock.send(data)`.

    Args:
        remote: (host, port) of the peer.
        local: optional (host, port) to send from.
    """
    family = socket.AF_INET6 if ":" in remote[0] else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        if local is not None:
            sock.bind(local)
        sock.connect(remote)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock


def send_quietly(sock: socket.socket, data: bytes) -> bool:
    """Send a datagram; False (not an exception) if the kernel refused it (no peer, full buffer)."""
    try:
        sock.send(data)
        return True
    except (BlockingIOError, ConnectionRefusedError, InterruptedError, OSError):
        return False
