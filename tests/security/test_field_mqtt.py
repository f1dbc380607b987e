"""MQTT field attacks (issue 21) against a real mosquitto: retained and old VSL commands, future
mocap poses, oversized strings. Each attack checks that nothing changed and has a positive
control through the ground station's own path.
"""

from __future__ import annotations

import os
import pwd
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.devices.mqtt import make_client
from groundstation.devices.vsl import payloads
from groundstation.devices.vsl.node import VslNode
from groundstation.sim.vsl_hardware import VslHardware
from tests.brokers import BrokerHandle, MosquittoHandle
from tests.devices.vsl.test_vsl_node import FAST, wait_for
from tests.support import waiting
from tests.support.procs import GsProcess, Ports, Process
from tests.vsl.test_stiffness import SERVICES, gs_config


async def publish(url: str, topic: str, payload: bytes, retain: bool = False) -> None:
    """A stranger's anonymous client on the shared broker."""
    async with make_client(url, identifier=f"stranger-{uuid.uuid4().hex[:8]}") as c:
        await c.publish(topic, payload, qos=1, retain=retain)


# ------------------------------------------------------------------ the wire format (unit)


def test_commands_carry_t_and_the_old_format_still_decodes() -> None:
    now = time.time()
    (sigma, cmd_id), sent = payloads.decode_command_sent(payloads.encode_command(mode="rigid", cmd_id="a", t=now))
    assert (sigma, cmd_id) == (1.0, "a") and sent == pytest.approx(now, abs=1e-3)
    # a ground station from before `t`: same command, no time
    assert payloads.decode_command_sent(b'{"sigma": 0.25, "id": "old"}') == ((0.25, "old"), None)
    for bad in (b'{"sigma": 0.5, "t": "now"}', b'{"sigma": 0.5, "t": true}', b'{"sigma": 0.5, "t": 1e999}'):
        with pytest.raises(payloads.CommandError):
            payloads.decode_command_sent(bad)


# ------------------------------------------------------------------ retained and old commands


@pytest.mark.mosquitto
async def test_a_retained_or_old_command_never_moves_the_link_but_the_ground_stations_does(
        mosquitto_broker: BrokerHandle) -> None:
    vehicle = f"r{uuid.uuid4().hex[:8]}"
    topic = f"vsl/{vehicle}/cmd"
    url = mosquitto_broker.url
    # the stranger leaves a retained "rigid" before the node is there
    await publish(url, topic, payloads.encode_command(mode="rigid", cmd_id="evil", t=time.time()), retain=True)
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    node = VslNode(f"socket://127.0.0.1:{port}", url, vehicle, **FAST)
    gs: GroundStation | None = None
    try:
        await node.start()
        await wait_for(lambda: node.readback.is_set() and node.mqtt_up, 10, "node up")
        await wait_for(lambda: node.commands_ignored.get("retained") == 1, 10, "the retained command ignored")
        target0 = hw.target
        # an old one (replayed, or a delayed queue) and one dated ahead: ignored too
        await publish(url, topic, payloads.encode_command(mode="rigid", cmd_id="old", t=time.time() - 60))
        await publish(url, topic, payloads.encode_command(mode="rigid", cmd_id="ahead", t=time.time() + 60))
        await wait_for(lambda: node.commands_ignored.get("old") == 1 and node.commands_ignored.get("future") == 1,
                       10, lambda: f"old/future ignored: {node.commands_ignored}")
        assert hw.target == target0 and node.sigma_target != 1.0 and node.last_cmd_id is None
        assert node.commands_ok == 0 and node.tgt_sent == 0
        state = node.state()
        assert state is not None and state["commands_ignored"] == {"retained": 1, "old": 1, "future": 1}

        # positive control: the ground station's own command (it carries `t`) moves it
        cfg = gs_config(url)
        cfg.vehicle = vehicle
        gs = GroundStation(cfg, services=SERVICES)
        await gs.start()
        await wait_for(lambda: gs is not None and gs.links.monitors["vsl"].up(), 10, "vsl link up")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            r = await c.post("/api/vsl/stiffness", json={"mode": "rigid", "id": "mine"})
        assert r.status_code == 202, r.text
        await wait_for(lambda: hw.target == node.opt.counts_for_sigma(1.0) and node.last_cmd_id == "mine", 10,
                       "the hardware target")
        assert node.commands_ok == 1
    finally:
        if gs is not None:
            await gs.stop()
        await node.stop()
        hw.close()
        await publish(url, topic, b"", retain=True)  # clear the retained message


