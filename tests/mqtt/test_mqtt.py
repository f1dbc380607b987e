"""MQTT: the embedded broker, the ground station's MQTT link (decoding, rejections, publishing,
the gs/{vehicle} mirror), against the embedded broker and a real mosquitto."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import uuid
from typing import Any

import aiomqtt
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config, ConfigError
from groundstation.core.messages import MocapPose, MqttPublish, VslNodeStatus
from groundstation.devices.mqtt import BrokerError, EmbeddedBroker, make_client
from tests.brokers import BrokerHandle, free_port
from tests.devices.vsl.test_vsl_node import wait_for

V = f"t{uuid.uuid4().hex[:6]}"  # this run's vehicle id: stray clients on reused ports say "uav1"
FAST = {"mqtt": {"reconnect_min_s": 0.05, "reconnect_max_s": 0.3, "mirror_hz": 10.0}}

STATE = {"t": 1.0, "sigma_target": 1.0, "sigma": 0.25, "encoder": 1000, "motor_target": 58000,
         "load_n": 12.5, "moving": True, "fault": None, "last_cmd_id": "a"}


def client(url: str) -> aiomqtt.Client:
    return make_client(url, identifier=f"t-{uuid.uuid4().hex[:8]}")


async def start_gs(mqtt: str, services: list[str] | None = None) -> GroundStation:
    gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}", mqtt=mqtt, sections=dict(FAST), vehicle=V),
                       services=services or ["groundstation.mqtt"])
    await gs.start()
    return gs


# ------------------------------------------------------------------ the embedded broker


@pytest.mark.parametrize("process", [False, True], ids=["thread", "process"])
async def test_embedded_broker_port_zero_round_trip_and_restart(process: bool) -> None:
    b = EmbeddedBroker(port=0, process=process)
    b.start()
    try:
        assert b.port != 0 and b.url == f"mqtt://127.0.0.1:{b.port}"
        async with client(b.url) as c:
            await c.subscribe("x/#", qos=1)
            await c.publish("x/y", b"hello", qos=1)
            msg = await asyncio.wait_for(anext(aiter(c.messages)), 5)
            assert msg.payload == b"hello"
    finally:
        b.stop()
    again = EmbeddedBroker(port=b.port, process=process)  # the port is free again after stop()
    again.start()
    again.stop()


def test_embedded_broker_busy_port_says_what_to_do() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(BrokerError, match=rf"taken.*--mqtt mqtt://127\.0\.0\.1:{port}"):
            EmbeddedBroker(port=port).start()


async def test_ground_station_runs_its_embedded_broker() -> None:
    port = free_port()
    gs = await start_gs(f"embedded://127.0.0.1:{port}")
    try:
        await wait_for(lambda: gs.links.monitors["mqtt"].up(), what="connected to its own broker")
        assert gs.urls["mqtt"] == f"mqtt://127.0.0.1:{port}"
        async with client(f"mqtt://127.0.0.1:{port}") as c:
            await c.subscribe(f"gs/{V}/status", qos=1)
            msg = await asyncio.wait_for(anext(aiter(c.messages)), 5)
            assert msg.payload == b"online" and msg.retain
    finally:
        await gs.stop()
    with socket.socket() as s:  # the broker is gone with the ground station
        assert s.connect_ex(("127.0.0.1", port)) != 0


async def test_a_killed_broker_process_raises_an_alarm_and_comes_back_on_its_port() -> None:
    port = free_port()
    gs = await start_gs(f"embedded://127.0.0.1:{port}")
    try:
        svc = gs.services["mqtt"]
        broker = svc.broker
        assert broker.process and broker.pid not in (None, os.getpid())
        await wait_for(lambda: gs.links.monitors["mqtt"].up(), what="connected to its own broker")
        first = broker.pid
        os.kill(first, signal.SIGKILL)
        await wait_for(lambda: gs.alarms.is_active("mqtt.broker_down"), what="mqtt.broker_down")
        await wait_for(lambda: broker.running and broker.pid != first, timeout_s=15, what="a new broker process")
        assert broker.port == port
        await wait_for(lambda: not gs.alarms.is_active("mqtt.broker_down"), what="alarm cleared")
        # our client reconnects by itself, and the broker serves again
        await wait_for(lambda: svc.connects >= 2 and gs.links.monitors["mqtt"].up(), timeout_s=10,
                       what="our client reconnected")
        async with client(f"mqtt://127.0.0.1:{port}") as c:
            await c.subscribe(f"gs/{V}/status", qos=1)
            msg = await asyncio.wait_for(anext(aiter(c.messages)), 5)
            assert msg.payload == b"online"
    finally:
        await gs.stop()


async def test_ground_station_refuses_a_taken_embedded_port() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}",
                                  mqtt=f"embedded://127.0.0.1:{s.getsockname()[1]}"),
                           services=["groundstation.mqtt"])
        with pytest.raises(ConfigError, match="--mqtt mqtt://"):
            await gs.start()
        await gs.stop()


# ------------------------------------------------------------------ the link: decoding


async def test_link_decodes_state_status_mocap_and_counts_rejections(mqtt_broker: BrokerHandle) -> None:
    gs = await start_gs(mqtt_broker.url)
    seen: list[tuple[str, Any]] = []
    gs.bus.listen(("vsl/state", "vsl/status", "mocap/uav", "mocap/tip"), lambda t, m: seen.append((t, m)))
    try:
        await wait_for(lambda: gs.links.monitors["mqtt"].up(), what="connected")
        async with client(mqtt_broker.url) as c:
            await c.publish(f"vsl/{V}/status", b"online", qos=1)
            await c.publish(f"vsl/{V}/state", json.dumps(STATE), qos=1)
            await c.publish(f"vsl/{V}/state", b"{broken", qos=1)
            await c.publish(f"vsl/{V}/state", json.dumps({**STATE, "sigma": 7}), qos=1)
            await c.publish(f"vsl/{V}x/state", json.dumps({**STATE, "last_cmd_id": "other"}), qos=1)
            await c.publish(f"mocap/{V}/uav/pose", json.dumps({"t": 2.0, "p": [1, 2, 3], "q": [1, 0, 0, 0]}), qos=1)
            await c.publish(f"mocap/{V}/tip/pose", json.dumps({"t": 2.0, "p": [1, 2, 2], "q": [2, 0, 0, 0]}), qos=1)
            await c.publish(f"mocap/{V}/tip/pose", json.dumps({"t": 2.0, "p": [1, 2], "q": [1, 0, 0, 0]}), qos=1)
            await c.publish(f"mocap/{V}/arm/pose", json.dumps({"t": 2.0, "p": [1, 2, 3], "q": [1, 0, 0, 0]}), qos=1)
        await wait_for(lambda: len(seen) >= 4, what="four good messages")
        await wait_for(lambda: gs.links.monitors["vsl"].rejected == 2, what="state rejections")
        await asyncio.sleep(0.1)
        kinds = [t for t, _ in seen]
        assert kinds.count("vsl/state") == 1 and kinds.count("mocap/uav") == 1 and kinds.count("mocap/tip") == 1
        assert [m for t, m in seen if t == "vsl/state"][0].last_cmd_id == "a"  # not uav2's
        status = [m for t, m in seen if t == "vsl/status"][0]
        assert isinstance(status, VslNodeStatus) and status.online
        tip = [m for t, m in seen if t == "mocap/tip"][0]
        assert isinstance(tip, MocapPose) and tip.q == (1.0, 0.0, 0.0, 0.0) and tip.p == (1.0, 2.0, 2.0)
        mocap_rejects = gs.links.monitors.get("mocap") or gs.links.monitors["mqtt"]
        assert mocap_rejects.rejected == 2
        assert gs.links.monitors["vsl"].up()  # a live state from an online node
    finally:
        await gs.stop()


async def test_retained_state_alone_does_not_make_the_link_up(embedded_broker: BrokerHandle) -> None:
    async with client(embedded_broker.url) as c:
        await c.publish(f"vsl/{V}/state", json.dumps(STATE), qos=1, retain=True)
    gs = await start_gs(embedded_broker.url)
    try:
        await wait_for(lambda: gs.bus.latest("vsl/state"), what="the retained state on the bus")
        await asyncio.sleep(0.2)
        assert not gs.links.monitors["vsl"].up()
    finally:
        await gs.stop()


# ------------------------------------------------------------------ the link: publishing


async def test_publish_request_and_503_style_refusal_without_broker() -> None:
    gs = await start_gs(f"mqtt://127.0.0.1:{free_port()}")  # nothing listens there
    try:
        await asyncio.sleep(0.2)
        res = await gs.bus.request("cmd/mqtt/publish", MqttPublish(f"vsl/{V}/cmd", b"{}", qos=1))
        assert res.status == "unavailable" and "not connected" in res.detail
        assert not gs.links.monitors["mqtt"].up()
    finally:
        await gs.stop()


async def test_publish_request_delivers(mqtt_broker: BrokerHandle) -> None:
    gs = await start_gs(mqtt_broker.url)
    try:
        await wait_for(lambda: gs.links.monitors["mqtt"].up(), what="connected")
        async with client(mqtt_broker.url) as c:
            await c.subscribe("test/x", qos=1)
            res = await gs.bus.request("cmd/mqtt/publish", MqttPublish("test/x", b"payload", qos=1))
            assert res.ok
            msg = await asyncio.wait_for(anext(aiter(c.messages)), 5)
            assert msg.payload == b"payload"
        bad = await gs.bus.request("cmd/mqtt/publish", MqttPublish("a/#", b"", qos=1))
        assert bad.status == "invalid"
    finally:
        await gs.stop()


async def test_mirror_publishes_every_documented_topic(mqtt_broker: BrokerHandle) -> None:
    gs = await start_gs(mqtt_broker.url)
    got: dict[str, Any] = {}
    try:
        async with client(mqtt_broker.url) as c:
            await c.subscribe(f"gs/{V}/#", qos=0)
            gs.alarms.raise_("test.alarm", "warning", "test", "a test alarm")

            async def collect() -> None:
                async for m in c.messages:
                    raw = m.payload if isinstance(m.payload, bytes) else b""
                    got[str(m.topic)] = raw if str(m.topic).endswith("status") else json.loads(raw)
                    if {"vehicle", "vsl", "teleop", "links", "alarms", "status"} <= {
                            t.rsplit("/", 1)[1] for t in got}:
                        return

            await asyncio.wait_for(collect(), 5)
    finally:
        await gs.stop()
    assert got[f"gs/{V}/status"] == b"online"
    assert set(got[f"gs/{V}/vehicle"]) >= {"t", "connected", "mode", "armed", "attitude", "position"}
    assert set(got[f"gs/{V}/vsl"]) >= {"sigma", "sigma_target", "moving", "tip", "progress"}
    assert got[f"gs/{V}/teleop"]["state"] == "disabled"
    assert got[f"gs/{V}/links"]["mqtt"]["up"] is True
    assert any(a["id"] == "test.alarm" for a in got[f"gs/{V}/alarms"])


# ------------------------------------------------------------------ credentials (mosquitto)


@pytest.mark.mosquitto
async def test_username_password_against_mosquitto(mosquitto_auth_broker: BrokerHandle) -> None:
    good = mosquitto_auth_broker.url  # mqtt://gs:s3cret-pw@127.0.0.1:PORT
    async with client(good) as c:
        await c.publish("x", b"1", qos=1)
    bad = good.replace("s3cret-pw", "wrong")
    with pytest.raises(aiomqtt.MqttError):
        async with client(bad):
            pass
    anonymous = f"mqtt://127.0.0.1:{mosquitto_auth_broker.port}"
    with pytest.raises(aiomqtt.MqttError):
        async with client(anonymous):
            pass
    gs = await start_gs(good)
    try:
        await wait_for(lambda: gs.links.monitors["mqtt"].up(), what="gs connects with credentials")
    finally:
        await gs.stop()
