"""The composition root: the core station, the feature services installed on it, the HTTP API.

Nothing below `groundstation/` imports this module except the CLI's commands: it is where the
features meet the core, and the only place that knows them all.
"""

from __future__ import annotations

import asyncio
import importlib
import logging
import signal
from collections.abc import Callable

from groundstation.api.server import serve
from groundstation.core.config import Config, ConfigError
from groundstation.core.station import Install, Station

log = logging.getLogger(__name__)

# Each package here has `install(gs: Station) -> None`. Order matters only for start-up logs:
# services talk through the bus, so none depends on another having started first.
SERVICES: list[str] = [
    "groundstation.vehicle",      # MAVLink link to the autopilot, forwarding, vehicle commands
    "groundstation.mqtt",         # the MQTT client (and the embedded broker), mirror gs/{vehicle}/...
    "groundstation.vsl",          # VSL commands and transition progress
    "groundstation.teleop",       # AC1 leader -> LiCAS relay, op-codes, feedback
    "groundstation.mocap",        # motion capture poses -> vehicle position, tip, alpha
    "groundstation.recording",    # MCAP recording and markers
    "groundstation.scheduler",    # autonomous stiffness regulation
    "groundstation.simcontrol",   # scenario control of the simulator (refused on a real aircraft)
    "groundstation.view3d",       # viser 3D view
    "groundstation.dashboard",    # dashboard page and WebSocket
]


def installs(names: list[str]) -> list[Install]:
    """The `install` functions of the service packages `names`."""
    return [importlib.import_module(name).install for name in names]


class GroundStation(Station):
    """The station with its services and the HTTP API: what `groundstation run` runs.

    Args:
        config: validated configuration.
        services: service packages to install (default `SERVICES`); tests pass a subset.
        commands: False for a read-only station (the fleet view).
    """

    def __init__(self, config: Config, services: list[str] | None = None, commands: bool = True) -> None:
        super().__init__(config, installs(SERVICES if services is None else services), commands)

    async def start(self) -> None:
        """Install every service and start the HTTP server. Returns once listening."""
        await super().start()
        await serve(self)

    async def run_until_signal(self, on_started: Callable[[], object] | None = None) -> None:
        """Start, run until SIGINT/SIGTERM, stop within 2 s.

        Args:
            on_started: called once listening (print where to look, start a replay).
        """
        await self.start()
        if on_started is not None:
            on_started()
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
