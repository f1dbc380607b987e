"""Teleoperation: the AC1 leader -> LiCAS relay, op-codes, feedback, and their routes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.teleop.routes import router
from groundstation.teleop.service import Teleop, TeleopSettings

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Bind the sockets, register the handlers, routes and state section, start the tasks."""
    settings = gs.config.section("teleop", TeleopSettings)
    settings.check()
    svc = Teleop(gs, settings)
    gs.services.register("teleop", svc)
    gs.bus.handle("cmd/teleop", svc.on_teleop_command)
    gs.bus.handle("cmd/licas/opcode", svc.on_opcode)
    gs.bus.handle("cmd/teleop/virtual_leader", svc.on_virtual_leader)
    gs.add_state("teleop_stats", svc.stats)
    gs.add_router(router)
    svc._publish_state()
    gs.supervisor.start("teleop.io", svc.io_task)
    gs.supervisor.start("teleop.align", svc.align_task)
    gs.supervisor.start("teleop.watchdog", svc.watchdog_task)
    gs.supervisor.start("teleop.keepalive", svc.keepalive_task)
    gs.on_stop(svc.close)
