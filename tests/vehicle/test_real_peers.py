"""Real MAVLink peers beside the ground station: MAVProxy (pip) on `--mavlink-out`, and MAVSDK
(pip, its native library) on the simulated aircraft and on `--mavlink-out`.

Each skips with a one-line reason when the peer is not installed.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from groundstation.core.messages import SetModeCommand
from groundstation.sim.aircraft import AircraftEndpoint
from groundstation.vehicle.service import DEFAULT_STREAM_RATES
from tests.support.ports import free_udp_port
from tests.vehicle.test_vehicle import StandInModel, aircraft_for, config, start_gs, wait_for

# real peers from pip in their own processes (MAVProxy, mavsdk_server): the slow tier
pytestmark = pytest.mark.slow

MAVPROXY = shutil.which("mavproxy.py")
# generous for a loaded 2-core machine: a stall must not look like a lost link or a lost ack
SLOW = {"link_timeout_s": 3.0, "ack_timeout_s": 1.0, "mode_confirm_s": 5.0}


class MavProxy:
    """MAVProxy as a safety pilot's GCS: headless, commands on its stdin, its console read back."""

    def __init__(self, port: int, home: Path, source_system: int = 255) -> None:
        self.port, self.home, self.source_system = port, home, source_system
        self.lines: list[str] = []
        self.proc: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None

    async def start(self) -> MavProxy:
        assert MAVPROXY is not None
        self.home.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "HOME": str(self.home)}  # no user's ~/.mavproxy start-up scripts
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{self.port}", "--no-state", "--nowait",
            f"--source-system={self.source_system}", "--default-modules=mode,cmdlong",
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=self.home, env=env)
        self._reader = asyncio.get_running_loop().create_task(self._read())
        return self

    async def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        while True:
            line = await self.proc.stdout.readline()
            if not line:
                return
            self.lines.append(line.decode("utf-8", "replace"))

    def saw(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    async def command(self, line: str) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        await self.proc.stdin.drain()

    async def stop(self) -> None:
        if self.proc is not None and self.proc.returncode is None:
            self.proc.terminate()
            try:
                await asyncio.wait_for(self.proc.wait(), 10)
            except TimeoutError:
                self.proc.kill()
                await self.proc.wait()
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install MAVProxy)")
async def test_mavproxy_on_mavlink_out_flies_beside_the_ground_station(tmp_path: Path) -> None:
    p_pilot, p_twin = free_udp_port(), free_udp_port()
    # `udp:` on an output sends, as MAVProxy's own --out udp: does
    gs, svc, port = await start_gs(config(mavlink_out=[f"udp:127.0.0.1:{p_pilot}", f"udp:127.0.0.1:{p_twin}"], **SLOW))
    ac = await aircraft_for(port)
    pilot = await MavProxy(p_pilot, tmp_path / "pilot").start()
    twin: MavProxy | None = None
    try:
        # MAVProxy sees the vehicle through the ground station
        await wait_for(lambda: pilot.saw("Detected vehicle 1:1"), timeout_s=60)
        await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES), timeout_s=10)
        # a mode MAVProxy sets reaches the simulated aircraft, and our state follows it
        await pilot.command("mode LOITER")
        await wait_for(lambda: ac.mode == "LOITER", timeout_s=20)
        await wait_for(lambda: gs.bus.latest("vehicle/heartbeat").mode == "LOITER")
        await wait_for(lambda: svc.outputs[0].stats.by_type.get("HEARTBEAT", 0) >= 2, timeout_s=10)
        # MAVProxy's sysid (255) is not ours: no conflict
        assert not gs.alarms.is_active("mavlink.sysid_conflict")
        # MAVProxy asks for a mode the aircraft refuses (its DENIED ack goes to 255/190) while we
        # change mode: our command completes with our own ack
        for _ in range(3):
            await pilot.command("mode ACRO")
        res = await svc.set_mode(SetModeCommand(mode="GUIDED"))
        assert res.ok and res.data["result"] == "MAV_RESULT_ACCEPTED", res
        await wait_for(lambda: ac.stats["refused"] >= 3, timeout_s=20)
        assert ac.mode == "GUIDED"
        res = await svc.set_mode(SetModeCommand(mode="BRAKE"))
        assert res.ok, res
        await wait_for(lambda: pilot.saw("BRAKE"), timeout_s=20)  # MAVProxy sees our mode change
        # a second MAVProxy with our system id: the alarm
        twin = await MavProxy(p_twin, tmp_path / "twin", source_system=254).start()
        await wait_for(lambda: gs.alarms.is_active("mavlink.sysid_conflict"), timeout_s=60)
        assert any(c["where"] == svc.outputs[1].url for c in svc.state()["sysid_conflicts"])
    finally:
        if twin is not None:
            await twin.stop()
        await pilot.stop()
        await ac.stop()
        await gs.stop()


needs_mavsdk = pytest.mark.skipif(importlib.util.find_spec("mavsdk") is None,
                                  reason="mavsdk not installed (pip install mavsdk)")


async def _first_autopilot(sdk: Any) -> Any:
    system = await sdk.first_autopilot(timeout_s=30.0)
    assert system is not None, "MAVSDK found no autopilot"
    return system


