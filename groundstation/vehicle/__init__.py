"""The vehicle: the MAVLink link to the autopilot, forwarding, vehicle commands and their routes."""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

from groundstation.core.config import check_mavlink_url
from groundstation.vehicle.routes import router
from groundstation.vehicle.service import MavlinkSettings, VehicleService, check_settings

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Install the vehicle service: MAVLink link, forwarding, heartbeat, commands, API routes."""
    settings = gs.config.section("mavlink", MavlinkSettings)
    check_settings(settings)
    # e.g. a .tlog is refused: replaying a log is `groundstation replay`'s job
    check_mavlink_url(gs.config.mavlink, "mavlink")
    for i, url in enumerate(gs.config.mavlink_out):
        check_mavlink_url(url, f"mavlink_out[{i}]")
    svc = VehicleService(gs, settings)
    gs.services.register("vehicle", svc)
    gs.links.add(svc.monitor)
    gs.bus.handle("cmd/vehicle/mode", svc.set_mode)
    gs.bus.handle("cmd/vehicle/arm", svc.arm)
    gs.bus.handle("cmd/vehicle/goto", svc.goto)
    gs.bus.handle("cmd/vehicle/vision", svc.vision)
    gs.add_state("mavlink", svc.state)
    gs.add_router(router)

    async def run_link() -> None:
        # Opening the sockets is the task's first step, so a busy port is a reported task failure
        # (and retried), not a crash of the whole ground station.
        await svc.start()
        try:
            await asyncio.gather(svc.run_heartbeat(), svc.run_watch(), svc.run_streams())
        finally:
            await svc.stop()

    gs.supervisor.start("mavlink", run_link)
    gs.on_stop(svc.stop)
