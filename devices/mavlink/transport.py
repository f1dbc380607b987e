"""Byte transports for MAVLink, from pymavlink-style connection strings.

`open_transport(url, on_data)` returns a started `Transport`: `udpin:HOST:PORT` (listen, reply to
the last sender, or to every peer heard with `reply="all"`), `udp:` (= udpin on an input, = udpout
on an output, as MAVProxy's `--master udp:` listens and its `--out udp:` sends), `udpout:HOST:PORT`
(send there, take its replies), `tcp:HOST:PORT` (client, reconnects with backoff), `tcpin:HOST:PORT`
(server, any number of clients) and serial `/dev/ttyX[,BAUD]` (pyserial, read in a thread and
handed to the loop; an unplugged device is reopened with backoff). Every transport calls `on_data(bytes)` from the event loop as data arrives,
so a caller can act on the raw bytes before any decoding.

A UDP transport can be pinned (`UdpTransport.set_pinning`, what the ground station does on its
vehicle link and its outputs): a listening one then takes datagrams only from the peer that proved
itself (the `prove` check the MAVLink link supplies: a valid frame from the vehicle, signed when
signing is on) and replies only there; a new address is adopted only after the pinned one has been
silent for `silence_s`; a `udpout:` takes datagrams only from the address it sends to. Everything
else is dropped before `on_data` and counted by reason (`refused`, in `transport_state`).

Of the refusals, `alarming` counts those worth an alarm (`mavlink.foreign_source`): valid MAVLink
(the `sniff` check: a frame with a good CRC) from an address that is not the peer's. Garbage
("bad_frame") is counted but never alarms: it cannot command anything (ArduCopter SITL writes its
boot console text to SERIAL0 before any MAVLink). A refusal while no live peer holds the pin is
held per address and judged when one proves itself: from that same address it was the peer's own
link (its boot text, its radio's RADIO_STATUS, a companion before the autopilot's heartbeat) and
is dropped; from any other address it becomes alarming then.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from groundstation.devices.backoff import Backoff
from groundstation.devices.udp import DrainingReceiver, bind_udp
from groundstation.devices.urls import parse_mavlink_url

log = logging.getLogger(__name__)

DataCallback = Callable[[bytes], None]
# A datagram's proof that its sender is the peer: None if it is, else the reason it is not
# ("bad_frame", "unsigned", "other_sysid", "not_a_vehicle", "unproven").
ProveCallback = Callable[[bytes], "str | None"]
# Does a datagram hold valid MAVLink (a frame with a good CRC)? What makes a refusal alarming.
SniffCallback = Callable[[bytes], bool]
GARBAGE = "bad_frame"  # the refusal reason of a datagram that holds no valid frame: never alarming
MAX_PEERS = 32  # remembered peers of a listening transport (reply="all")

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


def transport_state(tr: Transport | None) -> dict[str, Any]:
    """What `/api/state` shows of a transport: connected, and a reconnecting one's counters."""
    if tr is None:
        return {"connected": False}
    out: dict[str, Any] = {"connected": bool(tr.connected)}
    for k in ("connects", "disconnects", "last_error"):
        if hasattr(tr, k):
            out[k] = getattr(tr, k)
    if (p := pin_state(tr)) is not None:
        out["pin"] = p
    return out


def pin_state(tr: Transport | None) -> dict[str, Any] | None:
    """A pinned transport's peer and refusals (`UdpTransport.pin_state`); None if not pinned."""
    fn = getattr(tr, "pin_state", None)
    return fn() if callable(fn) else None


# ------------------------------------------------------------------ UDP


