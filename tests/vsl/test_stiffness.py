"""The stiffness chain end to end: HTTP API -> ground station -> MQTT -> VSL node -> serial -> hardware."""

from __future__ import annotations

import asyncio
import json
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import VslCommand, VslProgress
from groundstation.devices.vsl.node import VslNode
from groundstation.sim.vsl_hardware import VslHardware
from tests.brokers import BrokerHandle, free_port
from tests.devices.vsl.test_vsl_node import FAST, wait_for

SERVICES = ["groundstation.mqtt", "groundstation.vsl"]


def gs_config(mqtt: str, **sections: dict[str, Any]) -> Config:
    secs = {"mqtt": {"reconnect_min_s": 0.05, "reconnect_max_s": 0.3, "mirror_hz": 10.0}}
    secs.update(sections)
    return Config(http=f"127.0.0.1:{free_port()}", mqtt=mqtt, sections=secs)


@dataclass
class Chain:
    broker: BrokerHandle
    hw: VslHardware
    node: VslNode
    gs: GroundStation
    http: httpx.AsyncClient

    def tgt_lines(self) -> int:
        return self.node.tgt_sent


async def make_chain(broker: BrokerHandle, services: list[str] = SERVICES,
                     **sections: dict[str, Any]) -> Chain:
    """The chain on `broker`; `services` may add others to the ground station's (the scheduler)."""
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    # a vehicle id of its own: on a shared machine a stray client of someone else's run may
    # reconnect to a port this test's broker reused
    vehicle = f"t{uuid.uuid4().hex[:8]}"
    node = VslNode(f"socket://127.0.0.1:{port}", broker.url, vehicle, **FAST)
    await node.start()
    cfg = gs_config(broker.url, **sections)
    cfg.vehicle = vehicle
    gs = GroundStation(cfg, services=services)
    await gs.start()
    http = httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}")
    c = Chain(broker, hw, node, gs, http)
    await wait_for(lambda: gs.links.monitors["vsl"].up() and node.readback.is_set(), what="vsl link up")
    # /api/state reads the link health LinkWatch publishes at 10 Hz: wait for that too
    await wait_for(lambda: all((h := gs.bus.latest(f"link/{n}")) and h.up for n in ("vsl", "mqtt")),
                   what="link health on the bus")
    return c


async def close_chain(c: Chain) -> None:
    await c.http.aclose()
    await c.gs.stop()
    await c.node.stop()
    c.hw.close()


@pytest.fixture
async def chain(mqtt_broker: BrokerHandle) -> AsyncIterator[Chain]:
    c = await make_chain(mqtt_broker)
    try:
        yield c
    finally:
        await close_chain(c)


async def test_post_stiffness_reaches_the_hardware(chain: Chain) -> None:
    r = await chain.http.post("/api/vsl/stiffness", json={"mode": "rigid"})
    assert r.status_code == 202, r.text
    cmd_id = r.json()["id"]
    assert cmd_id
    await wait_for(lambda: chain.hw.target == chain.node.opt.counts_for_sigma(1.0),
                   what=f"hardware target ({chain.node.__dict__})")
    await wait_for(lambda: (s := chain.gs.bus.latest("vsl/state")) and s.last_cmd_id == cmd_id,
                   what="state with the id")
    # /api/state shows what docs/interfaces.md wants
    snap = (await chain.http.get("/api/state")).json()
    assert snap["vsl"]["sigma_target"] == 1.0 and snap["vsl"]["moving"] is True
    assert 0.0 <= snap["vsl"]["sigma"] < 1.0 and "tip" in snap["vsl"]
    assert snap["links"]["vsl"]["up"] is True and snap["links"]["mqtt"]["up"] is True
    # progress: a rate in the right direction and an ETA of a few seconds
    p: VslProgress = await wait_for(
        lambda: (x := chain.gs.bus.latest("vsl/progress")) and x.sigma > 0.05 and x.eta_s and x,
        what="progress under way")
    # ~7.8 s for the whole step: the ETA is a few seconds, not minutes
    assert p.sigma_target == 1.0 and p.node_online and 0.0 <= p.progress < 1.0
    assert 2.0 < p.eta_s < 20.0, p  # type: ignore[operator]
    r = await chain.http.post("/api/vsl/stiffness", json={"sigma": 0.4, "id": "my-id"})
    assert r.status_code == 202 and r.json()["id"] == "my-id"
    await wait_for(lambda: chain.hw.target == chain.node.opt.counts_for_sigma(0.4), what="sigma 0.4")


BAD_BODIES: list[Any] = [
    {}, {"mode": "rigid", "sigma": 1.0}, {"mode": "floppy"}, {"sigma": 1.5}, {"sigma": -0.01},
    {"sigma": "0.5"}, {"sigma": True}, {"sigma": None}, {"mode": None}, {"speed": 1},
    {"sigma": 0.5, "extra": 1}, [1], "rigid", {"sigma": 0.5, "id": ""}, {"sigma": 0.5, "id": "a b"},
]


