"""MAVSDK-Python's two examples, ported (examples/mavsdk_takeoff_and_land.py and
examples/mavsdk_telemetry.py), run unchanged as scripts against `groundstation demo` (starting
on the ground) and against the real ArduCopter SITL behind `groundstation run`; the flight
actions of the MAVSDK-shaped client against ArduCopter itself. Their output has MAVSDK's fields
and formats; the aircraft really took off and landed."""

from __future__ import annotations

import asyncio
import importlib.util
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
from tests.support.ports import free_udp_port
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
def mavsdk_port() -> int:
    """Where the SITL station's `--mavlink-out` sends, for MAVSDK's own mavsdk_server."""
    return free_udp_port()


@pytest.fixture(scope="module")
def sitl_gs(tmp_path_factory: pytest.TempPathFactory, mavsdk_port: int) -> Iterator[GsProcess]:
    tmp = tmp_path_factory.mktemp("sitl")
    p = Ports()
    gs = GsProcess(p, tmp, vehicle="sitl", config="[mavlink]\nmode_confirm_s = 5.0\n",
                   extra=["--mavlink-out", f"udp:127.0.0.1:{mavsdk_port}"]).start()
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


NEEDS_MAVSDK = pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None,
                                  reason="mavsdk not installed (pip install mavsdk)")
BATTERY = re.compile(r"^Battery: (-?[\d.]+)$")


@SITL_SKIP
@NEEDS_MAVSDK
async def test_the_telemetry_example_matches_mavsdk_on_the_same_sitl(sitl_gs: GsProcess,
                                                                    mavsdk_port: int) -> None:
    """MAVSDK-Python itself (its mavsdk_server) on the station's `--mavlink-out`, the same
    ArduCopter SITL: what examples/mavsdk_telemetry.py prints (position, battery, GPS info, in
    air where MAVSDK has it) and our attitude_euler, flight mode and armed agree with MAVSDK's own values of the
    same moment (the aircraft on the ground, holding still), in MAVSDK's units."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from groundstation.client import FlightMode

    drone = System()
    await drone.connect(sitl_gs.base)

    async def first(gen: Any) -> Any:
        try:
            return await asyncio.wait_for(anext(gen), 30)
        finally:
            await gen.aclose()

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    try:
        await ready(drone)
        await drone.wait_for(lambda s: s["vehicle"]["armed"] is False, SLOW, "on the ground, disarmed")
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")
            system = await sdk.first_autopilot(timeout_s=60.0)
            assert system is not None, "MAVSDK found no autopilot on --mavlink-out"
            tel = TelemetryAsync(system)
            theirs: dict[str, Any] = {}

            async def keep(name: str, gen: Any) -> None:
                async for v in gen:
                    theirs[name] = v

            watch = [asyncio.create_task(keep("position", tel.subscribe_position())),
                     asyncio.create_task(keep("battery", tel.subscribe_battery())),
                     asyncio.create_task(keep("gps", tel.subscribe_gps_info())),
                     asyncio.create_task(keep("in_air", tel.subscribe_in_air()))]
            try:
                # the example, as a script, while MAVSDK reads the same aircraft beside it
                proc = await asyncio.create_subprocess_exec(
                    sys.executable, str(TELEMETRY), "--url", sitl_gs.base, "--seconds", "6",
                    stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env(), cwd=ROOT)
                out, err = await asyncio.wait_for(proc.communicate(), SLOW)
                assert proc.returncode == 0, out.decode()[-3000:] + err.decode()[-3000:]
            finally:
                for t in watch:
                    t.cancel()
                await asyncio.gather(*watch, return_exceptions=True)
            lines = out.decode().splitlines()
            # MAVSDK's in_air is EXTENDED_SYS_STATE, which ArduCopter sends only when asked for
            # it (`In air` is then compared below); the others it always has
            assert {"position", "battery", "gps"} <= theirs.keys(), theirs.keys()
            pos = [m for m in (POSITION.match(x) for x in lines) if m]
            assert pos, lines[:10]
            lat, lon, amsl, rel = (float(v) for v in pos[-1].groups())
            p = theirs["position"]
            assert lat == pytest.approx(p.latitude_deg, abs=2e-6)  # ~0.2 m
            assert lon == pytest.approx(p.longitude_deg, abs=2e-6)
            assert amsl == pytest.approx(p.absolute_altitude_m, abs=0.3)
            assert rel == pytest.approx(p.relative_altitude_m, abs=0.3)
            bat = [float(m.group(1)) for m in (BATTERY.match(x) for x in lines) if m]
            assert bat and bat[-1] == pytest.approx(theirs["battery"].remaining_percent, abs=2.0)
            gps = [m for m in (GPS.match(x) for x in lines) if m]
            assert gps, lines[:10]
            assert int(gps[-1].group(1)) == theirs["gps"].num_satellites
            assert gps[-1].group(2) == theirs["gps"].fix_type.name
            assert "In air: False" in lines
            if "in_air" in theirs:
                assert theirs["in_air"] is False
            # the fields the example does not print: ours from the client, theirs from MAVSDK
            a_theirs = await first(tel.subscribe_attitude_euler())
            a_ours = await first(drone.telemetry.attitude_euler())
            assert a_ours.roll_deg == pytest.approx(a_theirs.roll_deg, abs=2.0)
            assert a_ours.pitch_deg == pytest.approx(a_theirs.pitch_deg, abs=2.0)
            assert math.cos(math.radians(a_ours.yaw_deg - a_theirs.yaw_deg)) > math.cos(math.radians(3.0))
            b_ours = await first(drone.telemetry.battery())
            b_theirs = await first(tel.subscribe_battery())
            assert b_ours.voltage_v == pytest.approx(b_theirs.voltage_v, rel=0.02)
            m_ours = await first(drone.telemetry.flight_mode())
            m_theirs = await first(tel.subscribe_flight_mode())
            assert isinstance(m_ours, FlightMode) and m_ours.mavsdk == m_theirs.name, (m_ours, m_theirs)
            assert await first(drone.telemetry.armed()) is await first(tel.subscribe_armed()) is False
    finally:
        await drone.close()
