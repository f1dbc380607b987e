"""The long vehicle actions behind operations (`?operation=true`, api/operations.py).

- takeoff: the `cmd/vehicle/takeoff` request itself (it already waits for the altitude);
- goto: `cmd/vehicle/goto`, then until the UAV's position (as `/api/state` `vehicle.position`:
  motion capture when fresh, else the autopilot's) is within `tolerance_m` of the target;
- land: `cmd/vehicle/land`, then until the autopilot disarms after touchdown.

Each ends with one `CommandResult`: accepted once there, `refused` if the mode left GUIDED
(goto) or LAND (land) on the way, `unavailable` if the autopilot went silent, `timeout`.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import TYPE_CHECKING

from groundstation.core.messages import CommandResult, GotoCommand, LandCommand, TakeoffCommand

if TYPE_CHECKING:
    from groundstation.core.bus import Bus

MOCAP_FRESH_S = 0.5  # as core/state.py: an older mocap pose yields to the autopilot's
HEARTBEAT_FRESH_S = 3.0
LAND_MODE_S = 5.0  # the heartbeat must show LAND within this long after the command
# the take-off request's own margin over its climb (vehicle/routes.py TAKEOFF_MARGIN_S)
TAKEOFF_MARGIN_S = 30.0


def position_enu(bus: Bus) -> list[float] | None:
    """The UAV position as `/api/state` gives it: a fresh mocap pose, else the autopilot's."""
    pose = bus.latest("vehicle/pose")
    if pose is not None and (bus.age_s("vehicle/pose") or 0.0) <= MOCAP_FRESH_S:
        return [float(v) for v in pose.position]
    lp = bus.latest("vehicle/local_position")
    return None if lp is None else [float(lp.x), float(lp.y), float(lp.z)]


def _link_lost(bus: Bus) -> bool:
    age = bus.age_s("vehicle/heartbeat")
    return age is None or age > HEARTBEAT_FRESH_S


async def takeoff(bus: Bus, cmd: TakeoffCommand) -> CommandResult:
    return await bus.request("cmd/vehicle/takeoff", cmd, timeout_s=cmd.timeout_s + TAKEOFF_MARGIN_S)


async def goto(bus: Bus, cmd: GotoCommand, tolerance_m: float, timeout_s: float) -> CommandResult:
    """Send the GUIDED target, then wait until within `tolerance_m` (3D) of it."""
    res = await bus.request("cmd/vehicle/goto", cmd)
    if not res.ok:
        return res
    target = [cmd.x, cmd.y, cmd.z]
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    with bus.subscribe("vehicle/local_position", "vehicle/pose", "vehicle/heartbeat", maxsize=8) as sub:
        while True:
            here = position_enu(bus)
            if here is not None and math.dist(here, target) <= tolerance_m:
                return CommandResult(True, "accepted", f"at {_fmt(here)} (target {_fmt(target)} "
                                     f"+- {tolerance_m:g} m)", data={
                                         "position": here, "target": target,
                                         "elapsed_s": round(time.monotonic() - t0, 3)})
            hb = bus.latest("vehicle/heartbeat")
            if hb is not None and hb.mode != "GUIDED":
                return CommandResult(False, "refused", f"goto: the mode changed to {hb.mode} on the way",
                                     data={"position": here, "target": target})
            if _link_lost(bus):
                return CommandResult(False, "unavailable", "goto: vehicle link lost: no autopilot heartbeat")
            left = deadline - time.monotonic()
            if left <= 0:
                return CommandResult(False, "timeout", f"goto: {_fmt(target)} +- {tolerance_m:g} m not "
                                     f"reached in {timeout_s:g} s (at {_fmt(here)})",
                                     data={"position": here, "target": target})
            try:
                await asyncio.wait_for(sub.get(), min(left, 0.5))
            except TimeoutError:
                pass


async def land(bus: Bus, timeout_s: float) -> CommandResult:
    """LAND, then wait until the autopilot disarms after touchdown."""
    res = await bus.request("cmd/vehicle/land", LandCommand())
    if not res.ok:
        return res
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    in_land = False  # a heartbeat said LAND since the command (an older one may still be cached)
    with bus.subscribe("vehicle/heartbeat", maxsize=8) as sub:
        while True:
            hb = bus.latest("vehicle/heartbeat")
            if hb is not None and hb.mode == "LAND":
                in_land = True
            if hb is not None and not hb.armed:
                return CommandResult(True, "accepted", "landed and disarmed",
                                     data={"elapsed_s": round(time.monotonic() - t0, 3)})
            if hb is not None and hb.mode != "LAND" and (in_land or time.monotonic() - t0 > LAND_MODE_S):
                return CommandResult(False, "refused", f"land: the mode changed to {hb.mode} before touchdown")
            if _link_lost(bus):
                return CommandResult(False, "unavailable", "land: vehicle link lost: no autopilot heartbeat")
            left = deadline - time.monotonic()
            if left <= 0:
                return CommandResult(False, "timeout", f"land: still armed after {timeout_s:g} s")
            try:
                await asyncio.wait_for(sub.get(), min(left, 1.0))
            except TimeoutError:
                pass


def _fmt(p: list[float] | None) -> str:
    return "unknown" if p is None else "[" + ", ".join(f"{v:.2f}" for v in p) + "] m"
