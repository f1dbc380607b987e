"""groundstation/vehicle.py and groundstation/api/vehicle.py, over real loopback UDP.

The vehicle is either the real simulated aircraft (`sim.aircraft.AircraftEndpoint`) or a
scripted autopilot peer (for dropped acks, silence, other components' heartbeats).
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import sys
import textwrap
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import httpx
import numpy as np
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import (
    ArmCommand,
    Attitude,
    GotoCommand,
    LocalPosition,
    SetModeCommand,
    VisionPoseCommand,
)
from groundstation.devices.mavlink.link import MavlinkLink, mavlink
from groundstation.devices.mavlink.transport import pin_state
from groundstation.sim.aircraft import AircraftEndpoint
from groundstation.vehicle.service import DEFAULT_STREAM_RATES

FAST = {"link_timeout_s": 0.5, "ack_timeout_s": 0.25, "mode_confirm_s": 1.0}


class StandInModel:
    """The `FullModel` contract's members (docs/architecture.md), with trivial kinematics."""

    def __init__(self) -> None:
        self.t = 0.0
        self.position = np.array([0.0, 0.0, 2.0])
        self.velocity = np.zeros(3)
        self.attitude = np.zeros(3)
        self.rates = np.zeros(3)
        self.armed, self.on_ground, self.control = True, False, "position"
        self.position_setpoint = self.position.copy()
        self.yaw_setpoint = 0.0

    def step(self, dt: float) -> None:
        self.t += dt
        if self.control == "position":
            self.position = self.position + (self.position_setpoint - self.position) * min(1.0, 2 * dt)

    def battery_fraction(self) -> float:
        return 0.8


async def wait_for(pred: Callable[[], Any], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


def config(mavlink_out: list[str] | None = None, token: str | None = None, **mav: Any) -> Config:
    cfg = Config(mavlink="udpin:127.0.0.1:0", http="127.0.0.1:0", mavlink_out=mavlink_out or [],
                 sections={"mavlink": {**FAST, **mav}, "links": {"grace_s": 0}})
    cfg.token = token
    return cfg


async def start_gs(cfg: Config) -> tuple[GroundStation, Any, int]:
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 3)
    return gs, svc, svc.link.local_address[1]


@pytest.fixture
async def station() -> AsyncIterator[tuple[GroundStation, Any, int]]:
    gs, svc, port = await start_gs(config())
    yield gs, svc, port
    await gs.stop()


class Peer:
    """A scripted MAVLink peer (autopilot, companion, another GCS) sending to the ground station.

    Args:
        port: the ground station's MAVLink port.
        sysid, compid: the peer's ids.
        ack: decides the answer to a COMMAND_LONG: a MAV_RESULT, or None to drop it.
    """

    def __init__(self, port: int, sysid: int = 1, compid: int = 1,
                 ack: Callable[[Any], int | None] | None = None) -> None:
        self.msgs: list[Any] = []
        self.ack = ack
        self.link = MavlinkLink(f"udpout:127.0.0.1:{port}", on_message=self._on, source_system=sysid,
                                source_component=compid)
        self.beating = True
        self._task: asyncio.Task[None] | None = None
        self.hb = (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 16, 3)

    def _on(self, m: Any) -> None:
        self.msgs.append(m)
        if m.get_type() == "COMMAND_LONG" and self.ack is not None:
            result = self.ack(m)
            if result is not None:
                self.link.send(self.link.mav.command_ack_encode(m.command, result))

    def commands(self, cmd: int) -> list[Any]:
        return [m for m in self.msgs if m.get_type() == "COMMAND_LONG" and m.command == cmd]

    async def start(self, beat_hz: float = 20.0) -> Peer:
        await self.link.start()

        async def beat() -> None:
            while True:
                if self.beating:
                    self.link.send(self.link.mav.heartbeat_encode(*self.hb))
                await asyncio.sleep(1.0 / beat_hz)

        self._task = asyncio.get_running_loop().create_task(beat())
        return self

    async def stop(self) -> None:
        if self._task:
            self._task.cancel()
        await self.link.stop()


