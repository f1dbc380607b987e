#!/usr/bin/env python3
"""MAVSDK-Python's `examples/takeoff_and_land.py`, ported to `groundstation.client`: the same
steps in the same order (wait for the connection, for a global position and home, arm, take
off, hover 10 s, land), printing the same lines, through the ground station's API.

What changes in the port (docs/missions.md has the table): the address is the ground station's
HTTP URL (it holds the MAVLink link), and `takeoff()` goes to `set_takeoff_altitude()` (2.5 m,
MAVSDK's default) through the station's take-off operation.

    groundstation demo --start ground               # or: groundstation demo --autopilot sitl
    python examples/mavsdk_takeoff_and_land.py      # --url http://HOST:PORT for another station
"""

import argparse
import asyncio
import logging

from groundstation.client import System

logging.basicConfig(level=logging.INFO)
logging.getLogger("httpx").setLevel(logging.WARNING)  # not one INFO line per request


async def run(url: str) -> None:
    drone = System()
    await drone.connect(system_address=url)

    status_text_task = asyncio.ensure_future(print_status_text(drone))

    print("Waiting for drone to connect...")
    async for state in drone.core.connection_state():
        if state.is_connected:
            print("-- Connected to drone!")
            break

    print("Waiting for drone to have a global position estimate...")
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            print("-- Global position estimate OK")
            break

    print("-- Arming")
    await drone.action.arm()

    print("-- Taking off")
    await drone.action.takeoff()

    await asyncio.sleep(10)

    print("-- Landing")
    await drone.action.land()

    status_text_task.cancel()
    await drone.close()


async def print_status_text(drone: System) -> None:
    try:
        async for status_text in drone.telemetry.status_text():
            print(f"Status: {status_text.type.name}: {status_text.text}")
    except asyncio.CancelledError:
        return


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the ground station's HTTP API")
    asyncio.run(run(ap.parse_args().url))
