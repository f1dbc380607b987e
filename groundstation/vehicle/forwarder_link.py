"""Main's side of the MAVLink forwarder process (`forwarder.py`, which holds the channel's format).

`ForwarderProcess.start()` spawns the process, hands it the links to open, and waits for them to
be open (a busy port fails the start, as it would in-process). Its `vehicle` transport is then
the vehicle link's transport: what main sends goes to the aircraft through the forwarder, and
the aircraft's bytes come back as if received here. Each output gets a stand-in transport
(its bound address, its byte counters) and its received bytes are fed to main's output link,
so rate requests and heartbeats from another GCS are seen as before. `dead` is set when the
process exits; the vehicle service then raises `mavlink.forwarder_down` and its supervisor
starts a new one.
"""

from __future__ import annotations

import asyncio
import logging
import os
import subprocess
from collections.abc import Callable
from typing import Any

from groundstation.devices.channel import decode_json, serve
from groundstation.devices.mavlink.transport import Transport
from groundstation.devices.process import spawn_module
from groundstation.vehicle import forwarder as fw

log = logging.getLogger(__name__)

START_TIMEOUT_S = 10.0


class ForwarderDied(RuntimeError):
    """The forwarder process exited without being asked to (the supervisor starts a new one)."""


class _Remote(Transport):
    """A transport that lives in the forwarder: its address and counters, as last reported."""

    def __init__(self, url: str, address: list[Any] | None, send: Callable[[bytes], None] | None = None) -> None:
        super().__init__()
        self.url = url
        self._address = (str(address[0]), int(address[1])) if address else None
        self._send = send
        self.on_data = lambda data: None
        self.connects = 0
        self.disconnects = 0
        self.last_error: str | None = None
        self.pin: dict[str, Any] | None = None  # the forwarder's pinned peer, as last reported

    async def start(self) -> None:
        return None

    def pin_state(self) -> dict[str, Any] | None:
        return self.pin

    def send(self, data: bytes) -> None:
        if self._send is not None:
            self._send(data)

    def close(self) -> None:
        return None

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self._address

    def update(self, st: dict[str, Any]) -> None:
        self.connected = bool(st.get("connected"))
        for k in ("connects", "disconnects", "last_error", "pin"):
            if k in st:
                setattr(self, k, st[k])


