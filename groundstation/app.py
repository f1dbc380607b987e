"""The ground station process: one event loop, one bus, one supervisor, the services on it.

`GroundStation` is the context every service receives in its `install(gs)` function: it
reads `gs.config`, publishes and handles on `gs.bus`, raises `gs.alarms`, registers its link
monitors with `gs.links`, starts its tasks with `gs.supervisor`, and adds its HTTP routes with
`gs.add_router`. Services never call each other; they meet on the bus.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import signal
import time
from collections.abc import Awaitable, Callable
from typing import Any

from fastapi import APIRouter

from .alarms import Alarms
from .bus import Bus
from .config import Config, ConfigError
from .links import LinkWatch
from .supervisor import Supervisor

log = logging.getLogger(__name__)

# Each module here has `install(gs: GroundStation) -> None`. Order matters only for start-up
# logs: services talk through the bus, so none depends on another having started first.
SERVICES: list[str] = [
    "groundstation.vehicle",      # MAVLink link to the autopilot, forwarding, vehicle commands
    "groundstation.mqtt_link",    # the MQTT client (and the embedded broker), mirror gs/{vehicle}/...
    "groundstation.stiffness",    # VSL commands and transition progress
    "groundstation.teleop",       # AC1 leader -> LiCAS relay, op-codes, feedback
    "groundstation.mocap",        # motion capture poses -> vehicle position, tip, alpha
    "groundstation.recorder",     # MCAP recording and markers
    "groundstation.scheduler",    # autonomous stiffness regulation
    "groundstation.simcontrol",   # scenario control of the simulator (refused on a real aircraft)
    "groundstation.view3d",       # viser 3D view
    "groundstation.web",          # dashboard page and WebSocket
]


class GroundStation:
    """The shared context of the ground station's services.

    Args:
        config: validated configuration.
        services: module names to install (default `SERVICES`); tests pass a subset.
    """

    def __init__(self, config: Config, services: list[str] | None = None) -> None:
        self.config = config
        self.bus = Bus()
        self.supervisor = Supervisor(self.bus)
        self.alarms = Alarms(self.bus)
        self.links = LinkWatch(self.bus, self.alarms)
        self.routers: list[APIRouter] = []
        self.started_at = time.time()
        self.service_names = list(SERVICES if services is None else services)
        self.urls: dict[str, str] = {}  # what the operator opens: "dashboard", "viser", ...
        self.http_port: int | None = None  # the real HTTP port once started (port 0 in tests)
        self.http_server: Any = None  # the uvicorn server, for tests that reach into the app
        self.extras: dict[str, Any] = {}  # snapshot contributions: name -> callable() -> dict
        self._on_stop: list[Callable[[], Awaitable[None]]] = []
        self.stopping = asyncio.Event()

    def add_router(self, router: APIRouter) -> None:
        self.routers.append(router)

    def add_state(self, name: str, fn: Callable[[], dict[str, Any]]) -> None:
        """Contribute a section to `/api/state` computed on demand (e.g. `scheduler`)."""
        self.extras[name] = fn

    def on_stop(self, fn: Callable[[], Awaitable[None]]) -> None:
        """Run `fn` at shutdown, after the tasks are cancelled (close sockets, brokers)."""
        self._on_stop.append(fn)

    async def start(self) -> None:
        """Install every service and start the HTTP server. Returns once listening."""
        self.bus.bind_loop()
        if not self.config.http_is_loopback and not self.config.token:
            raise ConfigError(
                f"http: {self.config.http} is not a loopback address and no token is configured; "
                "anyone on the network could command the aircraft. Set --token-file FILE or "
                "GROUNDSTATION_TOKEN, or bind to 127.0.0.1"
            )
        for name in self.service_names:
            module = importlib.import_module(name)
            module.install(self)
        self.supervisor.start("links", self.links.run)
        from .api import serve

        await serve(self)

    async def stop(self) -> None:
        self.stopping.set()
        await self.supervisor.shutdown(timeout_s=1.5)
        for fn in reversed(self._on_stop):
            try:
                await asyncio.wait_for(fn(), 1.0)
            except Exception as exc:
                log.warning("shutdown step %r failed: %s", fn, exc)

    async def run_until_signal(self) -> None:
        """Start, print where to look, run until SIGINT/SIGTERM, stop within 2 s."""
        await self.start()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.stopping.set)
            except (NotImplementedError, RuntimeError):
                pass
        await self.stopping.wait()
        await self.stop()


def run(config: Config, services: list[str] | None = None) -> int:
    """Run a ground station to completion; the `groundstation run` entry point."""
    try:
        asyncio.run(GroundStation(config, services).run_until_signal())
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    return 0
