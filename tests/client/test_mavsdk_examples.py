"""MAVSDK-Python's two examples, ported (examples/mavsdk_takeoff_and_land.py and
examples/mavsdk_telemetry.py), run unchanged as scripts against `groundstation demo` (starting
on the ground) and against the real ArduCopter SITL behind `groundstation run`; the flight
actions of the MAVSDK-shaped client against ArduCopter itself. Their output has MAVSDK's fields
and formats; the aircraft really took off and landed."""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from groundstation.client import Refused, System
from tests import ROOT
from tests.support.procs import DemoProcess, GsProcess, Ports, env
from tests.support.sitl import SITL_SKIP, sitl_process
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

TAKEOFF_AND_LAND = ROOT / "examples" / "mavsdk_takeoff_and_land.py"
TELEMETRY = ROOT / "examples" / "mavsdk_telemetry.py"
SLOW = 240.0  # wall seconds: SITL's EKF needs its time, the machine is shared

POSITION = re.compile(r"^Position: \[latitude_deg: (-?[\d.]+), longitude_deg: (-?[\d.]+), "
                      r"absolute_altitude_m: (-?[\d.]+), relative_altitude_m: (-?[\d.e-]+)\]$")
GPS = re.compile(r"^GPS info: GpsInfo: \[num_satellites: (\d+), fix_type: (\w+)\]$")


def run_example(script: Path, url: str, *args: str, timeout_s: float = SLOW) -> list[str]:
    r = subprocess.run([sys.executable, str(script), "--url", url, *args], capture_output=True,
                       text=True, timeout=timeout_s, env=env(), cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r.stdout.splitlines()


def check_telemetry(lines: list[str], state: dict[str, Any]) -> None:
    """The lines MAVSDK's telemetry example prints, with values the station agrees with."""
    pos = [POSITION.match(x) for x in lines if x.startswith("Position:")]
    assert pos and all(pos), [x for x in lines if x.startswith("Position:")][:3]
    g = state["vehicle"]["global_position"]
    lat, lon, amsl, rel = (float(v) for v in pos[-1].groups())  # type: ignore[union-attr]
    assert lat == pytest.approx(g["lat_deg"], abs=1e-4) and lon == pytest.approx(g["lon_deg"], abs=1e-4)
    assert amsl == pytest.approx(g["alt_m"], abs=1.0) and abs(rel) < 1.0
    gps = [GPS.match(x) for x in lines if x.startswith("GPS info:")]
    assert gps and all(gps), lines[:10]
    assert int(gps[-1].group(1)) >= 6 and gps[-1].group(2) in ("FIX_3D", "FIX_DGPS", "RTK_FLOAT", "RTK_FIXED")  # type: ignore[union-attr]
    battery = [float(x.split(": ", 1)[1]) for x in lines if x.startswith("Battery:")]
    assert battery and all(0.0 <= b <= 100.0 for b in battery)
    assert "In air: False" in lines


def check_takeoff_and_land(lines: list[str]) -> None:
    order = ["Waiting for drone to connect...", "-- Connected to drone!",
             "Waiting for drone to have a global position estimate...", "-- Global position estimate OK",
             "-- Arming", "-- Taking off", "-- Landing"]
    assert [x for x in lines if x in order] == order, lines


# ------------------------------------------------------------------ against groundstation demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DemoProcess]:
    tmp = tmp_path_factory.mktemp("demo")
    d = DemoProcess(Ports(), tmp, extra=["--start", "ground", "--leader-sim", "off",
                                         "--fleet-http", "127.0.0.1:0"]).start()
    try:
        yield d
    finally:
        d.stop()


def test_the_examples_against_the_demo(demo: DemoProcess) -> None:
    check_telemetry(run_example(TELEMETRY, demo.base, "--seconds", "4"), demo.state())
    highest = 0.0
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, str(TAKEOFF_AND_LAND), "--url", demo.base],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env(), cwd=ROOT)
    try:
        while proc.poll() is None and time.monotonic() - t0 < SLOW:
            highest = max(highest, demo.state()["vehicle"]["global_position"]["relative_alt_m"] or 0.0)
            time.sleep(0.2)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out[-3000:]
    check_takeoff_and_land(out.splitlines())
    assert highest > 2.0  # it flew (MAVSDK's default take-off altitude is 2.5 m)
    assert demo.state()["vehicle"]["mode"] == "LAND"
    wait_until(lambda: demo.state()["vehicle"]["armed"] is False, SLOW, "the landing and disarm")


