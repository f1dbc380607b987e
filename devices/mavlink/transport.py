"""Byte transports for MAVLink, from pymavlink-style connection strings.

`open_transport(url, on_data)` returns a started `Transport`: `udpin:HOST:PORT` (listen, reply to
the last sender, or to every peer heard with `reply="all"`), `udp:` (= udpin), `udpout:HOST:PORT`
(send there, take its replies), `tcp:HOST:PORT` (client, reconnects with backoff), `tcpin:HOST:PORT`
(server, any number of clients) and serial `/dev/ttyX[,BAUD]` (pyserial, read in a thread and
handed to the loop). Every transport calls `on_data(bytes)` from the event loop as data arrives,
so a caller can act on the raw bytes before any decoding.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
from collections.abc import Callable
from typing import Any

from devices.urls import parse_mavlink_url

log = logging.getLogger(__name__)

DataCallback = Callable[[bytes], None]

class Transport:
    """The common face of every transport: `send`, `close`, counters and the bound address."""

    url: str = ""
    on_data: DataCallback

    def __init__(self) -> None:
        self.tx_bytes = 0
        self.tx_errors = 0
        self.connected = False

    async def start(self) -> None:
        """Bind, listen or connect (a TCP client keeps reconnecting in the background)."""
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        """Queue `data` for the peer(s); never blocks, never raises (errors are counted)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port), e.g. to learn an ephemeral port."""
        return None


# ------------------------------------------------------------------ UDP


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.owner._on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable on udpout when nobody listens yet: not fatal, keep sending.
        self.owner.tx_errors += 1


class UdpTransport(Transport):
    """UDP in either role.

    Args:
        on_data: called with each datagram's bytes, in the datagram callback.
        listen: udpin (bind and reply to senders) or udpout (send to `remote`).
        reply: for udpin, "last" (the last sender, like pymavlink) or "all" (every peer heard).
    """

    def __init__(self, on_data: DataCallback, listen: bool, host: str, port: int,
                 reply: str = "last", broadcast: bool = False) -> None:
        super().__init__()
        self.on_data = on_data
        self.listen = listen
        self.host, self.port = host, port
        self.reply = reply
        self.broadcast = broadcast
        self.peers: dict[Any, None] = {}  # insertion-ordered set of senders (udpin)
        self.last_peer: Any = None if listen else (host, port)
        self._tr: asyncio.DatagramTransport | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        if self.listen:
            tr, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=(self.host, self.port), reuse_port=False)
        else:
            family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            tr, _ = await loop.create_datagram_endpoint(
                lambda: _UdpProtocol(self), local_addr=("::" if family == socket.AF_INET6 else "0.0.0.0", 0),
                family=family, allow_broadcast=self.broadcast or None)
            self.connected = True
        self._tr = tr  # type: ignore[assignment]

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        if self.listen:
            if addr != self.last_peer:
                self.last_peer = addr
                self.peers[addr] = None
                if len(self.peers) > 32:  # bound the set of remembered GCS peers
                    self.peers.pop(next(iter(self.peers)))
            self.connected = True
        self.on_data(data)

    def send(self, data: bytes) -> None:
        tr = self._tr
        if tr is None:
            return
        try:
            if self.listen and self.reply == "all":
                for p in self.peers:
                    tr.sendto(data, p)
            elif self.last_peer is not None:
                tr.sendto(data, self.last_peer)
            else:
                return  # udpin that has not heard anyone yet: nowhere to send
            self.tx_bytes += len(data)
        except OSError:
            self.tx_errors += 1

    def close(self) -> None:
        if self._tr is not None:
            self._tr.close()
            self._tr = None

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._tr is None:
            return None
        sa = self._tr.get_extra_info("sockname")
        return (sa[0], sa[1]) if sa else None


# ------------------------------------------------------------------ TCP


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, on_data: DataCallback, on_lost: Callable[[_StreamProtocol], None]) -> None:
        self.on_data = on_data
        self.on_lost = on_lost
        self.transport: asyncio.Transport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        with contextlib.suppress(OSError):
            sock = transport.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def data_received(self, data: bytes) -> None:
        self.on_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self.on_lost(self)


class TcpClientTransport(Transport):
    """A TCP client that reconnects with exponential backoff (0.5 s .. 5 s)."""

    def __init__(self, on_data: DataCallback, host: str, port: int) -> None:
        super().__init__()
        self.on_data = on_data
        self.host, self.port = host, port
        self._proto: _StreamProtocol | None = None
        self._task: asyncio.Task[None] | None = None
        self._lost = asyncio.Event()
        self.connects = 0

    async def start(self) -> None:
        # The reconnect loop is part of this transport's lifetime, owned and cancelled by close().
        self._task = asyncio.get_running_loop().create_task(self._run(), name=f"tcp:{self.host}:{self.port}")

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        delay = 0.5
        while True:
            try:
                self._lost.clear()
                _, proto = await loop.create_connection(
                    lambda: _StreamProtocol(self.on_data, self._on_lost), self.host, self.port)
                self._proto = proto
                self.connected = True
                self.connects += 1
                delay = 0.5
                await self._lost.wait()
            except OSError as exc:
                log.debug("tcp %s:%s: %s", self.host, self.port, exc)
            self.connected = False
            self._proto = None
            await asyncio.sleep(delay)
            delay = min(delay * 2, 5.0)

    def _on_lost(self, proto: _StreamProtocol) -> None:
        self._lost.set()

    def send(self, data: bytes) -> None:
        p = self._proto
        if p is None or p.transport is None or p.transport.is_closing():
            return
        p.transport.write(data)
        self.tx_bytes += len(data)

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self._proto is not None and self._proto.transport is not None:
            self._proto.transport.close()


class TcpServerTransport(Transport):
    """A TCP server; what it sends goes to every connected client."""

    def __init__(self, on_data: DataCallback, host: str, port: int) -> None:
        super().__init__()
        self.on_data = on_data
        self.host, self.port = host, port
        self.clients: list[_StreamProtocol] = []
        self._server: asyncio.base_events.Server | None = None

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._server = await loop.create_server(
            lambda: self._add(_StreamProtocol(self.on_data, self._on_lost)), self.host, self.port)

    def _add(self, p: _StreamProtocol) -> _StreamProtocol:
        self.clients.append(p)
        self.connected = True
        return p

    def _on_lost(self, p: _StreamProtocol) -> None:
        if p in self.clients:
            self.clients.remove(p)
        self.connected = bool(self.clients)

    def send(self, data: bytes) -> None:
        for p in self.clients:
            if p.transport is not None and not p.transport.is_closing():
                p.transport.write(data)
                self.tx_bytes += len(data)

    def close(self) -> None:
        for p in list(self.clients):
            if p.transport is not None:
                p.transport.close()
        if self._server is not None:
            self._server.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._server is None or not self._server.sockets:
            return None
        sa = self._server.sockets[0].getsockname()
        return (sa[0], sa[1])


# ------------------------------------------------------------------ serial


class SerialTransport(Transport):
    """pyserial in a reader thread (pyserial has no asyncio API); data is handed to the loop.

    Writes go straight to the port: pyserial's write on a USB/UART at telemetry rates returns
    quickly (the kernel buffers); a write timeout bounds the worst case.
    """

    def __init__(self, on_data: DataCallback, device: str, baud: int) -> None:
        super().__init__()
        self.on_data = on_data
        self.device, self.baud = device, baud
        self._port: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    async def start(self) -> None:
        import serial  # type: ignore[import-untyped]

        loop = asyncio.get_running_loop()
        self._port = await loop.run_in_executor(
            None, lambda: serial.serial_for_url(self.device, baudrate=self.baud, timeout=0.1,
                                                write_timeout=0.2))
        self.connected = True

        def reader() -> None:
            while not self._stop.is_set():
                try:
                    data = self._port.read(self._port.in_waiting or 1)
                except Exception as exc:  # device unplugged: report and stop reading
                    log.warning("serial %s: %s", self.device, exc)
                    self.connected = False
                    return
                if data:
                    loop.call_soon_threadsafe(self.on_data, bytes(data))

        self._thread = threading.Thread(target=reader, name=f"serial:{self.device}", daemon=True)
        self._thread.start()

    def send(self, data: bytes) -> None:
        if self._port is None:
            return
        try:
            self._port.write(data)
            self.tx_bytes += len(data)
        except Exception:
            self.tx_errors += 1

    def close(self) -> None:
        self._stop.set()
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.close()


async def open_transport(url: str, on_data: DataCallback, reply: str = "last") -> Transport:
    """Open and start the transport a connection string names.

    Args:
        url: a pymavlink connection string (see `devices.urls.parse_mavlink_url`).
        on_data: called on the event loop with every chunk of received bytes.
        reply: for udpin, "last" sender (pymavlink's behaviour) or "all" peers heard.
    """
    ep = parse_mavlink_url(url)
    t: Transport
    if ep.kind in ("udpin", "udpout"):
        t = UdpTransport(on_data, ep.kind == "udpin", ep.host, ep.port, reply=reply, broadcast=ep.broadcast)
    elif ep.kind == "tcp":
        t = TcpClientTransport(on_data, ep.host, ep.port)
    elif ep.kind == "tcpin":
        t = TcpServerTransport(on_data, ep.host, ep.port)
    else:
        t = SerialTransport(on_data, ep.device, ep.baud)
    await t.start()
    t.url = url
    return t
