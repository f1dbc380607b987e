"""`POST /api/vsl/stiffness` answers 503 (never accepted then lost) when the node's state is
stale, and when the node is there but has lost its Arduino (`serial: false`), though its states
keep coming. The real VSL node (`groundstation vsl-node`, its own process) on the simulated
Arduino (`VslHardware` on a TCP serial port), on a real broker (embedded and mosquitto): the node
frozen with SIGSTOP is a silent one (its connection still open, no last will yet), the Arduino's
port closed is a lost Arduino."""

from __future__ import annotations

import os
import signal
import sys
import uuid
from pathlib import Path

import httpx

from groundstation.app import GroundStation
from groundstation.sim.vsl_hardware import VslHardware
from tests.brokers import BrokerHandle
from tests.devices.vsl.test_vsl_node import wait_for
from tests.support.procs import Process
from tests.vsl.test_stiffness import SERVICES, gs_config


async def test_stale_state_and_serial_false_are_503(mqtt_broker: BrokerHandle, tmp_path: Path) -> None:
    vehicle = f"u{uuid.uuid4().hex[:8]}"
    cfg = gs_config(mqtt_broker.url)
    cfg.vehicle = vehicle
    gs = GroundStation(cfg, services=SERVICES)
    await gs.start()
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    node = Process([sys.executable, "-m", "groundstation", "vsl-node", "--serial", f"socket://127.0.0.1:{port}",
                    "--mqtt", mqtt_broker.url, "--vehicle", vehicle], tmp_path / "node.log").start()
    vsl = gs.links.monitors["vsl"]
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=10) as http:
            await wait_for(lambda: vsl.up(), 30, what="the VSL link up (the node process started)")
            r = await http.post("/api/vsl/stiffness", json={"mode": "rigid"})
            assert r.status_code == 202, r.text  # the control: a live node takes it
            # 1. the node falls silent (frozen: its MQTT connection stays open, no last will for
            # 1.5 x its 5 s keep-alive): its last state goes stale
            os.kill(node.pid, signal.SIGSTOP)
            await wait_for(lambda: not vsl.up(), 10, what="the VSL link down")
            r = await http.post("/api/vsl/stiffness", json={"mode": "flexible"})
            assert r.status_code == 503 and r.json()["outcome"] == "unavailable", r.text
            assert "silent" in r.json()["detail"], r.text
            # 2. states again, but the node has lost its Arduino: still 503
            os.kill(node.pid, signal.SIGCONT)
            await wait_for(lambda: vsl.up(), 20, what="the VSL link up again")
            hw.stop_serving()  # the USB cable pulled: the node reports serial: false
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
        if node.alive():
            os.kill(node.pid, signal.SIGCONT)
        node.stop()
        hw.close()
        await gs.stop()