async def aircraft_for(port: int, model: Any | None = None) -> AircraftEndpoint:
    ac = AircraftEndpoint(model or StandInModel(), url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05  # quick mode confirmations keep the test short
    await ac.start()
    return ac


async def test_telemetry_converted_to_enu_flu_on_the_bus(station: Any) -> None:
    gs, svc, port = station
    ap = await Peer(port).start()
    try:
        await wait_for(lambda: svc.connected)
        ap.link.send(ap.link.mav.attitude_encode(0, 0.1, 0.2, math.pi / 2, 0.01, 0.02, 0.03))
        ap.link.send(ap.link.mav.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.5, -0.5, 0.25))
        ap.link.send(ap.link.mav.global_position_int_encode(0, 557855000, 125211000, 13000, 3000, 0, 0, 0, 0))
        ap.link.send(ap.link.mav.sys_status_encode(0, 0, 0, 0, 24500, 1230, 87, 0, 0, 0, 0, 0, 0))
        await wait_for(lambda: gs.bus.latest("vehicle/attitude") and gs.bus.latest("vehicle/local_position")
                       and gs.bus.latest("vehicle/global_position") and gs.bus.latest("vehicle/battery"))
    finally:
        await ap.stop()
    att: Attitude = gs.bus.latest("vehicle/attitude")
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.1, -0.2, 0.0), abs=1e-6)
    assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx((0.01, -0.02, -0.03), abs=1e-6)
    lp: LocalPosition = gs.bus.latest("vehicle/local_position")
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx((2.0, 1.0, 3.0, -0.5, 0.5, -0.25))
    gp = gs.bus.latest("vehicle/global_position")
    assert (gp.lat_deg, gp.lon_deg, gp.alt_m, gp.relative_alt_m) == pytest.approx((55.7855, 12.5211, 13.0, 3.0))
    bat = gs.bus.latest("vehicle/battery")
    assert (bat.voltage_v, bat.current_a, bat.remaining_pct) == pytest.approx((24.5, 12.3, 87.0))
    raw = gs.bus.latest("mavlink/raw")
    assert raw.data[0] == 0xFD and raw.direction == "in"


# ------------------------------------------------------------------ finding the vehicle


async def test_only_the_autopilot_heartbeat_is_taken_for_the_vehicle(station: Any) -> None:
    gs, svc, port = station
    companion = Peer(port, sysid=1, compid=191)
    companion.hb = (mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4)
    other_gcs = Peer(port, sysid=254, compid=190)
    other_gcs.hb = (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    gimbal = Peer(port, sysid=1, compid=154)
    gimbal.hb = (mavlink.MAV_TYPE_GIMBAL, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    peers = [await p.start() for p in (companion, other_gcs, gimbal)]
    try:
        # none of them proves itself the vehicle: the pinned link refuses them all at the socket
        await wait_for(lambda: sum(svc.link.transport.refused.values()) >= 9)
        companion.link.send(companion.link.mav.attitude_encode(0, 1.0, 1.0, 1.0, 0, 0, 0))
        await wait_for(lambda: sum(svc.link.transport.refused.values()) >= 10)
        # the companion's ATTITUDE before any vehicle: "unproven"; the three heartbeats: not a vehicle
        await wait_for(lambda: svc.link.transport.refused.get("unproven") == 1)
        assert set(svc.link.transport.refused) == {"not_a_vehicle", "unproven"}
        assert svc.link.stats.by_type == {}
        assert svc.target is None and not svc.connected
        assert gs.bus.latest("vehicle/heartbeat") is None
        assert gs.bus.latest("vehicle/attitude") is None  # a companion's telemetry is not the vehicle's
        assert (await gs.bus.request("cmd/vehicle/mode", SetModeCommand("LOITER"))).status == "unavailable"
        ap = await Peer(port, sysid=1, compid=1).start()
        peers.append(ap)
        await wait_for(lambda: svc.connected)
        assert svc.target == (1, 1)
        hb = gs.bus.latest("vehicle/heartbeat")
        assert (hb.sysid, hb.compid, hb.mode, hb.armed) == (1, 1, "POSHOLD", False)
        with gs.bus.subscribe("vehicle/heartbeat") as sub:
            await wait_for(lambda: len(sub._items) >= 5)  # while the other three keep beating
            published = [m for _, m in sub.drain()]
        assert {(m.sysid, m.compid) for m in published} == {(1, 1)}
        assert svc.target == (1, 1)
    finally:
        for p in peers:
            await p.stop()


async def test_link_lost_after_timeout_and_recovers_with_fresh_stream_requests(station: Any) -> None:
    gs, svc, port = station
    ap = await Peer(port, ack=lambda m: mavlink.MAV_RESULT_ACCEPTED).start()
    try:
        await wait_for(lambda: gs.bus.latest("link/mavlink") and gs.bus.latest("link/mavlink").up)
        await wait_for(lambda: len(ap.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)) == len(DEFAULT_STREAM_RATES))
        asked = {int(c.param1): c.param2 for c in ap.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)}
        assert asked[mavlink.MAVLINK_MSG_ID_ATTITUDE] == pytest.approx(20000)  # 50 Hz
        assert asked[mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED] == pytest.approx(50000)  # 20 Hz
        assert asked[mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == pytest.approx(200000)  # 5 Hz
        assert asked[mavlink.MAVLINK_MSG_ID_SYS_STATUS] == pytest.approx(500000)  # 2 Hz
        assert any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_GCS
                   and m.get_srcSystem() == 254 and m.get_srcComponent() == 190 for m in ap.msgs)
        ap.beating = False
        t0 = time.monotonic()
        await wait_for(lambda: not gs.bus.latest("link/mavlink").up)
        assert 0.4 <= time.monotonic() - t0 <= 2.5  # 0.5 s timeout, 10 Hz checks, a busy machine
        await wait_for(lambda: gs.alarms.is_active("mavlink.lost"))
        alarm = next(a for a in gs.alarms.listed() if a.id == "mavlink.lost")
        assert alarm.severity == "critical" and "mavlink link down" in alarm.text
        assert (await gs.bus.request("cmd/vehicle/arm", ArmCommand(True))).status == "unavailable"
        ap.beating = True
        await wait_for(lambda: gs.bus.latest("link/mavlink").up)
        await wait_for(lambda: not gs.alarms.is_active("mavlink.lost"))
        assert svc.connections == 2
        await wait_for(lambda: len(ap.commands(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)) == 2 * len(DEFAULT_STREAM_RATES))
    finally:
        await ap.stop()


