"""A live Foxglove WebSocket server (foxglove-sdk) on the recording's channels, behind a flag.

`groundstation run --foxglove 127.0.0.1:8765` (or `[foxglove] live = "HOST:PORT"`): Foxglove or
Lichtblick connects to `ws://HOST:PORT` ("Open connection", Foxglove WebSocket) and sees the
same channels as a recording: every bus topic with its JSON Schema, and `/tf`, `/pose/*`,
`/log`, `/location` (the Map panel's `foxglove.LocationFix`), `/scene`. The layout `docs/foxglove-layout.json` works on it as on a file.

It stays off the teleop path as the recorder does: a bus listener appends to a queue (a clock
read and an append on the publish path); a thread drains it every `batch_s` and encodes with
the recorder's own `LogWriter`, whose output goes to the SDK's channels instead of a file. The
SDK serves its clients from its own (native) threads, on an internal TLS-only loopback port;
the operator's port is `foxglove_guard.FoxgloveGuard` (the API's Host/Origin allow-list, then a
relay to the SDK), on its own thread and event loop. Needs the `foxglove` extra
(`pip install 'groundstation[foxglove]'`).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

from groundstation.core.config import ConfigError, split_hostport
from groundstation.devices import urls
from groundstation.recording.foxglove_guard import FoxgloveGuard, internal_tls
from groundstation.recording.recorder import LogWriter

log = logging.getLogger(__name__)


@dataclass
class FoxgloveSettings:
    """`[foxglove]` table of the config file.

    Args:
        live: HOST:PORT of a live Foxglove WebSocket server ("" or unset: none); the
            `--foxglove HOST:PORT` flag of `groundstation run` sets it.
        scene_hz: `/scene` updates per second on the live server.
        batch_s: how often the sending thread drains the queue.
        max_queue: messages waiting beyond which new ones are dropped (and counted).
        allow_remote: let `live` listen off loopback. The server is read-only (no client
            publishing, services or parameters: no command reaches the aircraft through it) and
            refuses a foreign `Host` or browser `Origin` (`foxglove_guard.py`), but it has no
            token, so any program that can reach it reads the telemetry (docs/security.md); off:
            an off-loopback `live` is a start-up error.
        max_clients: Foxglove clients at once; more are refused (503).
    """

    live: str = ""
    allow_remote: bool = False
    max_clients: int = 16
    scene_hz: float = 10.0
    batch_s: float = 0.02
    max_queue: int = 200_000


class Sink:
    """The `mcap` Writer calls `LogWriter` makes, mapped onto foxglove-sdk channels."""

    def __init__(self, context: Any) -> None:
        import foxglove

        self._fg = foxglove
        self._context = context
        self._schemas: list[Any] = []
        self._channels: list[Any] = []

    def start(self, profile: str = "", library: str = "") -> None:
        pass

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        pass

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append(self._fg.Schema(name=name, encoding=encoding, data=data))
        return len(self._schemas)  # 1-based: 0 is "no schema", as in MCAP

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        schema = self._schemas[schema_id - 1] if schema_id else None
        self._channels.append(self._fg.Channel(topic, schema=schema, message_encoding=message_encoding,
                                               context=self._context, metadata=metadata or {}))
        return len(self._channels) - 1

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        self._channels[channel_id].log(data, log_time=log_time)

    def flush(self) -> None:
        pass

    def finish(self) -> None:
        for ch in self._channels:
            ch.close()


class FoxgloveLive:
    """The live server: a bus listener, a sending thread, the SDK's WebSocket server.

    Args:
        bus: the ground station's bus.
        settings: the `[foxglove]` table (`live` must be set).
        name: the server name Foxglove shows.
        allowed_hosts, allowed_origins: `[web] allowed_hosts` / `allowed_origins` (the API's
            allow-list, applied on this port by `foxglove_guard.FoxgloveGuard`).
    """

    def __init__(self, bus: Any, settings: FoxgloveSettings, name: str = "groundstation", *,
                 allowed_hosts: tuple[str, ...] | list[str] = (),
                 allowed_origins: tuple[str, ...] | list[str] = ()) -> None:
        self.bus = bus
        self.allowed_hosts = list(allowed_hosts)
        self.allowed_origins = list(allowed_origins)
        self.guard: FoxgloveGuard | None = None
        self.settings = settings
        self.name = name
        self.host, self.port = split_hostport(settings.live, "foxglove.live")
        if not urls.is_loopback(self.host) and not settings.allow_remote:
            raise ConfigError(
                f"foxglove.live: {settings.live} is not a loopback address; the live server has no "
                "token, so anyone on the network would read the telemetry. Use 127.0.0.1, or set "
                "[foxglove] allow_remote = true to accept that (docs/security.md)")
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._undo: Any = None
        self.server: Any = None
        self.enqueued = 0
        self.sent = 0
        self.dropped = 0

    def _on_publish(self, topic: str, msg: Any) -> None:
        if self.enqueued - self.sent >= self.settings.max_queue:
            self.dropped += 1
            return
        self._queue.put((time.time_ns(), topic, msg))
        self.enqueued += 1

    def start(self) -> str:
        """Start the server and the thread; returns its `ws://` URL."""
        try:
            import foxglove
        except ImportError:
            raise ConfigError("foxglove.live: needs foxglove-sdk: pip install 'groundstation[foxglove]'") from None
        context = foxglove.Context()
        cert, key, trust = internal_tls()
        try:
            # no capabilities: clients cannot publish, call services or set parameters (read-only);
            # on an internal loopback port, TLS with this process's certificate: only the guard
            # reads it (foxglove_guard.py)
            self.server = foxglove.start_server(name=self.name, host="127.0.0.1", port=0, context=context,
                                                capabilities=[], services=None, tls_cert=cert, tls_key=key)
        except Exception as exc:  # the SDK raises its own error type
            raise ConfigError(f"foxglove.live: the SDK's server did not start ({exc})") from None
        self.guard = FoxgloveGuard(self.host, self.port, f"wss://127.0.0.1:{self.server.port}", trust,
                                   allowed_hosts=self.allowed_hosts, allowed_origins=self.allowed_origins,
                                   max_clients=self.settings.max_clients)
        try:
            self.guard.start()
        except OSError as exc:
            self.server.stop()
            self.server = None
            raise ConfigError(f"foxglove.live: cannot listen on {self.host}:{self.port} ({exc})") from None
        writer = LogWriter("(live)", foxglove=True, scene_hz=self.settings.scene_hz, sink=Sink(context))
        for topic in self.bus.topics():  # the latest value of everything, as a recording starts
            self._on_publish(topic, self.bus.latest(topic))
        self._undo = self.bus.listen("*", self._on_publish)
        self._thread = threading.Thread(target=self._run, args=(writer,), name="foxglove-live", daemon=True)
        self._thread.start()
        url = f"ws://{self.host}:{self.guard.port}"
        log.info("Foxglove live server on %s", url)
        return url

    def _run(self, writer: LogWriter) -> None:
        n = 0
        while not self._stop.is_set():
            time.sleep(self.settings.batch_s)
            while True:
                try:
                    log_ns, topic, msg = self._queue.get_nowait()
                except queue.Empty:
                    break
                try:
                    writer.write(topic, msg, log_ns)
                except Exception as exc:  # one odd message must not end the stream
                    log.debug("foxglove live: %s not sent (%s)", topic, exc)
                self.sent += 1
                n += 1
                if n % 4 == 0:
                    time.sleep(0.0001)  # let the event loop's thread take the GIL (as the recorder)
        writer.close()

    def stop(self) -> None:
        if self._undo is not None:
            self._undo()
            self._undo = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        if self.guard is not None:
            self.guard.stop()
        if self.server is not None:
            self.server.stop()
            self.server = None

    @property
    def port_bound(self) -> int | None:
        return None if self.server is None or self.guard is None else self.guard.port
