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

import logging
import subprocess
from collections.abc import Callable
from typing import Any

from groundstation.devices.channel import decode_json
from groundstation.devices.mavlink.transport import Transport
from groundstation.devices.process import Helper, HelperStartError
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
        self.helper = Helper("groundstation.vehicle.forwarder", "MAVLink forwarder", dispatch=self._dispatch,
                             on_eof=self._on_eof, buffer=fw.CHANNEL_BUFFER)
        self.pid: int | None = None
        self.vehicle = _Remote(url, None, self._to_vehicle)
        self.outputs: list[_Remote] = []
        self.status: dict[str, Any] = {}
        self.dead = self.helper.dead
        self.closing = False
        self.send_dropped = 0

    # ------------------------------------------------------------ lifecycle

    async def start(self) -> None:
        """Spawn the forwarder and wait until its links are open.

        Raises:
            OSError: it could not open them (the message names the link and the reason).
        """
        init = {"url": self.url, "outputs": self.output_urls, "reply": self.reply,
                "nice": self.nice, "pin_silence_s": self.pin_silence_s,
                "require_signing": self.require_signing,
                "signing_key": self.signing_key.hex() if self.signing_key else None}
        try:
            # from the loop's thread: PR_SET_PDEATHSIG fires when the *thread* that forked exits;
            # the key goes on the channel, never on argv
            info = await self.helper.start(init, START_TIMEOUT_S)
        except HelperStartError as exc:
            self.closing = True
            raise OSError(str(exc)) from None
        self.pid = int(info["pid"])
        self.vehicle = _Remote(self.url, info.get("vehicle"), self._to_vehicle)
        self.vehicle.update(info.get("transport") or {})
        addrs = info.get("outputs") or []
        self.outputs = [_Remote(u, addrs[i] if i < len(addrs) else None)
                        for i, u in enumerate(self.output_urls)]
        log.info("MAVLink forwarder process %d: %s -> %d output(s)", self.pid, self.url, len(self.outputs))

    @property
    def proc(self) -> subprocess.Popen[bytes] | None:
        return self.helper.proc

    @property
    def stream_errors(self) -> int:
        return self.helper.stream_errors

    async def close(self) -> None:
        """Close the channel (the forwarder exits on its EOF) and reap the process."""
        self.closing = True
        await self.helper.close(2.0)

    async def wait_dead(self) -> None:
        """Return never while the process lives; raise `ForwarderDied` when it exits."""
        code = await self.helper.wait_exit()
        raise ForwarderDied(f"the MAVLink forwarder process exited (code {code})")

    # ------------------------------------------------------------ the channel

    def _to_vehicle(self, data: bytes) -> None:
        sock = self.helper.sock
        if sock is None:
            self.send_dropped += 1
            return
        try:
            sock.send(fw.TO_VEHICLE + data)
            self.vehicle.tx_bytes += len(data)
        except (BlockingIOError, InterruptedError, OSError):
            self.send_dropped += 1
            self.vehicle.tx_errors += 1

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

    def _on_eof(self) -> None:
        self.vehicle.connected = False
