"""The Variable Stiffness Link: stiffness commands over MQTT, transition progress, its routes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.vsl.routes import router
from groundstation.vsl.service import Stiffness

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Install the stiffness service (`cmd/vsl`, `vsl/progress`, VSL alarms)."""
    svc = Stiffness(gs)
    svc.install()
    gs.add_router(router)
