"""sim/aircraft.py: the simulated ArduPilot Copter, seen by real MAVLink clients over loopback UDP."""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil

from groundstation.devices.mavlink.link import MavlinkLink, mavlink
from groundstation.sim.aircraft import HOME_LAT_DEG, HOME_LON_DEG, AircraftEndpoint


class StandInModel:
    """The `FullModel` contract's members (docs/architecture.md), with trivial kinematics."""

    def __init__(self, start: str = "air") -> None:
        air = start == "air"
        self.t = 0.0
        self.position = np.array([0.0, 0.0, 2.0 if air else 0.0])
        self.velocity = np.zeros(3)
        self.attitude = np.zeros(3)
        self.rates = np.zeros(3)
        self.armed = air
        self.on_ground = not air
        self.control = "position" if air else "off"
        self.position_setpoint = self.position.copy()
        self.yaw_setpoint = 0.0
        self.steps = 0

    def step(self, dt: float) -> None:
        self.t += dt
        self.steps += 1
        if self.control == "position" and self.armed:
            self.position = self.position + (self.position_setpoint - self.position) * min(1.0, 2 * dt)
            self.on_ground = self.position[2] <= 0.01
        elif self.control == "land":
            self.position[2] = max(0.0, self.position[2] - 0.5 * dt)
            if self.position[2] == 0.0:
                self.on_ground, self.armed, self.control = True, False, "off"

    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - self.t / 600.0)


async def wait_for(pred: Callable[[], Any], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


class Gcs:
    """A GCS peer built on our link: collects what the aircraft sends."""

    def __init__(self, url: str = "udpin:127.0.0.1:0", sysid: int = 255) -> None:
        self.msgs: list[Any] = []
        self.link = MavlinkLink(url, on_message=self.msgs.append, source_system=sysid)

    async def __aenter__(self) -> Gcs:
        await self.link.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.link.stop()

    @property
    def port(self) -> int:
        return self.link.local_address[1]  # type: ignore[index]

    def of(self, t: str) -> list[Any]:
        return [m for m in self.msgs if m.get_type() == t]

    def command(self, cmd: int, *p: float) -> None:
        params = [float(x) for x in p] + [0.0] * (7 - len(p))
        self.link.send(self.link.mav.command_long_encode(1, 1, cmd, 0, *params))

    async def ack(self, cmd: int, n_before: int) -> int:
        await wait_for(lambda: len([a for a in self.of("COMMAND_ACK") if a.command == cmd]) > n_before)
        return int([a for a in self.of("COMMAND_ACK") if a.command == cmd][-1].result)

    def acks(self, cmd: int) -> int:
        return len([a for a in self.of("COMMAND_ACK") if a.command == cmd])


async def _pair(model: Any, gcs: Gcs) -> AircraftEndpoint:
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{gcs.port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05  # fast heartbeats keep the tests short
    await ac.start()
    await wait_for(lambda: gcs.of("HEARTBEAT"))  # a udpin GCS can answer once it has heard the aircraft
    return ac


# ------------------------------------------------------------------ the "done when", with mavutil


async def test_mavutil_sees_an_arducopter_gets_50hz_attitude_sets_guided_and_arms() -> None:
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = conn.port.getsockname()[1]
    model = StandInModel(start="ground")
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True)
    await ac.start()

    def client() -> dict[str, Any]:
        # A plain pymavlink script, in a thread (blocking recv_match never runs in the loop).
        out: dict[str, Any] = {}
        hb = conn.wait_heartbeat(timeout=5)
        out["type"], out["autopilot"] = hb.type, hb.autopilot
        out["mode0"], out["armed0"] = conn.flightmode, conn.motors_armed()
        conn.mav.command_long_send(conn.target_system, conn.target_component,
                                   mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   mavlink.MAVLINK_MSG_ID_ATTITUDE, 20000, 0, 0, 0, 0, 0)
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        out["rate_ack"] = ack.result if ack else None
        conn.recv_match(type="ATTITUDE", blocking=True, timeout=2)
        t0, n = time.monotonic(), 0
        while time.monotonic() - t0 < 2.0:
            if conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5) is not None:
                n += 1
        out["att_hz"] = n / (time.monotonic() - t0)
        conn.set_mode("GUIDED")
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        out["mode_ack"] = (ack.command, ack.result) if ack else None
        # heartbeats come at 1 Hz, and the one already on its way shows the old mode: a few of
        # them on a loaded machine, not 3 s
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline and conn.recv_match(
                type="HEARTBEAT", blocking=True, timeout=1) is not None and conn.flightmode != "GUIDED":
            pass
        out["mode1"] = conn.flightmode
        conn.arducopter_arm()
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
        out["arm_ack"] = (ack.command, ack.result) if ack else None
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline and not conn.motors_armed():
            conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
        out["armed1"] = bool(conn.motors_armed())
        return out

    try:
        out = await asyncio.wait_for(asyncio.to_thread(client), 40)
    finally:
        await ac.stop()
        conn.close()
    print(f"ATTITUDE at {out['att_hz']:.1f} Hz")
    assert out["type"] == mavlink.MAV_TYPE_QUADROTOR
    assert out["autopilot"] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert out["mode0"] == "STABILIZE" and not out["armed0"]
    assert out["rate_ack"] == mavlink.MAV_RESULT_ACCEPTED
    assert 45.0 <= out["att_hz"] <= 55.0
    assert out["mode_ack"] == (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    assert out["mode1"] == "GUIDED"
    assert out["arm_ack"] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED)
    assert out["armed1"] is True and model.armed