class ForwarderProcess:
    """One forwarder process and its channel.

    Args:
        url: the `--mavlink` connection string (opened by the forwarder).
        outputs: the `--mavlink-out` connection strings.
        reply: udpin's reply mode ("last" or "all").
        signing_key: checked by the forwarder before it forwards (None: no signing).
        on_output: called with (index, bytes) for what each output sent.
        nice: added to the forwarder's niceness (negative: it runs first when a datagram wakes it).
        pin_silence_s: a pinned peer (the vehicle, an output's GCS) silent this long may be replaced.
        require_signing: an output's frames reach the aircraft only signed with `signing_key`.
    """

    def __init__(self, url: str, outputs: list[str], reply: str, signing_key: bytes | None,
                 on_output: Callable[[int, bytes], None], nice: int = 0,
                 pin_silence_s: float = 3.0, require_signing: bool = False) -> None:
        self.url = url
        self.pin_silence_s = pin_silence_s
        self.require_signing = require_signing
        self.nice = nice
        self.output_urls = list(outputs)
        self.reply = reply
        self.signing_key = signing_key
        self.on_output = on_output
        self.proc: subprocess.Popen[bytes] | None = None
        self.pid: int | None = None
        self.vehicle = _Remote(url, None, self._to_vehicle)
        self.outputs: list[_Remote] = []
        self.status: dict[str, Any] = {}
        self.dead = asyncio.Event()
        self.closing = False
        self.send_dropped = 0
        self.stream_errors = 0
        self._sock: Any = None
        self._ready: asyncio.Future[dict[str, Any]] | None = None

    # ------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Spawn the forwarder and wait until its links are open.

        Raises:
            OSError: it could not open them (the message names the link and the reason).
        """
        loop = asyncio.get_running_loop()
        mine, theirs = fw.socketpair()
        try:
            # from the loop's thread: PR_SET_PDEATHSIG fires when the *thread* that forked exits
            self.proc = spawn_module("groundstation.vehicle.forwarder", ["--fd", str(theirs.fileno())],
                                     pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        self._sock = mine
        init = {"url": self.url, "outputs": self.output_urls, "reply": self.reply, "parent": os.getpid(),
                "nice": self.nice, "pin_silence_s": self.pin_silence_s,
                "require_signing": self.require_signing,
                "signing_key": self.signing_key.hex() if self.signing_key else None,
                "log_level": logging.getLogger("groundstation").getEffectiveLevel() or logging.INFO}
        mine.send(fw.encode_json(fw.INIT, init))  # the key goes on the channel, never on argv
        self._ready = loop.create_future()
        loop.add_reader(mine.fileno(), self._readable)
        try:
            info = await asyncio.wait_for(self._ready, START_TIMEOUT_S)
        except TimeoutError:
            await self.close()
            raise OSError(f"the MAVLink forwarder process did not start within {START_TIMEOUT_S:g} s") from None
        finally:
            self._ready = None
        if "error" in info:
            await self.close()
            raise OSError(str(info["error"]))
        self.pid = int(info["pid"])
        self.vehicle = _Remote(self.url, info.get("vehicle"), self._to_vehicle)
        self.vehicle.update(info.get("transport") or {})
        addrs = info.get("outputs") or []
        self.outputs = [_Remote(u, addrs[i] if i < len(addrs) else None)
                        for i, u in enumerate(self.output_urls)]
        log.info("MAVLink forwarder process %d: %s -> %d output(s)", self.pid, self.url, len(self.outputs))

    async def close(self) -> None:
        """Close the channel (the forwarder exits on its EOF) and reap the process."""
        self.closing = True
        self._detach()
        proc = self.proc
        if proc is not None and proc.poll() is None:
            try:
                await asyncio.wait_for(asyncio.to_thread(proc.wait), 2.0)
            except TimeoutError:
                proc.kill()
                await asyncio.to_thread(proc.wait)

    async def wait_dead(self) -> None:
        """Return never while the process lives; raise `ForwarderDied` when it exits."""
        await self.dead.wait()
        proc = self.proc
        code = await asyncio.to_thread(proc.wait) if proc is not None else None
        raise ForwarderDied(f"the MAVLink forwarder process exited (code {code})")

    def _detach(self) -> None:
        if self._sock is not None:
            try:
                asyncio.get_running_loop().remove_reader(self._sock.fileno())
            except (RuntimeError, ValueError):
                pass
            self._sock.close()
            self._sock = None

    # ------------------------------------------------------------ the channel

    def _to_vehicle(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            self.send_dropped += 1
            return
        try:
            sock.send(fw.TO_VEHICLE + data)
            self.vehicle.tx_bytes += len(data)
        except (BlockingIOError, InterruptedError, OSError):
            self.send_dropped += 1
            self.vehicle.tx_errors += 1

    def _readable(self) -> None:
        sock = self._sock
        if sock is None:
            return
        serve(sock, 512, self._dispatch, self._on_eof, self._bad_message)

    def _bad_message(self, msg: bytes) -> None:
        self.stream_errors += 1
        if self.stream_errors < 10:
            log.exception("MAVLink forwarder: bad message (%d bytes)", len(msg))

    def _dispatch(self, msg: bytes) -> None:
        tag = msg[:1]
        if tag == fw.FROM_VEHICLE:
            self.vehicle.on_data(msg[1:])
        elif tag == fw.FROM_OUTPUT:
            self.on_output(msg[1], msg[2:])
        elif tag == fw.STATUS:
            st = decode_json(msg)
            self.status = st
            self.vehicle.update(st.get("transport") or {})
            for out, ost in zip(self.outputs, st.get("outputs") or [], strict=False):
                out.update(ost)
                out.tx_bytes = int(ost.get("tx_bytes", 0))
        elif tag == fw.PORTS:
            info = decode_json(msg)
            if self._ready is not None and not self._ready.done():
                self._ready.set_result(info)

    def _on_eof(self) -> None:
        self._detach()
        if self._ready is not None and not self._ready.done():
            self._ready.set_result({"error": "the MAVLink forwarder process exited at start-up (see its log above)"})
        self.vehicle.connected = False
        self.dead.set()
