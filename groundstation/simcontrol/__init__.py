"""Scenario control of the simulator (refused on a real aircraft) and its routes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.simcontrol.routes import make_router
from groundstation.simcontrol.service import SimControlLink

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Add scenario control: the `cmd/sim` handler, its MQTT task, `/api/sim/*`, `sim` in state."""
    # the embedded broker's own address once it listens (`embedded://HOST:0` picks its port)
    link = SimControlLink(gs.urls.get("mqtt") or gs.config.mqtt, gs.config.vehicle)
    gs.services.register("simcontrol", link)
    gs.bus.handle("cmd/sim", link.send)
    gs.add_state("sim", link.state)
    gs.add_router(make_router(link))
    gs.supervisor.start("simcontrol", link.run)
