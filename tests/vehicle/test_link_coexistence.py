"""The vehicle service beside other ground stations: its own system id, acks matched on system and
component, the alarm for a twin GCS, MAVLink 2 signing end to end with the simulated aircraft,
a serial autopilot unplugged and plugged back (a real pty), and MAVProxy's flag names."""

from __future__ import annotations

import argparse
import asyncio
import os
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config
from groundstation.core.messages import ArmCommand, SetModeCommand
from groundstation.devices.mavlink.link import MavlinkLink, mavlink, passphrase_to_key
from groundstation.devices.mavlink.transport import pin_state
from groundstation.sim.aircraft import AircraftEndpoint
from groundstation.vehicle.service import DEFAULT_STREAM_RATES, MavlinkSettings
from tests.devices.mavlink.test_signing_serial_modes import FakeSerialDevice
from tests.vehicle.test_vehicle import Peer, StandInModel, aircraft_for, config, start_gs, wait_for

PASSPHRASE = "vsl lab key"
# generous for a loaded 2-core machine: a stall must not look like a lost link or a lost ack
SLOW = {"link_timeout_s": 3.0, "ack_timeout_s": 1.0, "mode_confirm_s": 5.0}


@pytest.fixture
async def station() -> AsyncIterator[tuple[Any, Any, int]]:
    gs, svc, port = await start_gs(config(**SLOW))
    yield gs, svc, port
    await gs.stop()


def test_our_default_system_id_is_none_of_the_usual_gcs_ids() -> None:
    s = MavlinkSettings()
    # 255: QGroundControl, MAVProxy, Mission Planner, pymavlink; 245: MAVSDK's ground station
    assert s.sysid == 254 and s.sysid not in (255, 245) and s.compid == 190


async def test_acks_for_another_gcs_or_component_never_complete_our_command(station: Any) -> None:
    gs, svc, port = station
    seen: list[Any] = []

    def answer(m: Any) -> None:
        seen.append(m)
        link = ap.link
        for ts, tc, result in ((255, 190, mavlink.MAV_RESULT_DENIED),  # QGC's, MAVProxy's
                               (254, 191, mavlink.MAV_RESULT_DENIED),  # our system, another component
                               (254, 190, mavlink.MAV_RESULT_ACCEPTED)):  # ours
            link.send(link.mav.command_ack_encode(m.command, result, 0, 0, ts, tc))

    ap = Peer(port, ack=lambda m: None)

    def on_message(m: Any) -> None:
        ap.msgs.append(m)
        if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            answer(m)

    ap.link.on_message = on_message
    await ap.start()
    try:
        await wait_for(lambda: svc.connected)
        res = await svc.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert res.ok, res
        assert res.data["result"] == "MAV_RESULT_ACCEPTED" and res.data["attempts"] == 1
        assert seen[0].get_srcSystem() == 254 and seen[0].get_srcComponent() == 190
    finally:
        await ap.stop()


async def test_another_gcs_with_our_system_id_raises_an_alarm() -> None:
    qgc = MavlinkLink("udpin:127.0.0.1:0", source_system=254, source_component=190)  # a twin on an output
    await qgc.start()
    gs, svc, port = await start_gs(config(mavlink_out=[f"udpout:127.0.0.1:{qgc.local_address[1]}"], **SLOW))  # type: ignore[index]
    ac = await aircraft_for(port)
    other = Peer(port, sysid=255, compid=190)  # a GCS with its own id: no alarm
    other.hb = (mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    twin = Peer(port, sysid=254, compid=191)  # a GCS with our id on the vehicle link
    twin.hb = other.hb
    try:
        await wait_for(lambda: svc.connected)
        # GCSs at other addresses on the vehicle link: refused at the pinned socket, counted
        await other.start()
        await wait_for(lambda: (pin_state(svc.link.transport) or {}).get("refused", {}).get("foreign_source", 0) > 3)
        assert not gs.alarms.is_active("mavlink.sysid_conflict")
        await twin.start()
        await wait_for(lambda: (pin_state(svc.link.transport) or {}).get("refused", {}).get("foreign_source", 0) > 8)
        assert not gs.alarms.is_active("mavlink.sysid_conflict")  # never decoded
        await twin.stop()
        # the output side: QGC's heartbeat reaches us before it is forwarded to the vehicle
        # (MAV_STATE_STANDBY: not byte for byte one of our own heartbeats, which would be an echo)
        qgc.send(qgc.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 3))
        await wait_for(lambda: any(c["where"] == svc.outputs[0].url for c in svc.state()["sysid_conflicts"]))
        # the vehicle still answers us, and our own commands still complete
        res = await svc.set_mode(SetModeCommand(mode="BRAKE"))
        assert res.ok, res
    finally:
        await other.stop()
        await ac.stop()
        await gs.stop()
        await qgc.stop()