# ------------------------------------------------------------------ telemetry in NED/FRD


async def test_telemetry_is_converted_to_ned_frd() -> None:
    model = StandInModel()
    model.position = np.array([1.0, 2.0, 3.0])  # ENU: 1 m east, 2 m north, 3 m up
    model.position_setpoint = model.position.copy()
    model.velocity = np.array([0.5, -0.25, 0.1])
    model.attitude = np.array([0.1, 0.2, 0.3])  # FLU: right side down, nose down, yaw 0.3 from east
    model.rates = np.array([0.01, 0.02, 0.03])
    async with Gcs() as g:
        ac = await _pair(model, g)
        try:
            for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
                g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE
                          if name == "ATTITUDE" else getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), 20000)
            await wait_for(lambda: g.of("ATTITUDE") and g.of("LOCAL_POSITION_NED")
                           and g.of("GLOBAL_POSITION_INT") and g.of("BATTERY_STATUS"))
        finally:
            await ac.stop()
    att = g.of("ATTITUDE")[-1]
    assert att.roll == pytest.approx(0.1, abs=1e-6)
    assert att.pitch == pytest.approx(-0.2, abs=1e-6)  # FLU nose-down positive -> FRD nose-up positive
    assert att.yaw == pytest.approx(math.pi / 2 - 0.3, abs=1e-6)  # from north, clockwise
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.01, -0.02, -0.03), abs=1e-6)
    lp = g.of("LOCAL_POSITION_NED")[-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((2.0, 1.0, -3.0), abs=1e-6)  # north, east, down
    assert (lp.vx, lp.vy, lp.vz) == pytest.approx((-0.25, 0.5, -0.1), abs=1e-6)
    gp = g.of("GLOBAL_POSITION_INT")[-1]
    # 2 m north = 2 / 6378137 rad of latitude; 1 m east = 1 / (6378137 cos(lat)) rad of longitude
    assert gp.lat == round((HOME_LAT_DEG + math.degrees(2 / 6378137.0)) * 1e7)
    assert gp.lon == pytest.approx((HOME_LON_DEG + math.degrees(1 / (6378137.0 * math.cos(
        math.radians(HOME_LAT_DEG))))) * 1e7, abs=1)
    assert gp.relative_alt == 3000 and gp.alt == 13000
    bs = g.of("BATTERY_STATUS")[-1]
    cells = [v for v in bs.voltages if v != 65535]
    assert len(cells) == 6 and 3500 <= cells[0] <= 4200
    hb = g.of("HEARTBEAT")[-1]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode == 16  # starts as the paper's experiments: POSHOLD, armed, at 2 m


# ------------------------------------------------------------------ stream rates


async def test_message_interval_disable_default_and_data_streams() -> None:
    async with Gcs() as g:
        ac = await _pair(StandInModel(), g)
        try:
            n = g.acks(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
            g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
            assert await g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, n) == mavlink.MAV_RESULT_ACCEPTED
            assert ac.intervals["ATTITUDE"] is None
            g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 0)
            assert await g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, n + 1) == mavlink.MAV_RESULT_ACCEPTED
            assert ac.intervals["ATTITUDE"] == pytest.approx(0.25)  # back to the low default
            g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_SCALED_IMU3, 1000)
            assert await g.ack(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, n + 2) == mavlink.MAV_RESULT_FAILED
            g.link.send(g.link.mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 10, 1))
            await wait_for(lambda: ac.intervals["LOCAL_POSITION_NED"] == pytest.approx(0.1))
            assert ac.intervals["GLOBAL_POSITION_INT"] == pytest.approx(0.1)
            g.link.send(g.link.mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0))
            await wait_for(lambda: ac.intervals["ATTITUDE"] is None)
            assert ac.intervals["HEARTBEAT"] is not None  # the heartbeat is never a stream
            g.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            await wait_for(lambda: g.of("AUTOPILOT_VERSION"))
            assert g.of("AUTOPILOT_VERSION")[0].capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        finally:
            await ac.stop()


