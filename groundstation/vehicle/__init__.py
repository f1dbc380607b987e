"""The vehicle: the MAVLink link to the autopilot, forwarding, vehicle commands and their routes.

Kept import-light: the forwarder process (`python -m groundstation.vehicle.forwarder`) imports
this package, and must not pay for the HTTP stack, so `install` imports the service and routes.
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Install the vehicle service: MAVLink link, forwarding, heartbeat, commands, API routes."""
    from groundstation.api.operations import operations_of
    from groundstation.core.config import check_mavlink_url
    from groundstation.vehicle.battery import BatterySettings, BatteryWatch
    from groundstation.vehicle.flight import FlightCommands
    from groundstation.vehicle.param_routes import router as param_router
    from groundstation.vehicle.rate_routes import router as rate_router
    from groundstation.vehicle.routes import router
    from groundstation.vehicle.service import MavlinkSettings, VehicleService
    from groundstation.vehicle.statuslog import StatusLog

    settings = gs.config.section("mavlink", MavlinkSettings)
    # e.g. a .tlog is refused: replaying a log is `groundstation replay`'s job
    check_mavlink_url(gs.config.mavlink, "mavlink")
    for i, url in enumerate(gs.config.mavlink_out):
        check_mavlink_url(url, f"mavlink_out[{i}]")
    for i, url in enumerate(gs.config.mavlink_extra):
        check_mavlink_url(url, f"mavlink[{i + 1}]")
    svc = VehicleService(gs, settings)
    gs.services.register("vehicle", svc)
    gs.links.add(svc.monitor)
    flight = FlightCommands(svc)  # arm and mode refusals carry the autopilot's STATUSTEXT reasons
    gs.bus.handle("cmd/vehicle/mode", flight.set_mode)
    gs.bus.handle("cmd/vehicle/arm", flight.arm)
    gs.bus.handle("cmd/vehicle/goto", svc.goto)
    gs.bus.handle("cmd/vehicle/vision", svc.vision)
    gs.bus.handle("cmd/vehicle/takeoff", flight.takeoff)
    gs.bus.handle("cmd/vehicle/land", flight.land)
    gs.bus.handle("cmd/vehicle/rtl", flight.rtl)
    gs.bus.handle("cmd/vehicle/hold", flight.hold)
    gs.bus.handle("cmd/vehicle/kill", flight.kill)
    gs.add_state("mavlink", svc.state)
    statuslog = StatusLog(gs)  # STATUSTEXT by severity: alarms, the log panel, the recording
    statuslog.install()
    gs.services.register("autopilot_log", statuslog)
    battery_settings = gs.config.section("battery", BatterySettings)  # validated as it is built
    battery = BatteryWatch(gs, battery_settings)
    battery.install()
    gs.add_state("battery", battery.state)
    gs.supervisor.start("battery.params", battery.run)  # the autopilot's BATT_* thresholds
    gs.add_router(router)
    operations_of(gs)  # takeoff/goto/land `?operation=true`: /api/operations
    gs.add_router(rate_router)  # POST /api/vehicle/message_interval (set_rate_*)
    gs.add_router(param_router)

    async def run_link() -> None:
        # Opening the sockets is the task's first step, so a busy port is a reported task failure
        # (and retried), not a crash of the whole ground station.
        await svc.start()
        try:
            await asyncio.gather(svc.run_heartbeat(), svc.run_watch(), svc.run_streams(),
                                 svc.run_forwarder())
        finally:
            await svc.stop()

    gs.supervisor.start("mavlink", run_link)
    gs.on_stop(svc.stop)
