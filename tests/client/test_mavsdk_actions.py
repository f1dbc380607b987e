"""Issue 23: the MAVSDK-shaped actions that tests/client/test_mavsdk_shape.py does not fly,
against `groundstation run` + `groundstation sim` (their own processes): `action.disarm()`,
`action.return_to_launch()` and `action.kill()` return on the autopilot's answer, and the
heartbeat shows what they did."""

from __future__ import annotations

import pytest

from groundstation.client import System
from tests.client.test_mavsdk_shape import FLY_S, drone, first, rig  # noqa: F401 (fixtures)
from tests.support.procs import GsProcess
from tests.support.waiting import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]


async def test_disarm_rtl_and_kill_on_the_autopilots_answer(drone: System, rig: GsProcess) -> None:  # noqa: F811
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, FLY_S, "on the ground, disarmed")
    # disarm on the ground
    await drone.vehicle.set_mode("STABILIZE")
    await drone.action.arm()
    assert await first(drone.telemetry.armed()) is True
    await drone.action.disarm()
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, 10, "disarmed by action.disarm")
    # return to launch from the air: the autopilot takes RTL
    await drone.action.set_takeoff_altitude(2.0)
    await drone.action.takeoff()
    await drone.action.wait_until_airborne(timeout=FLY_S)
    await drone.action.return_to_launch()
    assert rig.state()["vehicle"]["mode"] == "RTL"
    # kill in the air: a forced disarm, the motors stop (MAVSDK's kill takes no confirmation)
    await drone.action.kill()
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, 10, "disarmed by action.kill")
    assert await first(drone.telemetry.armed()) is False