# ------------------------------------------------------------------ mocap poses from the future


@pytest.mark.mosquitto
async def test_one_future_pose_neither_locks_out_the_real_one_nor_feeds_the_ekf(
        mosquitto_broker: BrokerHandle) -> None:
    import asyncio

    from groundstation.core.config import Config
    from groundstation.core.messages import MavlinkRaw
    from groundstation.devices.mavlink.link import mavlink
    from groundstation.devices.mocap.codec import encode_pose
    from groundstation.sim.aircraft import AircraftEndpoint
    from tests.vehicle.test_vehicle import StandInModel

    vehicle = f"m{uuid.uuid4().hex[:8]}"
    url = mosquitto_broker.url
    cfg = Config(http="127.0.0.1:0", mavlink="udpin:127.0.0.1:0", mqtt=url, vehicle=vehicle,
                 mocap_to_autopilot=True,
                 sections={"links": {"grace_s": 0}, "mocap": {"grace_s": 0, "dropout_debounce_s": 0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle", "groundstation.mqtt", "groundstation.mocap"])
    await gs.start()
    svc = gs.services["vehicle"]
    mocap = gs.services["mocap"]
    await asyncio.wait_for(svc.ready.wait(), 5)
    aircraft = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{svc.link.local_address[1]}",
                                step_model=True)
    await aircraft.start()
    real = (1.0, 2.0, 3.0)
    forged = (9.0, 9.0, 9.0)
    stop = asyncio.Event()

    async def optitrack() -> None:  # the real motion capture, 50 Hz
        async with make_client(url, identifier=f"mocap-{uuid.uuid4().hex[:8]}") as c:
            while not stop.is_set():
                await c.publish(f"mocap/{vehicle}/uav/pose", encode_pose(time.time(), real, (1.0, 0.0, 0.0, 0.0)))
                await asyncio.sleep(0.02)

    task = asyncio.get_running_loop().create_task(optitrack())
    sent_vision: list[tuple[float, float, float]] = []
    try:
        with gs.bus.subscribe("mavlink/raw") as sub:
            await wait_for(lambda: gs.bus.latest("vehicle/heartbeat") is not None, 10, "the aircraft")
            await wait_for(lambda: aircraft.position_source == "vision", 10, "vision fed to the autopilot")
            # the attack: one pose an hour ahead, at another place
            await publish(url, f"mocap/{vehicle}/uav/pose", encode_pose(time.time() + 3600, forged, (1.0, 0.0, 0.0, 0.0)))
            await wait_for(lambda: mocap.rejected.get("future") == 1, 10, lambda: f"refused: {mocap.rejected}")
            # positive control: the real poses keep coming in, and keep going to the autopilot
            rx = mocap.bodies["uav"].rx
            queued = mocap.vision.queued
            await wait_for(lambda: mocap.bodies["uav"].rx > rx + 25 and mocap.vision.queued > queued + 10, 10,
                           "real poses after the forged one")
            assert mocap.rejected.get("out of order", 0) == 0  # nobody was locked out
            assert tuple(gs.bus.latest("vehicle/pose").position) == real
            for _, m in sub.drain():
                if isinstance(m, MavlinkRaw) and m.direction == "out" and m.msg_type == "VISION_POSITION_ESTIMATE":
                    v = mavlink.MAVLink(None).decode(bytearray(m.data))
                    sent_vision.append((v.x, v.y, v.z))
        assert sent_vision, "no VISION_POSITION_ESTIMATE recorded"
        # ENU (1, 2, 3) is NED (2, 1, -3): only the real pose ever reached the EKF
        assert {tuple(round(x, 3) for x in v) for v in sent_vision} == {(2.0, 1.0, -3.0)}
    finally:
        stop.set()
        await asyncio.gather(task, return_exceptions=True)
        await aircraft.stop()
        await gs.stop()


# ------------------------------------------------------------------ bounded strings from the broker


def _state(**over: object) -> bytes:
    import json

    st: dict[str, object] = {"t": time.time(), "sigma_target": 0.0, "sigma": 0.25, "encoder": 100, "motor_target": 100,
          "load_n": 0.0, "moving": False, "fault": None, "last_cmd_id": None, "serial": True}
    st.update(over)
    return json.dumps(st).encode()


def test_state_strings_are_bounded() -> None:
    st, _ = payloads.decode_state(_state(fault="x" * 5_000))
    assert st.fault is not None and len(st.fault) == payloads.MAX_FAULT_CHARS and st.fault.endswith("...")
    with pytest.raises(ValueError, match="last_cmd_id"):
        payloads.decode_state(_state(last_cmd_id="y" * 129))
    with pytest.raises(ValueError, match="longer than"):
        payloads.decode_state(_state(pad="z" * payloads.MAX_STATE_BYTES))
    st, _ = payloads.decode_state(_state(fault="motor stalled", last_cmd_id="a" * 128))
    assert st.fault == "motor stalled" and st.last_cmd_id == "a" * 128


@pytest.mark.mosquitto
async def test_oversized_vsl_state_from_the_broker_is_refused_or_cut_and_counted(
        mosquitto_broker: BrokerHandle) -> None:
    vehicle = f"b{uuid.uuid4().hex[:8]}"
    url = mosquitto_broker.url
    cfg = gs_config(url)
    cfg.vehicle = vehicle
    gs = GroundStation(cfg, services=SERVICES)
    await gs.start()
    topic = f"vsl/{vehicle}/state"
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            async def snap() -> dict[str, object]:
                return (await c.get("/api/state")).json()  # type: ignore[no-any-return]

            await wait_for(lambda: gs.links.monitors["mqtt"].up(), 10, "broker up")
            await publish(url, topic, _state(sigma=0.5))  # positive control: a normal state shows
            await wait_for(lambda: (s := gs.bus.latest("vsl/state")) is not None and s.sigma == 0.5, 10, "state")
            # a 1 MB state, a 129-character id: refused, counted, the last good state stands
            await publish(url, topic, _state(sigma=0.9, fault="f" * 1_000_000))
            await publish(url, topic, _state(sigma=0.9, last_cmd_id="i" * 129))
            await wait_for(lambda: gs.services["mqtt"].rejected.get("vsl/state", 0) == 2, 10, "two refusals")
            assert gs.bus.latest("vsl/state").sigma == 0.5
            # a long fault: cut to its bound, counted; the dashboard's frame carries the short one
            await publish(url, topic, _state(sigma=0.6, fault="g" * 5000))
            await wait_for(lambda: gs.bus.latest("vsl/state").sigma == 0.6, 10, "the cut state")
            s = await snap()
            vsl = s["vsl"]
            assert isinstance(vsl, dict) and len(vsl["fault"]) == payloads.MAX_FAULT_CHARS
            mqtt = s["mqtt"]
            assert isinstance(mqtt, dict)
            assert mqtt["rejected"] == {"vsl/state": 2, "vsl/state fault truncated": 1}
    finally:
        await gs.stop()


# ------------------------------------------------------------------ two ground stations, one vehicle id


@pytest.mark.slow
@pytest.mark.mosquitto
def test_a_second_ground_station_with_the_same_vehicle_id_is_caught_and_refuses(
        mosquitto_broker: BrokerHandle, tmp_path: Path) -> None:
    vehicle = f"d{uuid.uuid4().hex[:8]}"
    url = mosquitto_broker.url
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    node = Process([sys.executable, "-m", "groundstation", "vsl-node", "--serial", f"socket://127.0.0.1:{port}",
                    "--mqtt", url, "--vehicle", vehicle], tmp_path / "node.log").start()
    first = GsProcess(Ports(), tmp_path, mqtt=url, vehicle=vehicle, log="gs1.log")
    second = GsProcess(Ports(), tmp_path, mqtt=url, vehicle=vehicle, log="gs2.log")
    try:
        first.start()
        waiting.wait_until(lambda: first.state()["links"]["vsl"]["up"], 60, "the first ground station's VSL link")
        code, body = first.post("/api/vsl/stiffness", {"sigma": 0.2, "id": "first-1"})
        assert code == 202, body  # alone on the broker: it commands
        second.start()
        waiting.wait_until(lambda: second.state()["links"]["vsl"]["up"], 60, "the second ground station's VSL link")

        def alarm(gs: GsProcess) -> dict[str, Any] | None:
            return next((a for a in gs.state()["alarms"] if a["id"] == "mqtt.vehicle_claimed" and a["active"]), None)

        # both see the other and raise the alarm
        a1 = waiting.wait_for(lambda: alarm(first), 15, "the first one's alarm")
        a2 = waiting.wait_for(lambda: alarm(second), 15, "the second one's alarm")
        assert "keeps them" in a1["text"] and "refuses VSL commands until" in a2["text"]
        # the later one refuses, with the reason, and the link's target does not move
        target = hw.target
        code, body = second.post("/api/vsl/stiffness", {"mode": "rigid", "id": "second-1"})
        assert code == 409, body
        assert "another ground station holds vehicle id" in str(body) and "take-over" in str(body)
        assert hw.target == target
        # positive control: the first one still commands the link
        code, body = first.post("/api/vsl/stiffness", {"sigma": 0.5, "id": "first-2"})
        assert code == 202, body
        waiting.wait_until(lambda: hw.target == target_for(0.5), 10, "the first one's target")
        # the operator takes the vehicle over at the second one: now the first refuses
        code, body = second.post("/api/vsl/take-over", {})
        assert code == 200, body
        waiting.wait_until(lambda: not first.state()["mqtt"]["claim"]["commands"], 10, "the first one yields")
        code, body = first.post("/api/vsl/stiffness", {"mode": "rigid", "id": "first-3"})
        assert code == 409, body
        code, body = second.post("/api/vsl/stiffness", {"mode": "flexible", "id": "second-2"})
        assert code == 202, body
        waiting.wait_until(lambda: hw.target == target_for(0.0), 10, "the second one's target")
        # the first one stops: the alarm clears at the second
        first.stop()
        waiting.wait_until(lambda: alarm(second) is None, 15, "the alarm cleared")
    finally:
        second.stop()
        first.stop()
        node.stop()
        hw.close()


def target_for(sigma: float) -> int:
    from groundstation.devices.vsl.node import VslNodeSettings

    return VslNodeSettings().counts_for_sigma(sigma)


# ------------------------------------------------------------------ the password + ACL recipe (docs/mqtt.md)


def acl_recipe() -> str:
    """The ACL block of docs/mqtt.md, as written there."""
    from tests import ROOT

    text = (ROOT / "docs" / "mqtt.md").read_text()
    block = text.split("<!-- acl-recipe -->", 1)[1].split("<!-- /acl-recipe -->", 1)[0]
    return block.strip().removeprefix("```").removesuffix("```").strip() + "\n"


class AclMosquitto(MosquittoHandle):
    """mosquitto with docs/mqtt.md's password file and ACL (anonymous refused)."""

    def __init__(self, passwords: dict[str, str], acl: str) -> None:
        super().__init__(passwords=passwords)
        path = self.dir / "acl"
        path.write_text(acl)
        self.conf.write_text(self.conf.read_text() + f"acl_file {path}\n")
        if os.geteuid() == 0:
            u = pwd.getpwnam("mosquitto")
            os.chown(path, u.pw_uid, u.pw_gid)
            os.chmod(path, 0o600)
        self.secrets = passwords

    def user_url(self, user: str | None) -> str:
        auth = f"{user}:{self.secrets[user]}@" if user else ""
        return f"mqtt://{auth}127.0.0.1:{self.port}"


@pytest.mark.mosquitto
async def test_the_acl_recipe_keeps_each_station_to_its_own_vehicle() -> None:
    import aiomqtt

    users = {u: f"pw-{u}-{uuid.uuid4().hex[:6]}" for u in ("gs-uav1", "vsl-uav1", "gs-uav2", "vsl-uav2")}
    broker = AclMosquitto(users, acl_recipe())
    broker.start()
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    node = VslNode(f"socket://127.0.0.1:{port}", broker.user_url("vsl-uav1"), "uav1", **FAST)
    gs: GroundStation | None = None
    try:
        await node.start()
        await wait_for(lambda: node.readback.is_set() and node.mqtt_up, 10, "the uav1 node up with its own user")
        target0 = hw.target
        # anonymous: refused by the broker
        with pytest.raises(aiomqtt.MqttError):
            async with make_client(broker.user_url(None), identifier=f"anon-{uuid.uuid4().hex[:6]}") as c:
                await c.publish("vsl/uav1/cmd", payloads.encode_command(mode="rigid", t=time.time()), qos=1)
        # the uav2 ground station's user publishing uav1's command: the broker drops it
        async with make_client(broker.user_url("gs-uav2"), identifier=f"gs2-{uuid.uuid4().hex[:6]}") as c:
            await c.publish("vsl/uav1/cmd", payloads.encode_command(mode="rigid", cmd_id="uav2s", t=time.time()),
                            qos=1)
            # nor can it pose as uav1's node
            await c.publish("vsl/uav1/status", b"offline", qos=1, retain=True)
        # positive control: the uav1 ground station (its own user, the real service) commands it
        cfg = gs_config(broker.user_url("gs-uav1"))
        cfg.vehicle = "uav1"
        gs = GroundStation(cfg, services=SERVICES)
        await gs.start()
        await wait_for(lambda: gs is not None and gs.links.monitors["vsl"].up(), 10, "uav1's VSL link up")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as http:
            r = await http.post("/api/vsl/stiffness", json={"sigma": 0.5, "id": "uav1s"})
        assert r.status_code == 202, r.text
        await wait_for(lambda: hw.target == node.opt.counts_for_sigma(0.5) and node.last_cmd_id == "uav1s", 10,
                       "uav1's own command")
        # the uav2 user's command, published before it, never reached the node
        assert node.last_cmd_id == "uav1s" and node.commands_ok == 1 and target0 != hw.target
        assert node.commands_refused == 0 and node.commands_ignored == {}
        assert gs.bus.latest("vsl/status").online is True  # the forged "offline" never arrived
    finally:
        if gs is not None:
            await gs.stop()
        await node.stop()
        hw.close()
        broker.cleanup()


def test_the_fleet_view_holds_only_bounded_mirror_messages() -> None:
    import json

    from groundstation.fleet.view import MAX_PAYLOAD_BYTES, MAX_VEHICLES, Fleet

    fleet = Fleet()
    ok = json.dumps({"t": time.time(), "connected": True}).encode()
    assert fleet.on_message("gs/uav1/vehicle", ok)  # positive control
    huge = json.dumps({"t": time.time(), "pad": "x" * MAX_PAYLOAD_BYTES}).encode()
    assert not fleet.on_message("gs/uav1/vehicle", huge)
    assert fleet.vehicles["uav1"].vehicle == json.loads(ok)  # unchanged
    for i in range(MAX_VEHICLES + 10):
        fleet.on_message(f"gs/x{i}/status", b"online")
    assert len(fleet.vehicles) == MAX_VEHICLES
    assert fleet.rejected == {"too_long": 1, "too_many_vehicles": 11}