async def test_garbage_and_bad_crc_are_counted_not_fatal(station: Any) -> None:
    gs, svc, port = station
    ap = await Peer(port).start()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await wait_for(lambda: svc.connected)
        good = ap.link.mav.attitude_encode(0, 0.5, 0, 0, 0, 0, 0).pack(ap.link.mav)
        bad = bytearray(good)
        bad[-2] ^= 0xFF
        for d in (b"\x00garbage" * 20, bytes(bad), b"\xfd\xff\x00\x00", good):
            ap.link.send_bytes(d)  # from the vehicle's own address: decoded, and counted
            s.sendto(d, ("127.0.0.1", port))  # from a stranger: refused at the socket, counted
        await wait_for(lambda: gs.bus.latest("vehicle/attitude") is not None)
        assert svc.link.stats.bad_data >= 3
        # the stranger's garbage is counted as such; its one valid frame is a foreign source
        await wait_for(lambda: sum(svc.link.transport.refused.values()) == 4)
        assert svc.link.transport.refused == {"bad_frame": 3, "foreign_source": 1}
        assert svc.link.transport.alarming == 1
        await wait_for(lambda: gs.bus.latest("link/mavlink").rejected >= 3)
        assert gs.bus.latest("link/mavlink").up
        assert gs.bus.latest("vehicle/attitude").roll == pytest.approx(0.5)
    finally:
        s.close()
        await ap.stop()


# ------------------------------------------------------------------ commands against the simulated aircraft