# ------------------------------------------------------------------ against ArduCopter SITL


@pytest.fixture(scope="module")
def sitl_gs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    tmp = tmp_path_factory.mktemp("sitl")
    p = Ports()
    gs = GsProcess(p, tmp, vehicle="sitl", config="[mavlink]\nmode_confirm_s = 5.0\n").start()
    proc = sitl_process(p.mav, speedup=5).start()
    try:
        wait_until(lambda: bool(gs.state()["vehicle"]["connected"]), 60, "SITL's heartbeat")
        yield gs
    finally:
        proc.stop()
        gs.stop()


async def ready(drone: System) -> None:
    """What MAVSDK's example waits for, and armable (ArduPilot's own pre-arm checks passed)."""
    deadline = time.monotonic() + SLOW
    async for health in drone.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok and health.is_armable:
            return
        assert time.monotonic() < deadline, health


@SITL_SKIP
async def test_flight_actions_on_arducopter(sitl_gs: GsProcess) -> None:
    drone = System()
    await drone.connect(sitl_gs.base)
    try:
        await ready(drone)
        deadline = time.monotonic() + 60
        while True:  # the EKF may still settle after the health turned good
            try:
                await drone.action.arm()
                break
            except Refused as exc:
                assert exc.reasons or "MAV_RESULT" in str(exc), exc
                assert time.monotonic() < deadline, exc
                await drone.sleep(1.0)
        assert await anext(aiter(drone.telemetry.armed())) is True
        await drone.action.set_takeoff_altitude(3.0)
        await drone.action.takeoff()
        await drone.action.wait_until_airborne(timeout=SLOW)
        pos = await anext(aiter(drone.telemetry.position()))
        assert pos.relative_altitude_m == pytest.approx(3.0, abs=0.5)
        att = await anext(aiter(drone.telemetry.attitude_euler()))
        assert abs(att.roll_deg) < 15 and abs(att.pitch_deg) < 15 and -180 <= att.yaw_deg <= 180
        assert await anext(aiter(drone.telemetry.in_air())) is True
        assert await anext(aiter(drone.telemetry.flight_mode())) == "GUIDED"
        # goto_location through ArduCopter's own global and local frames: 4 m east
        lon = pos.longitude_deg + math.degrees(4.0 / (6378137.0 * math.cos(math.radians(pos.latitude_deg))))
        await drone.action.goto_location(pos.latitude_deg, lon, pos.absolute_altitude_m, float("nan"))
        await drone.action.wait_until_at(pos.latitude_deg, lon, pos.absolute_altitude_m, tolerance_m=0.6,
                                         timeout=SLOW)
        # and ours, ENU metres, waited on as an operation: back over home
        res = await drone.vehicle.goto(0.0, 0.0, 3.0, tolerance=0.5, timeout=120)
        assert math.dist(res["position"], [0.0, 0.0, 3.0]) <= 0.5
        await drone.action.land()
        await drone.action.wait_until_landed(timeout=SLOW)
        assert await anext(aiter(drone.telemetry.in_air())) is False
    finally:
        await drone.close()


@SITL_SKIP
async def test_the_examples_against_arducopter(sitl_gs: GsProcess) -> None:
    drone = System()
    await drone.connect(sitl_gs.base)
    try:
        await ready(drone)
        await drone.wait_for(lambda s: s["vehicle"]["armed"] is False, SLOW, "landed")
        await drone.vehicle.set_mode("STABILIZE")  # as SITL boots: the example arms in it
    finally:
        await drone.close()
    check_telemetry(run_example(TELEMETRY, sitl_gs.base, "--seconds", "4"), sitl_gs.state())
    check_takeoff_and_land(run_example(TAKEOFF_AND_LAND, sitl_gs.base))
    wait_until(lambda: sitl_gs.state()["vehicle"]["armed"] is False, SLOW, "the landing and disarm")