async def test_signed_link_to_the_simulated_aircraft_drops_injected_unsigned_messages(tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text(PASSPHRASE + "\n")  # a passphrase, as MAVProxy's `signing setup` takes
    gs, svc, port = await start_gs(config(signing_key_file=str(key_file), **SLOW))
    model = StandInModel()
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True,
                          signing_key=passphrase_to_key(PASSPHRASE))
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    intruder = Peer(port)  # unsigned, pretending to be the autopilot (sysid 1, compid 1)
    intruder.hb = (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 9, 3)  # LAND
    try:
        await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES), timeout_s=20)
        assert all(v.endswith("Hz") for v in svc.stream_results.values()), svc.stream_results
        await intruder.start()  # from another address: refused at the pinned socket
        await wait_for(lambda: (pin_state(svc.link.transport) or {}).get("refused", {}).get("foreign_source", 0) >= 5)
        for _ in range(5):  # unsigned from the vehicle's own address: dropped by the signing check
            ac.link.send_bytes(ac.link.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 9, 3).pack(
                    mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
        await wait_for(lambda: svc.link.stats.unsigned_dropped >= 5)
        res = await svc.set_mode(SetModeCommand(mode="GUIDED"))  # signed commands accepted
        assert res.ok, res
        res = await svc.arm(ArmCommand(arm=True))
        assert res.ok, res
        n_commands = ac.stats["commands"]
        assert ac.link.stats.unsigned_dropped == 0 and ac.link.stats.rx_messages > 0
        # the injected heartbeats never reached the vehicle state
        assert gs.bus.latest("vehicle/heartbeat").mode == "GUIDED"
        # a peer without the key, sending straight to the aircraft, cannot command it
        rogue = MavlinkLink(f"udpout:127.0.0.1:{ac.local_address[1]}")  # type: ignore[index]
        await rogue.start()
        rogue.send(rogue.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0))
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            state = (await c.get("/api/state")).json()
        signing = state["mavlink"]["signing"]
        assert signing["enabled"] is True and signing["unsigned_dropped"] >= 5
        await wait_for(lambda: ac.link.stats.unsigned_dropped >= 1)
        await rogue.stop()
        assert ac.mode == "GUIDED" and ac.stats["commands"] == n_commands
    finally:
        await intruder.stop()
        await ac.stop()
        await gs.stop()


async def test_a_bad_signing_key_file_is_a_config_error(tmp_path: Path) -> None:
    from groundstation.app import GroundStation
    from groundstation.core.config import ConfigError

    with pytest.raises(ConfigError, match="signing_key_file"):
        gs = GroundStation(config(signing_key_file=str(tmp_path / "nope.key")),
                           services=["groundstation.vehicle"])
        await gs.start()


async def test_a_serial_autopilot_unplugged_raises_an_alarm_until_it_is_back(tmp_path: Path) -> None:
    dev = FakeSerialDevice(tmp_path / "ttyACM0")
    dev.plug()
    cfg = config(link_timeout_s=1.0)
    cfg.mavlink = f"{dev.path},115200"
    from groundstation.app import GroundStation

    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    stop = asyncio.Event()

    async def autopilot() -> None:  # heartbeats into the pty while it is plugged in
        while not stop.is_set():
            if dev.master is not None:
                try:
                    os.write(dev.master, ap.heartbeat_encode(2, 3, 81, 5, 3).pack(ap))
                    # drain what the ground station writes, or the pty fills up
                    os.set_blocking(dev.master, False)
                    try:
                        os.read(dev.master, 4096)
                    except BlockingIOError:
                        pass
                except OSError:
                    pass
            await asyncio.sleep(0.05)

    task = asyncio.get_running_loop().create_task(autopilot())
    try:
        await asyncio.wait_for(svc.ready.wait(), 5)
        svc.link.transport.max_backoff_s = 0.2
        await wait_for(lambda: svc.connected, timeout_s=10)
        assert svc.connections == 1
        dev.unplug()
        await wait_for(lambda: gs.alarms.is_active("mavlink.serial"), timeout_s=10)
        alarm = next(a for a in gs.alarms.listed() if a.id == "mavlink.serial")
        assert alarm.severity == "critical" and "reopening" in alarm.text
        await wait_for(lambda: not svc.connected, timeout_s=10)  # and the vehicle is lost
        assert gs.alarms.is_active("mavlink.serial")  # still up while it is gone
        assert svc.state()["transport"]["connected"] is False
        dev.plug()
        await wait_for(lambda: not gs.alarms.is_active("mavlink.serial"), timeout_s=10)
        await wait_for(lambda: svc.connected and svc.connections == 2, timeout_s=10)
        assert svc.state()["transport"]["connects"] == 2
    finally:
        stop.set()
        await task
        await gs.stop()
        if dev.master is not None:
            dev.unplug()


def test_mavproxy_flag_names_are_aliases(tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    add_config_flag(p)
    names = ["mavlink", "mavlink_out", "http"]
    add_endpoint_flags(p, names)
    key = tmp_path / "k"
    key.write_text("x")
    args = p.parse_args(["--master", "udp:0.0.0.0:14550", "--out", "udp:127.0.0.1:14551",
                         "--mavlink-out", "tcpin:127.0.0.1:5760", "--mavlink-signing-key", str(key)])
    cfg = load_config(args, names, {})
    assert cfg.mavlink == "udp:0.0.0.0:14550"
    assert cfg.mavlink_out == ["udp:127.0.0.1:14551", "tcpin:127.0.0.1:5760"]
    assert cfg.sections["mavlink"]["signing_key_file"] == str(key)
    args = p.parse_args(["--mavlink", "udpin:0.0.0.0:14550"])
    assert load_config(args, names, {}).mavlink == "udpin:0.0.0.0:14550"
