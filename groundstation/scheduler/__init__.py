"""The stiffness scheduler: autonomous flexible/rigid regulation and its routes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.scheduler.routes import make_router
from groundstation.scheduler.service import SchedulerService, SchedulerSettings

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Add the scheduler: its task, its routes, its `/api/state` section."""
    config = gs.config.section("scheduler", SchedulerSettings)
    svc = SchedulerService(gs, config)
    gs.services.register("scheduler", svc)
    gs.add_state("scheduler", svc.status)
    gs.add_router(make_router(svc))
    gs.supervisor.start("scheduler", svc.run)
