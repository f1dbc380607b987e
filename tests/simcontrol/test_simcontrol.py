"""Scenario control: refused without a simulator, applied with one (SimControl on a stand-in
model, over a real broker (the embedded amqtt; mosquitto when tests/brokers.py runs it)), and bad commands change nothing."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.client import InvalidRequest, Unavailable, connect
from groundstation.core.config import Config
from groundstation.sim.control import SimControl
from groundstation.simcontrol.service import REFUSED_REAL


class StandinModel:
    """What sim.dynamics.FullModel offers scenario control (docs/architecture.md contract)."""

    def __init__(self) -> None:
        self.payload_kg = 2.0
        self.impulses: list[list[float]] = []
        self.fan: tuple[Any, ...] | None = None

    def apply_tip_impulse(self, impulse: Any) -> None:
        self.impulses.append([float(x) for x in impulse])

    def set_fan(self, force: Any, gust_n: float = 0.0, gust_hz: float = 0.5, seed: int = 0) -> None:
        self.fan = (list(force), gust_n, gust_hz)


def test_apply_every_command() -> None:
    m = StandinModel()
    sc = SimControl(m, "mqtt://127.0.0.1:1", "uav1")  # never connected: apply() needs no I/O
    sc.apply({"cmd": "impact", "impulse": [3, 0]})
    assert m.impulses == [[3.0, 0.0, 0.0]]
    sc.apply({"cmd": "fan", "force": [0, 4.0, 0], "gust_n": 1.5, "gust_hz": 0.8})
    assert m.fan == ([0.0, 4.0, 0.0], 1.5, 0.8)
    sc.apply({"cmd": "fan", "off": True})
    assert m.fan == ([0.0, 0.0, 0.0], 0.0, 0.5)
    sc.apply({"cmd": "parcel", "action": "attach", "kg": 0.6})
    assert m.payload_kg == pytest.approx(2.6)
    sc.apply({"cmd": "payload", "kg": 0.0})  # the plate off: the parcel stays
    assert m.payload_kg == pytest.approx(0.6)
    sc.apply({"cmd": "parcel", "action": "release"})
    assert m.payload_kg == pytest.approx(0.0)


@pytest.mark.parametrize("raw", [
    b"not json", b"[1, 2]", b'{"cmd": "launch"}', b'{"cmd": "impact", "impulse": [NaN, 0]}',
    b'{"cmd": "impact", "impulse": [100, 0]}', b'{"cmd": "impact", "impulse": [1]}',
    b'{"cmd": "impact", "impulse": [true, 0]}', b'{"cmd": "fan", "force": [1, 0], "gust_hz": 0}',
    b'{"cmd": "parcel", "action": "release"}', b'{"cmd": "parcel", "action": "eat"}',
    b'{"cmd": "payload", "kg": -1}', b'{"cmd": "payload"}', b"\xff\xfe",
])
def test_bad_commands_change_nothing(raw: bytes) -> None:
    m = StandinModel()
    sc = SimControl(m, "mqtt://127.0.0.1:1", "uav1")
    ack = sc.handle(raw)
    assert ack["ok"] is False and ack["detail"]
    assert m.impulses == [] and m.fan is None and m.payload_kg == 2.0 and sc.rejected == 1


@pytest.fixture
async def gs_on_broker(embedded_broker) -> AsyncIterator[tuple[GroundStation, str, str]]:  # type: ignore[no-untyped-def]
    gs = GroundStation(Config(http="127.0.0.1:0", mqtt=embedded_broker.url),
                       services=["groundstation.simcontrol"])
    await gs.start()
    await asyncio.wait_for(gs.services["simcontrol"].connected.wait(), 5)
    try:
        yield gs, f"http://127.0.0.1:{gs.http_port}", embedded_broker.url
    finally:
        await gs.stop()


async def _until(link: Any, online: bool, timeout_s: float = 5.0) -> None:
    """Wait for the link's view of the simulator, on its status event."""
    async with asyncio.timeout(timeout_s):
        while link.online != online:
            link.status_changed.clear()
            await link.status_changed.wait()