# ------------------------------------------------------------------ commands, as ArduPilot answers them


async def test_commands_are_acked_and_refused_like_arducopter() -> None:
    model = StandInModel()
    async with Gcs() as g:
        ac = await _pair(model, g)
        try:
            arm, mode = mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE
            g.command(arm, 1)  # already armed: accepted
            assert await g.ack(arm, 0) == mavlink.MAV_RESULT_ACCEPTED
            g.command(arm, 0)  # disarm in flight without force: refused, with a STATUSTEXT
            assert await g.ack(arm, 1) == mavlink.MAV_RESULT_FAILED
            await wait_for(lambda: any("flying" in s.text for s in g.of("STATUSTEXT")))
            assert model.armed
            g.command(mode, 1, 24)  # ZIGZAG: not a mode this aircraft flies
            assert await g.ack(mode, 0) == mavlink.MAV_RESULT_DENIED
            g.command(mode, 1, 4)
            assert await g.ack(mode, 1) == mavlink.MAV_RESULT_ACCEPTED
            await wait_for(lambda: g.of("HEARTBEAT")[-1].custom_mode == 4)
            # GUIDED flies to a NED target: 3 m north, 1 m east, 2.5 m up -> ENU (1, 3, 2.5)
            g.link.send(g.link.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1001_1111_1000, 3.0, 1.0, -2.5,
                0, 0, 0, 0, 0, 0, 0.0, 0))
            await wait_for(lambda: ac.stats["set_position_target"] == 1)
            assert list(model.position_setpoint) == pytest.approx([1.0, 3.0, 2.5])
            assert model.yaw_setpoint == pytest.approx(math.pi / 2)  # facing north
            g.command(mavlink.MAV_CMD_DO_REPOSITION)
            assert await g.ack(mavlink.MAV_CMD_DO_REPOSITION, 0) == mavlink.MAV_RESULT_UNSUPPORTED
            g.link.send(g.link.mav.set_mode_encode(1, 1, 6))  # legacy SET_MODE: RTL
            await wait_for(lambda: ac.mode == "RTL")
            assert list(model.position_setpoint[:2]) == [0.0, 0.0]  # home xy
            g.command(arm, 0, FORCE := 21196)
            assert FORCE == 21196
            assert await g.ack(arm, 2) == mavlink.MAV_RESULT_ACCEPTED
            assert not model.armed
            await wait_for(lambda: not g.of("HEARTBEAT")[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        finally:
            await ac.stop()


async def test_land_lands_and_disarms() -> None:
    model = StandInModel()
    model.position = np.array([0.0, 0.0, 0.3])
    async with Gcs() as g:
        ac = await _pair(model, g)
        try:
            g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 9)
            assert await g.ack(mavlink.MAV_CMD_DO_SET_MODE, 0) == mavlink.MAV_RESULT_ACCEPTED
            assert model.control == "land"
            await wait_for(lambda: not model.armed, timeout_s=5)
            await wait_for(lambda: any(s.text == "Disarming motors" for s in g.of("STATUSTEXT")))
            await wait_for(lambda: g.of("HEARTBEAT")[-1].custom_mode == 9
                           and not g.of("HEARTBEAT")[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # LAND is not an armable mode
            assert await g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_FAILED
        finally:
            await ac.stop()


async def test_vision_position_estimate_switches_the_source_once() -> None:
    async with Gcs() as g:
        ac = await _pair(StandInModel(), g)
        try:
            assert ac.position_source == "gps"
            for i in range(5):
                g.link.send(g.link.mav.vision_position_estimate_encode(i * 20000, 0.0, 0.0, -2.0, 0, 0, 0))
            await wait_for(lambda: ac.position_source == "vision")
            await wait_for(lambda: any("external nav" in s.text for s in g.of("STATUSTEXT")))
            await asyncio.sleep(0.05)
            assert sum("is using external nav" in s.text for s in g.of("STATUSTEXT")) == 1
            await wait_for(lambda: ac.position_source == "gps", timeout_s=2)  # silent > 0.5 s
        finally:
            await ac.stop()


async def test_several_gcs_on_udpin_each_get_the_streams() -> None:
    ac = AircraftEndpoint(StandInModel(), url="udpin:127.0.0.1:0", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    port = ac.local_address[1]  # type: ignore[index]
    try:
        async with Gcs(f"udpout:127.0.0.1:{port}") as a, Gcs(f"udpout:127.0.0.1:{port}", sysid=254) as b:
            for g in (a, b):
                g.link.send(g.link.mav.heartbeat_encode(6, 8, 0, 0, 4))
            await wait_for(lambda: a.of("HEARTBEAT") and b.of("HEARTBEAT"))
            b.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 5)
            assert await b.ack(mavlink.MAV_CMD_DO_SET_MODE, 0) == mavlink.MAV_RESULT_ACCEPTED
            await wait_for(lambda: a.of("HEARTBEAT")[-1].custom_mode == 5)  # a sees b's change
    finally:
        await ac.stop()


async def test_bad_input_never_stops_the_aircraft() -> None:
    model = StandInModel()
    async with Gcs() as g:
        ac = await _pair(model, g)
        try:
            g.link.send_bytes(b"\xfd\xff" + b"\x00" * 40)
            g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
            assert await g.ack(mavlink.MAV_CMD_DO_SET_MODE, 0) == mavlink.MAV_RESULT_ACCEPTED
            g.link.send(g.link.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1101_1111_1000, float("nan"), 0, 0,
                0, 0, 0, 0, 0, 0, 0, 0))
            g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert await g.ack(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_ACCEPTED
            assert ac.stats["set_position_target"] == 0  # the NaN target never reached the model
            g.command(mavlink.MAV_CMD_DO_SET_MODE, 1, float("nan"))
            assert await g.ack(mavlink.MAV_CMD_DO_SET_MODE, 1) == mavlink.MAV_RESULT_DENIED
            g.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, float("inf"))
            assert await g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0) == mavlink.MAV_RESULT_DENIED
            assert ac.mode == "GUIDED" and np.all(np.isfinite(model.position_setpoint))
            assert np.all(np.isfinite(model.position_setpoint))
        finally:
            await ac.stop()


# ------------------------------------------------------------------ over the real simulator model


async def test_real_full_model_takes_off_flies_guided_and_lands() -> None:
    from groundstation.sim.dynamics import FullModel

    model = FullModel(start="ground")
    async with Gcs() as g:
        ac = await _pair(model, g)
        try:
            assert ac.mode == "STABILIZE" and not model.armed
            cmd, arm = mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            g.command(cmd, 1, 4)
            assert await g.ack(cmd, 0) == mavlink.MAV_RESULT_ACCEPTED
            g.command(arm, 1)
            assert await g.ack(arm, 0) == mavlink.MAV_RESULT_ACCEPTED
            g.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5)
            assert await g.ack(mavlink.MAV_CMD_NAV_TAKEOFF, 0) == mavlink.MAV_RESULT_ACCEPTED
            await wait_for(lambda: model.position[2] > 1.2, timeout_s=10)
            # 1 m north, 0.5 m east, 1.5 m up in NED
            g.link.send(g.link.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1101_1111_1000, 1.0, 0.5, -1.5,
                0, 0, 0, 0, 0, 0, 0, 0))
            await wait_for(lambda: abs(model.position[0] - 0.5) < 0.15 and abs(model.position[1] - 1.0) < 0.15,
                           timeout_s=10)
            g.command(cmd, 1, 9)  # LAND
            assert await g.ack(cmd, 1) == mavlink.MAV_RESULT_ACCEPTED
            await wait_for(lambda: model.on_ground and not model.armed, timeout_s=10)
            await wait_for(lambda: not g.of("HEARTBEAT")[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        finally:
            await ac.stop()


async def test_real_full_model_starts_armed_hovering_in_poshold() -> None:
    from groundstation.sim.dynamics import FullModel

    async with Gcs() as g:
        ac = await _pair(FullModel(), g)
        try:
            hb = g.of("HEARTBEAT")[-1]
            assert hb.custom_mode == 16 and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.system_status == mavlink.MAV_STATE_ACTIVE
            g.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20000)
            await wait_for(lambda: g.of("LOCAL_POSITION_NED"))
            assert g.of("LOCAL_POSITION_NED")[-1].z == pytest.approx(-2.0, abs=0.1)  # 2 m up
        finally:
            await ac.stop()


async def test_parameters_mission_home_and_timesync_for_full_gcs_clients() -> None:
    async with Gcs() as g:
        ac = await _pair(StandInModel(), g)
        try:
            mav = g.link.mav
            g.link.send(mav.param_request_list_encode(1, 1))
            await wait_for(lambda: len(g.of("PARAM_VALUE")) == len(ac.params))
            pv = g.of("PARAM_VALUE")
            assert {p.param_count for p in pv} == {len(ac.params)}
            assert sorted(p.param_index for p in pv) == list(range(len(ac.params)))
            g.link.send(mav.param_set_encode(1, 1, b"RTL_ALT", 300.0, mavlink.MAV_PARAM_TYPE_REAL32))
            await wait_for(lambda: any(p.param_id == "RTL_ALT" and p.param_value == 300.0
                                       for p in g.of("PARAM_VALUE")))
            assert ac.params["RTL_ALT"] == 300.0
            g.link.send(mav.param_set_encode(1, 1, b"RTL_ALT", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32))
            g.link.send(mav.param_request_read_encode(1, 1, b"SYSID_THISMAV", -1))
            await wait_for(lambda: sum(p.param_id == "SYSID_THISMAV" for p in g.of("PARAM_VALUE")) == 2)
            assert ac.params["RTL_ALT"] == 300.0  # the NaN was refused
            g.link.send(mav.mission_request_list_encode(1, 1))
            await wait_for(lambda: g.of("MISSION_COUNT"))
            assert g.of("MISSION_COUNT")[0].count == 0
            g.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
            await wait_for(lambda: g.of("HOME_POSITION"))
            assert g.of("HOME_POSITION")[0].latitude == round(HOME_LAT_DEG * 1e7)
            g.link.send(mav.timesync_encode(0, 12345))
            await wait_for(lambda: g.of("TIMESYNC"))
            assert g.of("TIMESYNC")[0].ts1 == 12345 and g.of("TIMESYNC")[0].tc1 > 0
        finally:
            await ac.stop()
