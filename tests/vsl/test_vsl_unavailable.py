"""`POST /api/vsl/stiffness` answers 503 (never accepted then lost) when the node's state is
stale, and when the node is there but has lost its Arduino (`serial: false`), though its states
keep coming. A stand-in node publishes the INTERFACES state topic on a real broker."""

from __future__ import annotations

import asyncio
import json
import time
import uuid
from typing import Any

import httpx

from groundstation.app import GroundStation
from groundstation.devices.mqtt import make_client
from tests.brokers import BrokerHandle
from tests.devices.vsl.test_vsl_node import wait_for
from tests.vsl.test_stiffness import SERVICES, gs_config


def state(serial: bool) -> bytes:
    return json.dumps({"t": time.time(), "sigma_target": 0.0, "sigma": 0.0, "encoder": 0, "motor_target": 0,
                       "load_n": 20.0, "moving": False, "fault": None if serial else "serial: disconnected",
                       "last_cmd_id": None, "serial": serial}).encode()


async def test_stale_state_and_serial_false_are_503(embedded_broker: BrokerHandle) -> None:
    vehicle = f"u{uuid.uuid4().hex[:8]}"
    cfg = gs_config(embedded_broker.url)
    cfg.vehicle = vehicle
    gs = GroundStation(cfg, services=SERVICES)
    await gs.start()
    mode: dict[str, Any] = {"serial": True, "publish": True}
    stop = asyncio.Event()

    async def node() -> None:
        async with make_client(embedded_broker.url, identifier=f"fake-node-{vehicle}") as c:
            await c.publish(f"vsl/{vehicle}/status", b"online", qos=1, retain=True)
            while not stop.is_set():
                if mode["publish"]:
                    await c.publish(f"vsl/{vehicle}/state", state(mode["serial"]), qos=0)
                await asyncio.sleep(0.04)

    task = asyncio.create_task(node())
    vsl = gs.links.monitors["vsl"]
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=10) as http:
            await wait_for(lambda: vsl.up(), 10, what="the VSL link up")
            r = await http.post("/api/vsl/stiffness", json={"mode": "rigid"})
            assert r.status_code == 202, r.text  # the control: a live node takes it
            # 1. the node falls silent: its last state goes stale
            mode["publish"] = False
            await wait_for(lambda: not vsl.up(), 10, what="the VSL link down")
            r = await http.post("/api/vsl/stiffness", json={"mode": "flexible"})
            assert r.status_code == 503 and r.json()["outcome"] == "unavailable", r.text
            assert "silent" in r.json()["detail"], r.text
            # 2. states again, but the node has lost its Arduino: still 503
            mode["serial"], mode["publish"] = True, True
            await wait_for(lambda: vsl.up(), 10, what="the VSL link up again")
            mode["serial"] = False
            await wait_for(lambda: not vsl.up(), 10, what="the link down with serial: false")
            n = gs.bus.latest("vsl/state")
            await wait_for(lambda: gs.bus.latest("vsl/state") is not n, 10, what="states still arriving")
            r = await http.post("/api/vsl/stiffness", json={"sigma": 0.5})
            assert r.status_code == 503 and r.json()["outcome"] == "unavailable", r.text
            # and the operator sees it (link health goes out at 10 Hz)
            await wait_for(lambda: (h := gs.bus.latest("link/vsl")) is not None and not h.up, 10,
                           what="the VSL shown down")
            assert (await http.get("/api/state")).json()["links"]["vsl"]["up"] is False
    finally:
        stop.set()
        await asyncio.gather(task, return_exceptions=True)
        await gs.stop()