async def test_commands_acked_and_refused_through_the_simulated_aircraft(station: Any) -> None:
    gs, svc, port = station
    model = StandInModel()
    ac = await aircraft_for(port, model)
    req = gs.bus.request
    try:
        await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES))  # its rate requests done
        r = await req("cmd/vehicle/goto", GotoCommand(1.0, 2.0, 3.0))
        assert (r.status, r.ok) == ("refused", False) and "GUIDED" in r.detail and "POSHOLD" in r.detail
        n_cmds = ac.stats["commands"]
        r = await req("cmd/vehicle/mode", SetModeCommand("WARP"))
        assert r.status == "invalid" and ac.stats["commands"] == n_cmds  # nothing sent
        r = await req("cmd/vehicle/mode", SetModeCommand("GUIDED"))
        assert r.ok and r.status == "accepted"
        assert gs.bus.latest("vehicle/heartbeat").mode == "GUIDED" and ac.mode == "GUIDED"
        r = await req("cmd/vehicle/goto", GotoCommand(1.0, 2.0, 3.0, yaw=0.0))
        assert r.ok
        await wait_for(lambda: ac.stats["set_position_target"] == 1)
        assert list(model.position_setpoint) == pytest.approx([1.0, 2.0, 3.0])  # ENU out, ENU in
        assert model.yaw_setpoint == pytest.approx(0.0, abs=1e-6)  # float32 on the wire
        r = await req("cmd/vehicle/arm", ArmCommand(True))  # already armed: ArduPilot accepts
        assert r.ok
        r = await req("cmd/vehicle/arm", ArmCommand(False))  # flying: refused
        assert r.status == "refused" and "MAV_RESULT_FAILED" in r.detail
        await wait_for(lambda: any("flying" in a.text for a in gs.alarms.listed()))
        alarm = next(a for a in gs.alarms.listed() if "flying" in a.text)
        assert alarm.severity == "critical" and alarm.source == "autopilot"
        assert gs.bus.latest("vehicle/statustext").text == "Disarm: vehicle is flying"
        r = await req("cmd/vehicle/vision", VisionPoseCommand(time.time(), (1.0, 2.0, 3.0), (1.0, 0, 0, 0), 123))
        assert r.ok
        await wait_for(lambda: ac.position_source == "vision")
        await wait_for(lambda: any("external nav" in a.text for a in gs.alarms.listed()))
        r = await req("cmd/vehicle/arm", ArmCommand(False, force=True))
        assert r.ok and r.data["confirmed"] is True and not model.armed
        assert not gs.bus.latest("vehicle/heartbeat").armed
    finally:
        await ac.stop()


async def test_vision_pose_is_sent_in_ned(station: Any) -> None:
    gs, svc, port = station
    ap = await Peer(port).start()
    try:
        await wait_for(lambda: svc.connected)
        # ENU (1, 2, 3), facing north (ENU yaw +90 deg) -> NED (2, 1, -3), yaw 0
        q = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))
        assert (await gs.bus.request("cmd/vehicle/vision", VisionPoseCommand(0.0, (1.0, 2.0, 3.0), q, 42))).ok
        await wait_for(lambda: any(m.get_type() == "VISION_POSITION_ESTIMATE" for m in ap.msgs))
        v = next(m for m in ap.msgs if m.get_type() == "VISION_POSITION_ESTIMATE")
        assert (v.usec, v.x, v.y, v.z) == (42, pytest.approx(2.0), pytest.approx(1.0), pytest.approx(-3.0))
        assert (v.roll, v.pitch, v.yaw) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        bad = VisionPoseCommand(0.0, (math.nan, 0.0, 0.0), (1.0, 0, 0, 0), 1)
        assert (await gs.bus.request("cmd/vehicle/vision", bad)).status == "invalid"
    finally:
        await ap.stop()


async def test_a_dropped_ack_is_retried_with_the_confirmation_incremented(station: Any) -> None:
    gs, svc, port = station
    # Drop the first attempt's ack, accept the retry.
    ap = await Peer(port, ack=lambda m: None if m.confirmation == 0 or m.command != 400 else 0).start()
    try:
        await wait_for(lambda: svc.connected)
        r = await gs.bus.request("cmd/vehicle/arm", ArmCommand(True))
        assert r.ok and r.data["attempts"] == 2
        assert [c.confirmation for c in ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)] == [0, 1]
        # a vehicle that never answers: three tries, then a timeout
        ap.ack = lambda m: None
        t0 = time.monotonic()
        r = await gs.bus.request("cmd/vehicle/arm", ArmCommand(False))
        assert r.status == "timeout" and not r.ok
        assert 0.7 <= time.monotonic() - t0 <= 3.0  # 3 x 0.25 s
        assert [c.confirmation for c in ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)][2:] == [0, 1, 2]
    finally:
        await ap.stop()


async def test_set_mode_falls_back_to_set_mode_message(station: Any) -> None:
    gs, svc, port = station
    ap = Peer(port, ack=lambda m: mavlink.MAV_RESULT_UNSUPPORTED)

    def on(m: Any, orig: Any = ap._on) -> None:
        orig(m)
        if m.get_type() == "SET_MODE":  # an old autopilot: only the SET_MODE message works
            ap.hb = (ap.hb[0], ap.hb[1], ap.hb[2], m.custom_mode, ap.hb[4])

    ap.link.on_message = on
    await ap.start()
    try:
        await wait_for(lambda: svc.connected)
        r = await gs.bus.request("cmd/vehicle/mode", SetModeCommand("loiter"))
        assert r.ok, r
        assert gs.bus.latest("vehicle/heartbeat").mode == "LOITER"
        assert any(m.get_type() == "SET_MODE" and m.custom_mode == 5 for m in ap.msgs)
    finally:
        await ap.stop()


