"""Motion capture: poses -> vehicle position, tip state and link deflection."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.mocap.service import MocapService, MocapSettings

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Register the `mocap` link, the `mocap` state section and the mocap tasks."""
    settings = gs.config.section("mocap", MocapSettings)
    svc = MocapService(gs, settings)
    gs.services.register("mocap", svc)
    gs.add_state("mocap", svc.state)
    gs.supervisor.start("mocap", svc.consume)
    gs.supervisor.start("mocap.watch", svc.watch)
    if svc.vision_enabled:
        gs.supervisor.start("mocap.vision", svc.forward_vision)