async def test_bad_bodies_are_422_and_nothing_is_sent(embedded_broker: BrokerHandle) -> None:
    c = await make_chain(embedded_broker)
    try:
        for body in BAD_BODIES:
            r = await c.http.post("/api/vsl/stiffness", json=body)
            assert r.status_code == 422, (body, r.status_code, r.text)
        for raw in (b'{"sigma": NaN}', b'{"sigma": Infinity}', b"{not json"):
            r = await c.http.post("/api/vsl/stiffness", content=raw,
                                  headers={"content-type": "application/json"})
            assert r.status_code == 422, raw
        # the bus refuses the same things from other services
        res = await c.gs.bus.request("cmd/vsl", VslCommand(id="x", t=0.0, sigma=float("nan")))
        assert res.status == "invalid"
        await asyncio.sleep(0.2)
        assert c.node.commands_ok == 0 and c.node.commands_refused == 0 and c.hw.target == 0
    finally:
        await close_chain(c)


async def test_node_offline_is_503_and_an_alarm(embedded_broker: BrokerHandle) -> None:
    c = await make_chain(embedded_broker)
    try:
        await c.node.stop()  # publishes "offline"
        await wait_for(lambda: c.gs.alarms.is_active("vsl.offline"), what="vsl.offline alarm")
        r = await c.http.post("/api/vsl/stiffness", json={"mode": "rigid"})
        assert r.status_code == 503 and "offline" in r.json()["detail"]
        assert c.hw.target == 0
        await c.node.start()
        await wait_for(lambda: c.gs.links.monitors["vsl"].up(), what="vsl back")
        assert not c.gs.alarms.is_active("vsl.offline")
        r = await c.http.post("/api/vsl/stiffness", json={"mode": "rigid"})
        assert r.status_code == 202
    finally:
        await close_chain(c)


async def test_broker_killed_api_503_then_everything_resumes(chain: Chain) -> None:
    chain.broker.stop()
    # the broker's process is stopped, then killed if it lingers: on a loaded machine that and
    # the session's reconnect attempt take seconds, not the 5 s default
    await wait_for(lambda: not chain.gs.links.monitors["mqtt"].up(), timeout_s=15, what="mqtt link down")
    r = await chain.http.post("/api/vsl/stiffness", json={"mode": "rigid"})
    assert r.status_code == 503
    await wait_for(lambda: (h := chain.gs.bus.latest("link/mqtt")) and not h.up, what="link/mqtt down")
    assert (await chain.http.get("/api/state")).json()["links"]["mqtt"]["up"] is False
    chain.broker.start()
    await wait_for(lambda: chain.gs.links.monitors["mqtt"].up() and chain.gs.links.monitors["vsl"].up(),
                   timeout_s=10, what="links back")
    n = chain.gs.bus.count("vsl/state")
    await wait_for(lambda: chain.gs.bus.count("vsl/state") > n + 5, what="states resume")
    r = await chain.http.post("/api/vsl/stiffness", json={"sigma": 0.6})
    assert r.status_code == 202
    await wait_for(lambda: chain.hw.target == chain.node.opt.counts_for_sigma(0.6), what="target after")


async def test_transition_timeout_alarm(mqtt_broker: BrokerHandle) -> None:  # embedded and mosquitto
    # expect a 0.2 s transition: the real 7.8 s one is "late" within the test's time
    c = await make_chain(mqtt_broker, stiffness={"transition_s": 0.2, "min_timeout_s": 0.3})
    try:
        r = await c.http.post("/api/vsl/stiffness", json={"mode": "rigid"})
        assert r.status_code == 202
        await wait_for(lambda: c.node.commands_ok + c.node.commands_refused == 1, what="node got it")
        assert c.node.commands_ok == 1, c.node.cmd_fault
        await wait_for(lambda: c.gs.alarms.is_active("vsl.timeout"),
                       what=lambda: (f"vsl.timeout (state {c.gs.bus.latest('vsl/state')}, progress "
                                     f"{c.gs.bus.latest('vsl/progress')}, node {c.node.state()})"))
        # a new command starts a new step: the alarm clears
        r = await c.http.post("/api/vsl/stiffness", json={"sigma": float(c.gs.bus.latest("vsl/state").sigma)})
        assert r.status_code == 202
        assert not c.gs.alarms.is_active("vsl.timeout")
    finally:
        await close_chain(c)


async def test_node_fault_raises_an_alarm(embedded_broker: BrokerHandle) -> None:
    c = await make_chain(embedded_broker)
    try:
        from groundstation.devices.mqtt import make_client

        async with make_client(embedded_broker.url, identifier="t-fault") as m:
            await m.publish(f"vsl/{c.node.vehicle}/cmd", json.dumps({"mode": "floppy"}), qos=1)
        await wait_for(lambda: c.gs.alarms.is_active("vsl.fault"), what="vsl.fault")
        r = await c.http.post("/api/vsl/stiffness", json={"mode": "flexible"})
        assert r.status_code == 202
        await wait_for(lambda: not c.gs.alarms.is_active("vsl.fault"), what="fault cleared")
    finally:
        await close_chain(c)