# ------------------------------------------------------------------ --mavlink-out forwarding


@pytest.mark.parametrize("mode", ["process", "inline"])
async def test_forwarding_both_ways_and_output_rates_are_not_overridden(mode: str) -> None:
    qgc = MavlinkLink("udpin:127.0.0.1:0", source_system=255, source_component=190)
    qgc_msgs: list[Any] = []
    qgc_raw: list[bytes] = []
    qgc.on_message = qgc_msgs.append
    qgc.on_bytes = qgc_raw.append
    await qgc.start()
    qport = qgc.local_address[1]  # type: ignore[index]
    gs, svc, port = await start_gs(config(mavlink_out=[f"udpout:127.0.0.1:{qport}"], forwarder=mode))
    ac = await aircraft_for(port)
    try:
        assert svc.state()["forwarder"]["mode"] == mode
        assert (svc.forwarder is not None) == (mode == "process")
        await wait_for(lambda: svc.connected and any(m.get_type() == "HEARTBEAT" for m in qgc_msgs))
        hb = next(m for m in qgc_msgs if m.get_type() == "HEARTBEAT")
        assert hb.get_srcSystem() == 1 and hb.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
        # forwarded as received: the same bytes the aircraft sent, its own sequence numbers
        assert bytes(hb.get_msgbuf()) in qgc_raw
        assert not any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 254 for m in qgc_msgs)
        # the output's command reaches the vehicle and takes effect; its ack comes back
        qgc.send(qgc.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 5, 0, 0, 0, 0, 0))
        await wait_for(lambda: ac.mode == "LOITER")
        await wait_for(lambda: any(m.get_type() == "COMMAND_ACK" and m.command == 176 for m in qgc_msgs))
        await wait_for(lambda: gs.bus.latest("vehicle/heartbeat").mode == "LOITER")
        # the output asks for ATTITUDE at 10 Hz: it gets it, and we do not take it back
        await wait_for(lambda: svc.stream_results.get("BATTERY_STATUS") == "2 Hz")
        qgc.send(qgc.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             mavlink.MAVLINK_MSG_ID_ATTITUDE, 100000, 0, 0, 0, 0, 0))
        qgc.send(qgc.mav.request_data_stream_encode(1, 1, mavlink.MAV_DATA_STREAM_POSITION, 4, 1))
        await wait_for(lambda: ac.intervals["ATTITUDE"] == pytest.approx(0.1))
        await wait_for(lambda: ac.intervals["LOCAL_POSITION_NED"] == pytest.approx(0.25))
        # (with the forwarder process the aircraft may get the request before main sees its copy)
        await wait_for(lambda: {"ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"} <= svc.overridden)
        results = await svc.request_streams()  # what a reconnection does
        assert results["ATTITUDE"] == "left to an output"
        assert ac.intervals["ATTITUDE"] == pytest.approx(0.1)
        assert ac.intervals["LOCAL_POSITION_NED"] == pytest.approx(0.25)
        assert ac.intervals["SYS_STATUS"] == pytest.approx(0.5)  # ours still applies where no one asked
    finally:
        await ac.stop()
        await gs.stop()
        await qgc.stop()


