#!/usr/bin/env python3
"""MAVSDK-Python's `examples/telemetry.py`, ported to `groundstation.client`: four streams
printed side by side (battery, GPS info, in air, position), in MAVSDK's units and formats, from
the ground station's `WS /ws` frames.

The address is the ground station's HTTP URL; `--seconds S` stops after S seconds (MAVSDK's
runs until Ctrl-C, as this one does without it).

    groundstation demo
    python examples/mavsdk_telemetry.py             # --url http://HOST:PORT, --seconds 10
"""

import argparse
import asyncio
import logging

from groundstation.client import System

logging.basicConfig(level=logging.INFO)
logging.getLogger("httpx").setLevel(logging.WARNING)  # not one INFO line per request


async def run(url: str, seconds: float | None) -> None:
    # Init the drone
    drone = System()
    await drone.connect(system_address=url)

    # Start the tasks
    tasks = [
        asyncio.create_task(print_battery(drone)),
        asyncio.create_task(print_gps_info(drone)),
        asyncio.create_task(print_in_air(drone)),
        asyncio.create_task(print_position(drone)),
    ]

    # Keep the program running (indefinitely without --seconds)
    exit_event = asyncio.Event()
    if seconds is not None:
        asyncio.get_running_loop().call_later(seconds, exit_event.set)
    await exit_event.wait()
    for t in tasks:
        t.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)
    await drone.close()


async def print_battery(drone: System) -> None:
    async for battery in drone.telemetry.battery():
        print(f"Battery: {battery.remaining_percent}")


async def print_gps_info(drone: System) -> None:
    async for gps_info in drone.telemetry.gps_info():
        print(f"GPS info: {gps_info}")


async def print_in_air(drone: System) -> None:
    async for in_air in drone.telemetry.in_air():
        print(f"In air: {in_air}")


async def print_position(drone: System) -> None:
    async for position in drone.telemetry.position():
        print(position)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000", help="the ground station's HTTP API")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this long")
    a = ap.parse_args()
    asyncio.run(run(a.url, a.seconds))