@needs_mavsdk
async def test_mavsdk_gets_the_attitude_at_the_rate_it_asks_for_from_the_simulator() -> None:
    from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    port = free_udp_port()
    model = StandInModel()
    model.attitude[:] = [0.1, -0.05, 0.3]  # FLU/ENU: roll, pitch, yaw
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True)
        await ac.start()
        try:
            system = await _first_autopilot(sdk)
            assert await system.autopilot_type() == Autopilot.ARDUPILOT
            tel = TelemetryAsync(system)
            assert ac.intervals["ATTITUDE"] == pytest.approx(0.25)  # the simulator's default, 4 Hz
            for rate_hz in (20.0, 5.0):
                await tel.set_rate_attitude_euler(rate_hz)
                assert ac.intervals["ATTITUDE"] == pytest.approx(1.0 / rate_hz)  # the rate it asked for
            await tel.set_rate_attitude_euler(25.0)
            got = []
            async for a in tel.subscribe_attitude_euler():
                got.append(a)
                if len(got) >= 25:
                    break
            # MAVSDK reports FRD/NED degrees: roll same, pitch flipped, yaw = 90 deg - yaw_enu
            a = got[-1]
            assert a.roll_deg == pytest.approx(math.degrees(0.1), abs=0.01)
            assert a.pitch_deg == pytest.approx(math.degrees(0.05), abs=0.01)
            assert a.yaw_deg == pytest.approx(90.0 - math.degrees(0.3), abs=0.01)
            assert ac.intervals["ATTITUDE"] == pytest.approx(0.04)
        finally:
            await ac.stop()


@needs_mavsdk
async def test_mavsdk_on_mavlink_out_sets_its_rate_and_the_ground_station_leaves_it() -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    p = free_udp_port()
    gs, svc, port = await start_gs(config(mavlink_out=[f"udp:127.0.0.1:{p}"], **SLOW))
    ac = await aircraft_for(port)
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    try:
        await wait_for(lambda: svc.connected and svc.stream_results.get("ATTITUDE") == "50 Hz", timeout_s=10)
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{p}")
            system = await _first_autopilot(sdk)
            assert await system.get_system_id() == 1
            tel = TelemetryAsync(system)
            await tel.set_rate_attitude_euler(10.0)
            assert ac.intervals["ATTITUDE"] == pytest.approx(0.1)
            await wait_for(lambda: "ATTITUDE" in svc.overridden)
            results = await svc.request_streams()  # what our reconnection would do
            assert results["ATTITUDE"] == "left to an output"
            assert ac.intervals["ATTITUDE"] == pytest.approx(0.1)
            # MAVSDK's ground-station id (245) is not ours, and our own commands still complete
            assert not gs.alarms.is_active("mavlink.sysid_conflict")
            res = await svc.set_mode(SetModeCommand(mode="GUIDED"))
            assert res.ok, res
            async for a in tel.subscribe_attitude_euler():
                assert math.isfinite(a.roll_deg)
                break
    finally:
        await ac.stop()
        await gs.stop()


@needs_mavsdk
@pytest.mark.slow
async def test_mavsdk_and_our_client_read_the_same_fields(tmp_path: Path) -> None:
    """MAVSDK itself on `--mavlink-out` and `groundstation.client` on the API, one
    `groundstation sim` aircraft on the ground: the fields MAVSDK's examples print (position,
    attitude_euler, battery, GPS info, armed, flight mode) agree, in MAVSDK's units."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    from groundstation.client import FlightMode, System
    from tests.support.procs import GsProcess, Ports, SimProcess

    out = free_udp_port()
    p = Ports()
    gs = GsProcess(p, tmp_path, vehicle="mvs", extra=["--mavlink-out", f"udp:127.0.0.1:{out}"]).start()
    sim = SimProcess(p, tmp_path, f"mqtt://127.0.0.1:{p.mqtt}", vehicle="mvs",
                     extra=["--leader", "none", "--start", "ground"]).start()
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    drone = System()

    async def first(gen: Any) -> Any:
        try:
            return await asyncio.wait_for(anext(gen), 30)
        finally:
            await gen.aclose()

    try:
        async with Mavsdk(cfg) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{out}")
            tel = TelemetryAsync(await _first_autopilot(sdk))
            await drone.connect(gs.base)
            async for st in drone.core.connection_state():
                if st.is_connected:
                    break
            theirs = await first(tel.subscribe_position())
            ours = await first(drone.telemetry.position())
            assert ours.latitude_deg == pytest.approx(theirs.latitude_deg, abs=1e-6)
            assert ours.longitude_deg == pytest.approx(theirs.longitude_deg, abs=1e-6)
            assert ours.absolute_altitude_m == pytest.approx(theirs.absolute_altitude_m, abs=0.05)
            assert ours.relative_altitude_m == pytest.approx(theirs.relative_altitude_m, abs=0.05)
            a_theirs = await first(tel.subscribe_attitude_euler())
            a_ours = await first(drone.telemetry.attitude_euler())  # on the ground: it holds still
            assert a_ours.roll_deg == pytest.approx(a_theirs.roll_deg, abs=0.5)
            assert a_ours.pitch_deg == pytest.approx(a_theirs.pitch_deg, abs=0.5)
            assert math.cos(math.radians(a_ours.yaw_deg - a_theirs.yaw_deg)) > math.cos(math.radians(0.5))
            b_theirs = await first(tel.subscribe_battery())
            b_ours = await first(drone.telemetry.battery())
            assert b_ours.voltage_v == pytest.approx(b_theirs.voltage_v, rel=0.02)
            assert b_ours.remaining_percent == pytest.approx(b_theirs.remaining_percent, abs=1.5)
            g_theirs = await first(tel.subscribe_gps_info())
            g_ours = await first(drone.telemetry.gps_info())
            assert g_ours.num_satellites == g_theirs.num_satellites
            assert g_ours.fix_type.name == g_theirs.fix_type.name
            assert await first(drone.telemetry.armed()) is await first(tel.subscribe_armed()) is False
            m_ours = await first(drone.telemetry.flight_mode())
            m_theirs = await first(tel.subscribe_flight_mode())
            assert isinstance(m_ours, FlightMode) and m_ours.mavsdk == m_theirs.name, (m_ours, m_theirs)
    finally:
        await drone.close()
        sim.stop()
        gs.stop()