async def test_a_killed_forwarder_raises_an_alarm_and_is_started_again_on_the_same_ports() -> None:
    qgc = MavlinkLink("udpin:127.0.0.1:0", source_system=255, source_component=190)
    got: list[Any] = []
    qgc.on_message = got.append
    await qgc.start()
    gs, svc, port = await start_gs(config(mavlink_out=[f"udpout:127.0.0.1:{qgc.local_address[1]}"]))  # type: ignore[index]
    ac = await aircraft_for(port)
    try:
        await wait_for(lambda: any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in got))
        first = svc.forwarder
        assert first is not None and first.pid is not None and first.pid != os.getpid()
        os.kill(first.pid, signal.SIGKILL)
        await wait_for(lambda: gs.alarms.is_active("mavlink.forwarder_down"), timeout_s=5)
        alarm = next(a for a in gs.alarms.listed() if a.id == "mavlink.forwarder_down")
        assert alarm.severity == "critical" and "exited" in alarm.text
        # the supervisor starts the link again: a new process, on the port the aircraft sends to
        await wait_for(lambda: svc.forwarder is not None and svc.forwarder is not first
                       and svc.forwarder_starts == 2, timeout_s=10)
        assert svc.link.local_address[1] == port  # type: ignore[index]
        assert not gs.alarms.is_active("mavlink.forwarder_down")
        got.clear()
        await wait_for(lambda: any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in got),
                       timeout_s=5)
        st = svc.state()["forwarder"]
        assert st["alive"] and st["pid"] == svc.forwarder.pid and st["starts"] == 2
        # and commands from the other GCS reach the aircraft through the new one
        qgc.send(qgc.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 17, 0, 0, 0, 0, 0))
        await wait_for(lambda: ac.mode == "BRAKE")
    finally:
        await ac.stop()
        await gs.stop()
        await qgc.stop()


async def test_the_forwarder_exits_when_the_ground_station_dies(tmp_path: Any) -> None:
    # a ground station in its own process, killed -9: its forwarder must not outlive it
    script = tmp_path / "gs.py"
    script.write_text(textwrap.dedent("""
        import asyncio, os, signal, sys
        from groundstation.vehicle.forwarder_link import ForwarderProcess
        async def main():
            f = ForwarderProcess("udpin:127.0.0.1:0", ["udpout:127.0.0.1:9"], "last", None, lambda i, b: None)
            await f.start()
            print(f.pid, f.vehicle.local_address[1], flush=True)
            await asyncio.sleep(0.2)
            os.kill(os.getpid(), signal.SIGKILL)
        asyncio.run(main())
    """))
    proc = await asyncio.create_subprocess_exec(sys.executable, str(script), stdout=asyncio.subprocess.PIPE)
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), 15)
    pid, vport = (int(x) for x in line.split())
    assert await asyncio.wait_for(proc.wait(), 10) == -signal.SIGKILL

    def gone() -> bool:  # exited (a zombie no one has reaped yet counts)
        try:
            with open(f"/proc/{pid}/stat") as f:
                return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
        except FileNotFoundError:
            return True

    await wait_for(gone, timeout_s=5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", vport))  # its port is free again


async def test_forwarding_to_a_tcp_output() -> None:
    gs, svc, port = await start_gs(config(mavlink_out=["tcpin:127.0.0.1:0"]))
    ac = await aircraft_for(port)
    got: list[Any] = []
    client = MavlinkLink(f"tcp:127.0.0.1:{svc.outputs[0].local_address[1]}", on_message=got.append,
                         source_system=253)
    await client.start()
    try:
        await wait_for(lambda: any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1 for m in got))
        client.send(client.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 17, 0, 0, 0, 0, 0))
        await wait_for(lambda: ac.mode == "BRAKE")
        assert client.stats.bad_data == 0  # whole frames over the stream
    finally:
        await client.stop()
        await ac.stop()
        await gs.stop()


# ------------------------------------------------------------------ HTTP API