class UdpTransport(Transport):
    """UDP in either role.

    The socket is read with `devices.udp.DrainingReceiver`: every datagram queued is handled in
    one wake-up (asyncio's datagram transport takes one per loop iteration, so on a busy loop
    an autopilot's ~300 messages/s queued up behind everything else and arrived late).

    Args:
        on_data: called with each datagram's bytes, in the datagram callback.
        listen: udpin (bind and reply to senders) or udpout (send to `remote`).
        reply: for udpin, "last" (the last sender, like pymavlink) or "all" (every peer heard).
    """

    # datagrams per wake-up: a 100 ms stall's backlog at ArduPilot's ~300 messages/s in one go,
    # while a flood (every read a datagram) still lets the loop's timers run every few ms
    MAX_BATCH = 32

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
        self._sock: socket.socket | None = None
        self._rx: DrainingReceiver | None = None
        # pinning (set_pinning): off unless asked for, so the simulator keeps serving any GCS
        self.pinning = False
        self.silence_s = 3.0
        self._prove: ProveCallback | None = None
        self._sniff: SniffCallback | None = None
        self._fixed: Any = None  # udpout: the resolved address we send to, the only one heard
        self._pinned: Any = None  # pinning: the peer whose datagrams are taken
        self._peer_rx = 0.0  # monotonic time of the pinned peer's last datagram
        self.refused: dict[str, int] = {}
        self.last_refused: dict[str, Any] | None = None
        # refusals worth an alarm (valid MAVLink from an address not the peer's), and the last one
        self.alarming = 0
        self.last_alarming: dict[str, Any] | None = None
        # valid MAVLink refused while no live peer held the pin, per address: judged at the next pin
        self._pending: dict[Any, tuple[int, dict[str, Any]]] = {}
        self.peer_changes = 0
        self.last_peer_change: dict[str, Any] | None = None

    async def start(self) -> None:
        if self.listen:
            sock = bind_udp((self.host, self.port))
        else:
            family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
            sock = bind_udp(("::" if family == socket.AF_INET6 else "0.0.0.0", 0))
            if self.broadcast:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            else:
                self._fixed = _resolve(self.host, self.port, family)
                if self.pinning:
                    self._pinned = self._fixed
            self.connected = True
        self._sock = sock
        self._rx = DrainingReceiver(sock, self._on_datagram, max_batch=self.MAX_BATCH, on_error=self._on_error)
        self._rx.start()

    def _on_error(self, exc: OSError) -> None:
        # ICMP port unreachable on udpout when nobody listens yet: not fatal, keep sending.
        self.tx_errors += 1

    def set_pinning(self, prove: ProveCallback, silence_s: float = 3.0,
                    sniff: SniffCallback | None = None) -> None:
        """Take datagrams only from the peer that proved itself (see the module docstring).

        Args:
            prove: called with a datagram from an address that is not the pinned peer, while no
                live peer holds the pin; None admits its sender, a string is why it is refused.
            silence_s: how long the pinned peer must be silent before another may take its place.
            sniff: does a datagram refused while the peer talks hold valid MAVLink (then it is
                "foreign_source", else "bad_frame")? None: every such datagram is "foreign_source".
        """
        self._prove = prove
        self._sniff = sniff
        self.silence_s = float(silence_s)
        self.pinning = True
        self.peers.clear()
        self._pinned = self._fixed
        if self.listen:
            self.last_peer = None

    def pin_state(self) -> dict[str, Any] | None:
        """The pin as `/api/state` shows it (None: not pinned)."""
        if not self.pinning:
            return None
        return {"peer": _show(self._pinned), "peer_changes": self.peer_changes,
                "last_peer_change": self.last_peer_change, "refused": dict(self.refused),
                "last_refused": self.last_refused, "alarming": self.alarming,
                "last_alarming": self.last_alarming}

    def _refuse(self, addr: Any, reason: str, live: bool = True) -> None:
        """Count a refusal; `live`: a live peer holds the pin (else valid MAVLink waits, judged
        at the next pin: see the module docstring)."""
        self.refused[reason] = self.refused.get(reason, 0) + 1
        info = {"from": _show(addr), "reason": reason, "t": time.time()}
        self.last_refused = info
        if reason == GARBAGE:
            return
        if live:
            self._alarm(1, info)
            return
        n, _ = self._pending.pop(addr, (0, info))
        self._pending[addr] = (n + 1, info)
        if len(self._pending) > MAX_PEERS:  # bounded: the oldest address is judged foreign now
            old = next(iter(self._pending))
            self._alarm(*self._pending.pop(old))

    def _alarm(self, n: int, info: dict[str, Any]) -> None:
        self.alarming += n
        self.last_alarming = info

    def _judge_pending(self, peer: Any) -> None:
        """A peer proved itself: its own earlier refusals were its link's; the others' foreign."""
        self._pending.pop(peer, None)
        for n, info in self._pending.values():
            self._alarm(n, info)
        self._pending.clear()

    def _stranger(self, data: bytes, addr: Any) -> None:
        """Refuse a datagram from an address other than the live peer's, by what it holds."""
        sniff = self._sniff
        self._refuse(addr, "foreign_source" if sniff is None or sniff(data) else GARBAGE)

    def _admit(self, data: bytes, addr: Any) -> bool:
        """A datagram from an address that is not the pinned peer: adopt its sender or refuse it."""
        if not self.listen and not self.broadcast:
            self._stranger(data, addr)  # udpout: only the address we send to
            return False
        now = time.monotonic()
        old = self._pinned
        silent_s = now - self._peer_rx
        if old is not None and silent_s < self.silence_s and self.reply != "all":
            # the pinned peer is talking: no decoding work for a stranger's datagrams beyond a CRC
            self._stranger(data, addr)
            return False
        prove = self._prove
        reason = prove(data) if prove is not None else None
        if reason is not None:
            # no live peer: held until one proves itself (reply="all" keeps its peers: live)
            self._refuse(addr, reason, live=old is not None and silent_s < self.silence_s)
            return False
        self._judge_pending(addr)
        self._pinned = addr
        self._peer_rx = now
        if self.reply != "all":
            self.peers.clear()
        self.peers[addr] = None
        if len(self.peers) > MAX_PEERS:
            self.peers.pop(next(iter(self.peers)))
        if self.listen:
            self.last_peer = addr
        if old is not None and self.reply != "all":
            self.peer_changes += 1
            self.last_peer_change = {"from": _show(old), "to": _show(addr), "t": time.time(),
                                     "silent_s": round(silent_s, 3)}
            log.warning("%s: the peer %s was silent for %.1f s; now %s", self.url or "udp",
                        _show(old), silent_s, _show(addr))
        return True

    def _on_datagram(self, data: bytes, addr: Any) -> None:
        if self.pinning:
            if addr == self._pinned or addr in self.peers:
                self._peer_rx = time.monotonic()
            elif not self._admit(data, addr):
                return
            self.connected = True
            self.on_data(data)
            return
        if self.listen:
            if addr != self.last_peer:
                self.last_peer = addr
                self.peers[addr] = None
                if len(self.peers) > 32:  # bound the set of remembered GCS peers
                    self.peers.pop(next(iter(self.peers)))
            self.connected = True
        self.on_data(data)

    def send(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            if self.listen and self.reply == "all":
                for p in self.peers:
                    sock.sendto(data, p)
            elif self.last_peer is not None:
                sock.sendto(data, self.last_peer)
            else:
                return  # udpin that has not heard anyone yet: nowhere to send
            self.tx_bytes += len(data)
        except OSError:  # a full send buffer (dropped, as UDP does) or no route
            self.tx_errors += 1

    def close(self) -> None:
        rx, self._rx, self._sock = self._rx, None, None
        if rx is not None:
            rx.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        if self._sock is None:
            return None
        sa = self._sock.getsockname()
        return (sa[0], sa[1]) if sa else None


def _resolve(host: str, port: int, family: int) -> Any:
    """The numeric socket address datagrams from `host:port` arrive from (udpout's peer)."""
    try:
        infos = socket.getaddrinfo(host, port, family, socket.SOCK_DGRAM)
    except OSError:
        return None
    return infos[0][4] if infos else None


def _show(addr: Any) -> list[Any] | None:
    return [addr[0], addr[1]] if addr else None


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
        backoff = Backoff(0.5, 5.0)
        while True:
            try:
                self._lost.clear()
                _, proto = await loop.create_connection(
                    lambda: _StreamProtocol(self.on_data, self._on_lost), self.host, self.port)
                self._proto = proto
                self.connected = True
                self.connects += 1
                backoff.reset()
                await self._lost.wait()
            except OSError as exc:
                log.debug("tcp %s:%s: %s", self.host, self.port, exc)
            self.connected = False
            self._proto = None
            await asyncio.sleep(backoff.next())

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

    A device that goes away (a USB autopilot or a SiK radio unplugged) is closed and reopened
    with exponential backoff (0.2 s .. `max_backoff_s`) until it is back: `connected` is False
    and `last_error` says why in the meantime, and `connects` counts the openings.
    Writes go straight to the port: pyserial's write on a USB/UART at telemetry rates returns
    quickly (the kernel buffers); a write timeout bounds the worst case.
    """

    def __init__(self, on_data: DataCallback, device: str, baud: int, max_backoff_s: float = 2.0) -> None:
        super().__init__()
        self.on_data = on_data
        self.device, self.baud = device, baud
        self.max_backoff_s = max_backoff_s
        self._port: Any = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.connects = 0
        self.disconnects = 0
        self.last_error: str | None = None

    def _open(self) -> Any:
        import serial  # type: ignore[import-untyped]

        return serial.serial_for_url(self.device, baudrate=self.baud, timeout=0.1, write_timeout=0.2)

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        # A device that is not there yet (a radio not plugged in, a wrong name) is one clear
        # line, then waited for like one that went away: the reader thread reopens it with
        # backoff, `connected` stays False with `last_error` (the `mavlink.serial` alarm and
        # the lost link show it), and a radio plugged in later is picked up.
        try:
            self._port = await loop.run_in_executor(None, self._open)
        except Exception as exc:
            self.last_error = str(exc)
            self.connected = False
            log.error("serial %s: cannot open it (%s); retrying every %g s at most until it "
                      "appears (the MAVLink link is down meanwhile)", self.device, exc, self.max_backoff_s)
        else:
            self.connected = True
            self.connects = 1
        self._thread = threading.Thread(target=self._run, args=(loop,), name=f"serial:{self.device}",
                                        daemon=True)
        self._thread.start()

    def _run(self, loop: asyncio.AbstractEventLoop) -> None:
        try:
            self._read_loop(loop)
        finally:
            if self._stop.is_set():  # closed while we were reopening: do not leak that port
                port, self._port = self._port, None
                if port is not None:
                    with contextlib.suppress(Exception):
                        port.close()

    def _read_loop(self, loop: asyncio.AbstractEventLoop) -> None:
        backoff = Backoff(0.2, max(0.2, self.max_backoff_s))
        while not self._stop.is_set():
            port = self._port
            if port is None:
                try:
                    port = self._open()
                except Exception as exc:  # still unplugged
                    self.last_error = str(exc)
                    self._stop.wait(backoff.next())
                    continue
                if self._stop.is_set():
                    with contextlib.suppress(Exception):
                        port.close()
                    return
                self._port = port
                self.connected = True
                self.connects += 1
                self.last_error = None
                backoff.reset()
                log.info("serial %s: %s", self.device, "reconnected" if self.connects > 1 else "opened")
            try:
                data = port.read(port.in_waiting or 1)
            except Exception as exc:  # device unplugged: close, then reopen with backoff
                if self._stop.is_set():
                    return
                log.warning("serial %s: %s; reopening", self.device, exc)
                self.last_error = str(exc)
                self.connected = False
                self.disconnects += 1
                self._port = None
                with contextlib.suppress(Exception):
                    port.close()
                continue
            if data:
                try:
                    loop.call_soon_threadsafe(self.on_data, bytes(data))
                except RuntimeError:  # the loop is closed: we are shutting down
                    return

    def send(self, data: bytes) -> None:
        port = self._port
        if port is None:
            return
        try:
            port.write(data)
            self.tx_bytes += len(data)
        except Exception:
            self.tx_errors += 1

    def close(self) -> None:
        self._stop.set()
        port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(Exception):
                port.close()
        self.connected = False


async def open_transport(url: str, on_data: DataCallback, reply: str = "last",
                         output: bool = False) -> Transport:
    """Open and start the transport a connection string names.

    Args:
        url: a pymavlink connection string (see `devices.urls.parse_mavlink_url`).
        on_data: called on the event loop with every chunk of received bytes.
        reply: for udpin, "last" sender (pymavlink's behaviour) or "all" peers heard.
        output: `url` is an output (`udp:` sends); see `parse_url`.
    """
    ep = parse_mavlink_url(url, output=output)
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