async def test_refused_without_simulator_applied_with_one(gs_on_broker) -> None:  # type: ignore[no-untyped-def]
    gs, url, broker = gs_on_broker
    link = gs.services["simcontrol"]
    async with httpx.AsyncClient(base_url=url) as http:
        # connected to the broker, but no simulator has ever said "online": a real aircraft
        r = await http.post("/api/sim/impact", json={"impulse": [3, 0, 0]})
        assert r.status_code == 503 and r.json()["detail"] == REFUSED_REAL
        assert (await http.get("/api/sim")).json()["online"] is False

        model = StandinModel()
        sim = SimControl(model, broker, "uav1")
        await sim.start()
        try:
            await _until(link, True)
            r = await http.post("/api/sim/impact", json={"impulse": [3, 0, 0]})
            assert r.status_code == 200, r.text
            assert model.impulses == [[3.0, 0.0, 0.0]] and "impact" in r.json()["detail"]
            assert (await http.get("/api/state")).json()["sim"]["online"] is True

            # through the client, every call
            async with connect(url) as c:
                assert await c.sim.online()
                await c.sim.fan([0, 5, 0], gust_n=2, gust_hz=0.5)
                assert model.fan == ([0.0, 5.0, 0.0], 2.0, 0.5)
                await c.sim.fan_off()
                assert model.fan is not None and model.fan[0] == [0.0, 0.0, 0.0]
                await c.sim.parcel_attach(0.6)
                assert model.payload_kg == pytest.approx(2.6)
                with pytest.raises(InvalidRequest, match="already attached"):  # the sim's own check
                    await c.sim.parcel_attach(0.6)
                await c.sim.parcel_release()
                await c.sim.payload(0.0)
                assert model.payload_kg == 0.0
                # the API's checks: 422 and nothing reaches the simulator
                n = sim.applied + sim.rejected
                for path, body in (("/api/sim/impact", {"impulse": [50, 0, 0]}),
                                   ("/api/sim/impact", {"impulse": ["x", 0]}),
                                   ("/api/sim/fan", {}), ("/api/sim/payload", {"kg": 99}),
                                   ("/api/sim/parcel", {"action": "drop"})):
                    r = await http.post(path, json=body)
                    assert r.status_code == 422, (path, body, r.text)
                with pytest.raises(InvalidRequest):
                    await c.sim.impact([math.nan, 0.0])
                await asyncio.sleep(0.1)
                assert sim.applied + sim.rejected == n
        finally:
            await sim.stop()
        # the simulator went away: refused again
        await _until(link, False)
        async with connect(url) as c:
            with pytest.raises(Unavailable, match="real aircraft"):
                await c.sim.impact([1.0, 0.0, 0.0])


async def test_status_is_retained_with_a_will(embedded_broker) -> None:  # type: ignore[no-untyped-def]
    import aiomqtt

    from groundstation.devices.mqtt import make_client

    sim = SimControl(StandinModel(), embedded_broker.url, "uav7")
    await sim.start()
    try:
        async with make_client(embedded_broker.url) as c:
            await c.subscribe("sim/uav7/#", qos=1)
            async with asyncio.timeout(5):
                async for msg in c.messages:
                    if str(msg.topic) == "sim/uav7/status":
                        assert msg.payload == b"online" and msg.retain
                        break
            await c.publish("sim/uav7/control", json.dumps({"cmd": "impact", "impulse": [1, 0], "id": "a1"}),
                            qos=1)
            async with asyncio.timeout(5):
                async for msg in c.messages:
                    if str(msg.topic) == "sim/uav7/ack":
                        ack = json.loads(msg.payload)  # type: ignore[arg-type]
                        assert ack["id"] == "a1" and ack["ok"] is True and ack["cmd"] == "impact"
                        break
    finally:
        await sim.stop()
    async with make_client(embedded_broker.url) as c:
        await c.subscribe("sim/uav7/status", qos=1)
        async with asyncio.timeout(5):
            async for msg in c.messages:
                assert msg.payload == b"offline" and msg.retain
                break
    assert aiomqtt  # imported for the client type