async def test_api_status_codes() -> None:
    gs, svc, port = await start_gs(config())
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            r = await c.post("/api/vehicle/mode", json={"mode": "GUIDED"})
            assert r.status_code == 503 and r.json()["outcome"] == "unavailable"  # no vehicle yet
            for path, body in [("/api/vehicle/mode", {"mode": 5}), ("/api/vehicle/mode", {}),
                               ("/api/vehicle/goto", {"x": 1, "y": 2}),
                               ("/api/vehicle/goto", {"x": 1, "y": 2, "z": 1e6}),
                               ("/api/vehicle/goto", {"x": "a", "y": 2, "z": 3}),
                               ("/api/vehicle/arm", {"force": "maybe"})]:
                r = await c.post(path, json=body)
                assert r.status_code == 422, (path, body, r.text)
            r = await c.post("/api/vehicle/goto", content=b'{"x": NaN, "y": 0, "z": 1}',
                             headers={"content-type": "application/json"})
            assert r.status_code == 422
            model = StandInModel()
            ac = await aircraft_for(port, model)
            try:
                await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES))
                n = ac.stats["commands"]
                r = await c.post("/api/vehicle/mode", json={"mode": "TELEPORT"})
                assert r.status_code == 422 and ac.stats["commands"] == n
                r = await c.post("/api/vehicle/goto", json={"x": 1, "y": 2, "z": 3})
                assert r.status_code == 409 and "GUIDED" in r.json()["detail"]
                r = await c.post("/api/vehicle/mode", json={"mode": "GUIDED"})
                assert r.status_code == 200 and r.json()["mode"] == "GUIDED"
                r = await c.post("/api/vehicle/goto", json={"x": 1.5, "y": -2, "z": 2.5, "yaw": 1.0})
                assert r.status_code == 200
                await wait_for(lambda: ac.stats["set_position_target"] == 1)
                assert list(model.position_setpoint) == pytest.approx([1.5, -2.0, 2.5])
                r = await c.post("/api/vehicle/disarm")
                assert r.status_code == 409 and r.json()["result"] == "MAV_RESULT_FAILED"
                r = await c.post("/api/vehicle/arm")
                assert r.status_code == 200
                # the links' health is published by the link watch on its own tick: wait for it
                for _ in range(100):
                    state = (await c.get("/api/state")).json()
                    if state["links"]["mavlink"]["up"]:
                        break
                    await asyncio.sleep(0.05)
                assert state["vehicle"]["connected"] and state["vehicle"]["mode"] == "GUIDED", (state["links"]["mavlink"], state["vehicle"]["mode"])
                assert state["links"]["mavlink"]["up"] and state["mavlink"]["target"] == [1, 1], (state["links"]["mavlink"], state.get("mavlink"))
            finally:
                await ac.stop()
            # a vehicle that hears but never answers: 504. It comes back on a new port, which is
            # adopted only after the old one's silence for the link timeout (the reply target's pin)
            await wait_for(lambda: not svc.connected)
            ap = await Peer(port, ack=lambda m: None).start()
            try:
                await wait_for(lambda: svc.connected)
                assert pin_state(svc.link.transport)["peer"][1] == ap.link.local_address[1]  # type: ignore[index]
                r = await c.post("/api/vehicle/arm", json={"force": False})
                assert r.status_code == 504 and r.json()["outcome"] == "timeout"
            finally:
                await ap.stop()
    finally:
        await gs.stop()


async def test_api_needs_the_token_when_one_is_set() -> None:
    gs, svc, port = await start_gs(config(token="s3cret-token-0123456789"))
    ap = await Peer(port, ack=lambda m: 0).start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            await wait_for(lambda: svc.connected)
            n = len(ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM))
            r = await c.post("/api/vehicle/arm")
            assert r.status_code == 401
            r = await c.post("/api/vehicle/disarm", headers={"Authorization": "Bearer wrong"})
            assert r.status_code == 401
            assert len(ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) == n  # no effect
            r = await c.post("/api/vehicle/arm", headers={"Authorization": "Bearer s3cret-token-0123456789"})
            assert r.status_code in (200, 504)  # the peer acks; its heartbeat never shows armed
            assert len(ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) == n + 1
    finally:
        await ap.stop()
        await gs.stop()


@pytest.mark.parametrize("table, words", [
    ({"stream_rates": {"ATTITUDEZ": 50}}, "not a MAVLink message name"),
    ({"stream_rates": {"ATTITUDE": "fast"}}, "not a rate in Hz"),
    ({"sysid": 0}, "out of range"),
    ({"ack_timeout_s": 0}, "positive"),
    ({"reply": "everyone"}, "'last' or 'all'"),
    ({"retries": 0}, "at least 1"),
])
def test_bad_mavlink_settings_are_clear_config_errors(table: dict[str, Any], words: str) -> None:
    from groundstation.core.config import ConfigError
    from groundstation.vehicle.service import MavlinkSettings

    cfg = Config(sections={"mavlink": table})
    with pytest.raises(ConfigError, match=words):
        cfg.section("mavlink", MavlinkSettings)
    Config(sections={"mavlink": {"stream_rates": {"ATTITUDE": 100, "VFR_HUD": 0}}}).section(
        "mavlink", MavlinkSettings)  # a good table passes


async def test_an_unusable_connection_string_is_a_config_error() -> None:
    from groundstation.core.config import ConfigError

    gs = GroundStation(Config(mavlink="flight.tlog", http="127.0.0.1:0"), services=["groundstation.vehicle"])
    with pytest.raises(ConfigError, match="mavlink: 'flight.tlog' is not a MAVLink connection string"):
        await gs.start()
