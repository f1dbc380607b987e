"""MQTT URLs, clients and the reconnecting session (aiomqtt), shared by every MQTT user in
devices/, sim/ and the core.

`run_session` is aiomqtt's documented reconnect idiom written once (`while True: try: async
with Client(...): ... except MqttError: await asyncio.sleep(backoff)`), with a capped
exponential backoff, the last will, an `on_connect` for subscriptions and the retained
"online", and a bounded goodbye on a clean stop.

URLs (their grammar: `devices.urls.parse_mqtt_url`): `mqtt://HOST:PORT`, `mqtts://HOST:PORT`
(TLS), optional `user:password@`; `embedded` or `embedded://HOST:PORT` means the ground station's own
broker (see `EmbeddedBroker`), which clients reach at its `HOST:PORT` (default 127.0.0.1:1883).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import ssl
import threading
from collections.abc import Awaitable, Callable, Sequence
from typing import Any

import aiomqtt

from groundstation.devices.backoff import Backoff
from groundstation.devices.process import Helper, HelperStartError
from groundstation.devices.urls import DEFAULT_EMBEDDED, MqttUrl, parse_mqtt_url, parse_mqtt_urls


def make_client(url: str | MqttUrl, *, identifier: str | None = None,
                will: aiomqtt.Will | None = None, **kwargs: Any) -> aiomqtt.Client:
    """An aiomqtt.Client for `url` (TLS with the system CAs for mqtts://)."""
    u = parse_mqtt_url(url) if isinstance(url, str) else url
    tls_context = ssl.create_default_context() if u.tls else None
    return aiomqtt.Client(
        u.host, u.port, identifier=identifier, username=u.username, password=u.password,
        will=will, tls_context=tls_context, **kwargs,
    )


_log = logging.getLogger(__name__)


def offline_will(topic: str, payload: bytes | str = b"offline") -> aiomqtt.Will:
    """The last will every client here sets: its retained status topic says "offline" (QoS 1)."""
    return aiomqtt.Will(topic, payload.encode() if isinstance(payload, str) else payload, qos=1, retain=True)


async def run_session(
    url: str | MqttUrl | Sequence[MqttUrl],
    serve: Callable[[aiomqtt.Client], Awaitable[object]],
    *,
    identifier: str | None = None,
    will: aiomqtt.Will | None = None,
    on_connect: Callable[[aiomqtt.Client], Awaitable[object]] | None = None,
    on_disconnect: Callable[[BaseException | None], object] | None = None,
    on_try: Callable[[MqttUrl], object] | None = None,
    goodbye: Callable[[aiomqtt.Client], Awaitable[object]] | None = None,
    goodbye_timeout_s: float = 0.5,
    backoff_min_s: float = 0.2,
    backoff_max_s: float = 5.0,
    retry_on: tuple[type[Exception], ...] = (aiomqtt.MqttError,),
    name: str = "mqtt",
    logger: logging.Logger | None = None,
    log_level: int = logging.INFO,
    **client_kwargs: Any,
) -> None:
    """Stay connected to `url`, running `serve(client)` on every connection, until cancelled.

    `url` may name several brokers (`mqtt://a:1883,mqtt://b:1883`, or a list): the nodes of a
    cluster. A lost connection or a failed try moves to the next one at once; the backoff
    below applies once every node has been tried.

    A lost connection (or another `retry_on` error) is logged, reported to `on_disconnect` and
    retried after `backoff_min_s`, doubled after every failed try up to `backoff_max_s` (each
    delay drawn from the upper half of its step: `devices/backoff.py`); a
    connection that worked starts the backoff over. Returns when `serve` returns.

    Args:
        url: the broker (`mqtt://`, `mqtts://`, with optional `user:password@`).
        serve: the work of one connection (read `client.messages`, publish); it raises when the
            connection is lost.
        identifier: the MQTT client id (`-N` is added from the second connection on).
        will: the last will (a retained "offline", typically).
        on_connect: runs first on every connection: subscribe, publish "online", reset state.
        on_disconnect: called after every connection or failed try, with the error (None on a
            clean end or a cancellation): link health, flags.
        on_try: called with the broker about to be tried (which node of a cluster).
        goodbye: on cancellation, while still connected: publish "offline" (bounded by
            `goodbye_timeout_s`, errors ignored: the will covers a crash).
        backoff_min_s: the first reconnect delay.
        backoff_max_s: the cap of the doubling delay.
        retry_on: the errors that mean "reconnect" (default: aiomqtt.MqttError).
        name: how the log names this client.
        logger: where to log (default: this module's).
        log_level: the level of the "retrying" line.
        client_kwargs: passed to aiomqtt.Client (keepalive, timeout, ...).
    """
    log = logger or _log
    targets = (parse_mqtt_urls(url) if isinstance(url, str)  # logged without their passwords
               else [url] if isinstance(url, MqttUrl) else list(url))
    backoff = Backoff(backoff_min_s, max(backoff_min_s, backoff_max_s))
    index = 0
    attempt = 0
    while True:
        error: BaseException | None = None
        u = targets[index % len(targets)]
        if on_try is not None:
            on_try(u)
        try:
            # a fresh client id on every new connection: a RabbitMQ cluster keeps a client's
            # QoS 1 subscription queue on the node it was connected to, and once that node is
            # dead the same id can connect nowhere (docs/fleet.md); sessions are clean anyway
            ident = identifier if identifier is None or attempt == 0 else f"{identifier}-{attempt}"
            attempt += 1
            async with make_client(u, identifier=ident, will=will, **client_kwargs) as client:
                backoff.reset()
                if on_connect is not None:
                    await on_connect(client)
                try:
                    await serve(client)
                except asyncio.CancelledError:
                    if goodbye is not None:
                        with contextlib.suppress(Exception):
                            await asyncio.wait_for(goodbye(client), goodbye_timeout_s)
                    raise
                return
        except retry_on as exc:
            task = asyncio.current_task()
            if task is not None and task.cancelling():
                # aiomqtt turns a cancellation inside `async with` into MqttError: stop
                raise asyncio.CancelledError() from exc
            error = exc
            log.log(log_level, "%s: MQTT %s: %s (retrying within %.1f s)", name, u, exc, backoff.step_s,
                    exc_info=not isinstance(exc, aiomqtt.MqttError))
        finally:
            if on_disconnect is not None:
                on_disconnect(error)
        index += 1
        if index % len(targets):
            await asyncio.sleep(backoff_min_s)  # the next node of the cluster, at once
            continue
        await asyncio.sleep(backoff.next())


async def serve_broker(host: str, port: int, on_ready: Callable[[int], None], stopped: asyncio.Event) -> None:
    """Run an amqtt broker on host:port until `stopped` is set; `on_ready(bound_port)` once it listens."""
    from amqtt.broker import Broker

    # amqtt logs every connection at INFO: far too chatty beside a ground station
    for name in ("amqtt", "transitions"):
        logging.getLogger(name).setLevel(logging.WARNING)
    config = {
        "listeners": {"default": {"type": "tcp", "bind": f"{host}:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    }
    broker = Broker(config)
    await broker.start()
    try:
        server = broker._servers["default"].instance
        bound = int(server.sockets[0].getsockname()[1])
    except (AttributeError, KeyError, IndexError):
        bound = port
    on_ready(bound)
    try:
        await stopped.wait()
    finally:
        try:
            await asyncio.wait_for(broker.shutdown(), 3.0)
        except Exception:
            pass
        # a shutdown cut short (a loaded machine) leaves the listener open, and the port taken
        # for as long as this process lives: close it ourselves
        for server in getattr(broker, "_servers", {}).values():
            with contextlib.suppress(Exception):
                server.instance.close()


class BrokerError(RuntimeError):
    """The embedded broker could not start (port taken, bad address)."""


class EmbeddedBroker:
    """An amqtt broker of our own: in a child process (the default) or a thread of this one.

    In its own process (`python -m groundstation.devices.mqtt_broker`) the broker's work (every client's
    packets, retained messages) costs the ground station's process nothing, not even the GIL:
    as a thread it was busy ~30 % of the time under flight load (mocap at 200 Hz, the VSL, the
    mirror), competing for the GIL, and the main loop waited for it. The process dies with its parent. The
    thread (`process=False`) starts faster and is what the tests' fixtures use.

    Args:
        host: address to listen on (127.0.0.1 keeps it on this machine).
        port: TCP port; 0 picks a free one (read `port` after `start()`).
        process: run it in a child process (True) or a thread of this process.
    """

    def __init__(self, host: str = DEFAULT_EMBEDDED[0], port: int = DEFAULT_EMBEDDED[1],
                 process: bool = False) -> None:
        self.host = host
        self._asked_port = port
        self.port = port
        self.process = process
        self._proc: Helper | None = None  # the broker's process (devices/process.py)
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stopped: asyncio.Event | None = None

    @property
    def url(self) -> str:
        """The URL clients use: `mqtt://HOST:PORT`."""
        return f"mqtt://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        if self.process:
            return self._proc is not None and self._proc.running()
        return self._thread is not None and self._thread.is_alive() and self._error is None

    @property
    def pid(self) -> int | None:
        """The broker process's id (None as a thread, or not started)."""
        return self._proc.pid if self._proc is not None else None

    @property
    def exit_code(self) -> int | None:
        """The broker process's exit code once it has exited (None while it runs, or as a thread)."""
        return self._proc.returncode if self._proc is not None else None

    def start(self, timeout_s: float = 10.0) -> None:
        """Start the broker; returns once it accepts connections.

        Raises:
            BrokerError: the port is taken (with the fix: `--mqtt mqtt://HOST:PORT` uses the
                broker already there) or the broker failed to start.
        """
        if self.running:
            return
        self._probe_port()
        if self.process:
            self._start_process(timeout_s)
            return
        self._ready.clear()
        self._error = None
        self._thread = threading.Thread(target=self._main, name="mqtt-broker", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise BrokerError(f"embedded MQTT broker on {self.host}:{self._asked_port} "
                              f"did not start within {timeout_s:g} s")
        if self._error is not None:
            self._thread.join(1.0)
            self._thread = None
            raise BrokerError(f"embedded MQTT broker on {self.host}:{self._asked_port} "
                              f"failed to start: {self._error}") from self._error

    def _start_process(self, timeout_s: float) -> None:
        self._await_port(self._spawn(self._asked_port), timeout_s)

    async def restart(self, timeout_s: float = 10.0) -> None:
        """Start the broker process again on the port it had (after it died), without blocking
        the event loop; call it from the loop's thread (it forks there).

        Raises:
            BrokerError: as `start`.
        """
        if not self.process or self.running:
            return
        helper = self._spawn(self.port)
        await asyncio.to_thread(self._await_port, helper, timeout_s)

    def _spawn(self, port: int) -> Helper:
        # from the thread that starts the ground station: the child's parent-death signal
        # follows that thread (devices.process.die_with_parent)
        if self._proc is not None:
            self._proc.detach()
        self._proc = helper = Helper("groundstation.devices.mqtt_broker", "embedded MQTT broker")
        # its log at WARNING, as before it had a channel (amqtt and its parts are chatty at INFO)
        helper.spawn({"host": self.host, "port": port, "log_level": logging.WARNING})
        return helper

    def _await_port(self, helper: Helper, timeout_s: float) -> None:
        where = f"embedded MQTT broker on {self.host}:{self._asked_port}"
        try:
            info = helper.wait_ready_blocking(timeout_s)
        except HelperStartError as exc:
            self._proc = None
            if exc.kind == "error":
                raise BrokerError(f"{where} failed to start: {exc}") from None
            raise BrokerError(f"{where} did not start within {timeout_s:g} s") from None
        self.port = int(info["port"])

    def _probe_port(self) -> None:
        """Fail early, and clearly, when something already listens on the port."""
        if self._asked_port == 0:
            return
        s = socket.socket(socket.AF_INET6 if ":" in self.host else socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self._asked_port))
        except OSError as exc:
            raise BrokerError(
                f"cannot start the embedded MQTT broker: {self.host}:{self._asked_port} is taken "
                f"({exc.strerror}); if a broker already runs there, use it with "
                f"--mqtt mqtt://{self.host}:{self._asked_port}, or pick another port with "
                f"--mqtt embedded://{self.host}:PORT"
            ) from None
        finally:
            s.close()

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported to start(); the thread just ends
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
        finally:
            try:
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()
                self._loop = None

    async def _serve(self) -> None:
        self._stopped = asyncio.Event()

        def ready(port: int) -> None:
            self.port = port
            self._ready.set()

        await serve_broker(self.host, self._asked_port, ready, self._stopped)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the broker, its process or thread (clients see the connection drop)."""
        helper, self._proc = self._proc, None
        if helper is not None:
            helper.close_blocking(timeout_s)  # EOF on its channel: it shuts down, or is killed
            return
        loop, stopped, thread = self._loop, self._stopped, self._thread
        if loop is not None and stopped is not None:
            try:
                loop.call_soon_threadsafe(stopped.set)
            except RuntimeError:
                pass  # the loop already closed
        if thread is not None:
            thread.join(timeout_s)
        self._thread = None

    def __enter__(self) -> EmbeddedBroker:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
