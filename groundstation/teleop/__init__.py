"""Teleoperation: the AC1 leader -> LiCAS relay (its own process), op-codes, feedback, routes.

Kept import-light: the relay process (`python -m groundstation.teleop.relay`) imports this
package, and must not pay for the HTTP stack, so `install` imports the service and its routes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Start the relay process, register the handlers, routes and state section, start the tasks."""
    from groundstation.teleop.routes import router
    from groundstation.teleop.service import Teleop
    from groundstation.teleop.settings import TeleopSettings

    settings = gs.config.section("teleop", TeleopSettings)  # validated as it is built
    svc = Teleop(gs, settings)
    gs.services.register("teleop", svc)
    gs.bus.handle("cmd/teleop", svc.on_teleop_command)
    gs.bus.handle("cmd/licas/opcode", svc.on_opcode)
    gs.bus.handle("cmd/teleop/virtual_leader", svc.on_virtual_leader)
    gs.add_state("teleop_stats", svc.stats)
    gs.add_router(router)
    gs.supervisor.start("teleop.relay", svc.relay_task)
    gs.supervisor.start("teleop.heartbeat", svc.heartbeat_task)
    gs.on_stop(svc.close)
