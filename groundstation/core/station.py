"""The station: one event loop, one bus, one supervisor, and the services installed on it.

`Station` is the context every service receives in its `install(gs)` function: it reads
`gs.config`, publishes and handles on `gs.bus`, raises `gs.alarms`, registers its link monitors
with `gs.links`, starts its tasks with `gs.supervisor`, adds its HTTP routes with
`gs.add_router` and registers itself in `gs.services`. Services never call each other; they
meet on the bus. The station knows nothing of HTTP: `groundstation.app` composes it with the API.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Awaitable, Callable, Iterator, Sequence
from typing import Any, TypeVar

from fastapi import APIRouter

from groundstation.core.alarms import Alarms
from groundstation.core.bus import Bus
from groundstation.core.config import Config, ConfigError
from groundstation.core.links import LinkSettings, LinkWatch
from groundstation.core.looplag import LoopLag, LoopLagSettings
from groundstation.core.supervisor import Supervisor

log = logging.getLogger(__name__)

T = TypeVar("T")
Install = Callable[["Station"], None]


class Services:
    """The declared registry of installed services: `gs.services["teleop"]`.

    Tests, benchmarks and the CLI reach a service object only through here.
    """

    def __init__(self) -> None:
        self._items: dict[str, object] = {}

    def register(self, name: str, service: object) -> None:
        if name in self._items:
            raise ValueError(f"service {name!r} is installed twice")
        self._items[name] = service

    def __getitem__(self, name: str) -> Any:
        try:
            return self._items[name]
        except KeyError:
            raise KeyError(f"no service {name!r} is installed (installed: "
                           f"{', '.join(self._items) or 'none'})") from None

    def get(self, name: str, kind: type[T]) -> T | None:
        """The service `name` if it is installed and a `kind`, else None."""
        item = self._items.get(name)
        return item if isinstance(item, kind) else None

    def __contains__(self, name: object) -> bool:
        return name in self._items

    def __iter__(self) -> Iterator[str]:
        return iter(self._items)


class Station:
    """The shared context of the ground station's services.

    Args:
        config: validated configuration.
        services: the `install` functions to run at start, in order.
        commands: False for a station that serves only reads (the fleet view): it may then
            listen beyond loopback without a token.
    """

    def __init__(self, config: Config, services: Sequence[Install] = (), commands: bool = True) -> None:
        self.commands = commands
        self.config = config
        self.bus = Bus()
        self.supervisor = Supervisor(self.bus)
        self.alarms = Alarms(self.bus)
        self.links = LinkWatch(self.bus, self.alarms, settings=config.section("links", LinkSettings))
        self.services = Services()
        self.routers: list[APIRouter] = []
        self.started_at = time.time()
        self.installs = list(services)
        self.urls: dict[str, str] = {}  # what the operator opens: "dashboard", "viser", ...
        self.http_port: int | None = None  # the real HTTP port once served (port 0 in tests)
        self.http_server: Any = None  # the HTTP server, for tests that reach into the app
        self.extras: dict[str, Callable[[], dict[str, Any]]] = {}  # /api/state sections
        self._on_stop: list[Callable[[], Awaitable[None]]] = []
        self.loop_lag: LoopLag | None = None  # the main loop's lag probe, from `start`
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
        """Install every service and start the link watch."""
        if self.commands and not self.config.http_is_loopback and not self.config.token:
            raise ConfigError(
                f"http: {self.config.http} is not a loopback address and no token is configured; "
                "anyone on the network could command the aircraft. Set --token-file FILE or "
                "GROUNDSTATION_TOKEN, or bind to 127.0.0.1"
            )
        for install in self.installs:
            install(self)
        self.supervisor.start("links", self.links.run)
        lag = self.config.section("loop_lag", LoopLagSettings)  # validated as it is built
        self.loop_lag = LoopLag(lag, self.alarms)
        self.add_state("loop", self.loop_lag.stats)  # /api/state `loop`: the main loop's lag
        self.supervisor.start("loop_lag", self.loop_lag.run)
        # what start-up built (modules, routes, the services) stays for the station's life: keep
        # it out of the collector's full passes, which otherwise stall the loop for 150+ ms (no
        # collect first: it would cost as much at every start, tests start hundreds)
        gc.freeze()

    async def stop(self) -> None:
        self.stopping.set()
        await self.supervisor.shutdown(timeout_s=1.5)
        for fn in reversed(self._on_stop):
            try:
                await asyncio.wait_for(fn(), 1.0)
            except Exception as exc:
                log.warning("shutdown step %r failed: %s", fn, exc)
