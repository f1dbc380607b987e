"""The onboard VSL node against the simulated Arduino (TCP serial) and real brokers (both kinds)."""

from __future__ import annotations

import asyncio
import json
import sys
import time
import uuid
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from groundstation.devices.mqtt import make_client
from groundstation.devices.vsl import serial as vp
from groundstation.devices.vsl.node import VslNode, VslNodeSettings
from groundstation.sim.vsl_hardware import VslHardware
from tests import ROOT
from tests.brokers import BrokerHandle

# vehicle ids of this run: on a shared machine a stray client of someone else's run may
# reconnect to a port one of our brokers reused, so no test relies on "uav1" being ours alone
_RUN = uuid.uuid4().hex[:6]
V1, V2, V7 = f"a{_RUN}", f"b{_RUN}", f"c{_RUN}"

FAST: dict[str, Any] = {"reconnect_min_s": 0.05, "reconnect_max_s": 0.3}


async def wait_for(pred: Callable[[], Any], timeout_s: float = 5.0,
                   what: str | Callable[[], str] = "") -> Any:
    """Poll a condition on the loop (cheap, no sleeps in the code under test).

    `what` names the condition in the failure; a callable is evaluated at the timeout, so it
    can show the state the wait ended in.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        await asyncio.sleep(0.01)
    if callable(what):
        what = what()
    raise AssertionError(f"timed out waiting for {what or pred}")


@dataclass
class Observer:
    """An MQTT client that records everything under vsl/#."""

    url: str
    messages: list[tuple[str, Any, bool]] = field(default_factory=list)
    task: asyncio.Task[None] | None = None
    ready: asyncio.Event = field(default_factory=asyncio.Event)

    async def _run(self) -> None:
        async with make_client(self.url, identifier=f"obs-{uuid.uuid4().hex[:8]}") as c:
            await c.subscribe("vsl/#", qos=1)
            self.ready.set()
            async for m in c.messages:
                raw = m.payload if isinstance(m.payload, bytes) else b""
                try:
                    payload: Any = json.loads(raw)
                except ValueError:
                    payload = raw.decode(errors="replace")
                self.messages.append((str(m.topic), payload, bool(m.retain)))

    async def start(self) -> Observer:
        self.task = asyncio.get_running_loop().create_task(self._run())
        await asyncio.wait_for(self.ready.wait(), 5)
        return self

    async def stop(self) -> None:
        if self.task:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)

    def states(self, vehicle: str = V1) -> list[dict[str, Any]]:
        return [p for t, p, _ in self.messages if t == f"vsl/{vehicle}/state"]

    def last_state(self, vehicle: str = V1) -> dict[str, Any] | None:
        s = self.states(vehicle)
        return s[-1] if s else None

    def status(self, vehicle: str = V1) -> str | None:
        s = [p for t, p, _ in self.messages if t == f"vsl/{vehicle}/status"]
        return s[-1] if s else None


async def publish(url: str, topic: str, payload: bytes | str) -> None:
    async with make_client(url, identifier=f"pub-{uuid.uuid4().hex[:8]}") as c:
        await c.publish(topic, payload, qos=1)


@dataclass
class Rig:
    broker: BrokerHandle
    hw: VslHardware
    port: int
    node: VslNode
    obs: Observer


async def make_rig(broker: BrokerHandle, vehicle: str = V1, **opts: Any) -> Rig:
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    node = VslNode(f"socket://127.0.0.1:{port}", broker.url, vehicle, **{**FAST, **opts})
    obs = await Observer(broker.url).start()
    await node.start()
    await wait_for(lambda: node.readback.is_set() and node.mqtt_up, what="node up")
    await wait_for(lambda: obs.last_state(vehicle), what="first state")
    return Rig(broker, hw, port, node, obs)


async def close_rig(r: Rig) -> None:
    await r.node.stop()
    await r.obs.stop()
    r.hw.close()


@pytest.fixture
async def rig(mqtt_broker: BrokerHandle) -> AsyncIterator[Rig]:
    r = await make_rig(mqtt_broker)
    try:
        yield r
    finally:
        await close_rig(r)


# ------------------------------------------------------------------ commands and state


async def test_command_moves_the_motor_and_state_follows(rig: Rig) -> None:
    assert rig.obs.status() == "online"
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"sigma": 0.5, "id": "c1"}))
    st = await wait_for(lambda: (s := rig.obs.last_state()) and s["last_cmd_id"] == "c1" and s, what="c1")
    assert st["sigma_target"] == pytest.approx(0.5, abs=1e-4)
    assert st["fault"] is None and st["moving"] is True
    want = rig.node.opt.counts_for_sigma(0.5)
    await wait_for(lambda: rig.hw.target == want, what="hardware target")
    assert st["motor_target"] == want
    assert set(st) >= {"t", "sigma_target", "sigma", "encoder", "motor_target", "load_n", "moving",
                       "fault", "last_cmd_id"}
    # >= 20 Hz
    n0, p0, t0 = len(rig.obs.states()), rig.node.states_published, time.monotonic()
    await asyncio.sleep(1.0)
    dt = time.monotonic() - t0
    assert (rig.node.states_published - p0) / dt >= 20.0  # the node keeps a fixed 25 Hz grid
    assert (len(rig.obs.states()) - n0) / dt >= 15.0  # what arrives, on a busy shared machine
    # measured sigma rises with the encoder
    assert rig.obs.last_state()["sigma"] > 0.0  # type: ignore[index]
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "flexible", "id": "c2"}))
    await wait_for(lambda: rig.hw.target == 0, what="flexible target")


BAD = [
    b"{not json",
    b"[1, 2]",
    json.dumps({"mode": "floppy"}).encode(),
    json.dumps({"sigma": 1.5}).encode(),
    json.dumps({"sigma": -0.1}).encode(),
    b'{"sigma": NaN}',
    b'{"sigma": Infinity}',
    json.dumps({"sigma": "0.5"}).encode(),
    json.dumps({"sigma": True}).encode(),
    json.dumps({"mode": "rigid", "sigma": 1.0}).encode(),
    json.dumps({}).encode(),
    json.dumps({"sigma": 0.5, "id": 7}).encode(),
    json.dumps({"sigma": 0.5, "speed": 3}).encode(),
    b"\xff\xfe",
]


async def test_every_bad_command_is_refused_with_a_fault_and_changes_nothing(rig: Rig) -> None:
    target, sent = rig.hw.target, rig.node.tgt_sent
    for i, bad in enumerate(BAD):
        await publish(rig.broker.url, f"vsl/{V1}/cmd", bad)
        n = i + 1
        await wait_for(lambda: rig.node.commands_refused == n, what=f"refusal of {bad!r}")  # noqa: B023
        st = await wait_for(lambda: (s := rig.obs.last_state()) and s["fault"] and s, what="fault")
        assert "refused" in st["fault"]
    await asyncio.sleep(0.1)
    assert rig.hw.target == target and rig.node.tgt_sent == sent
    assert rig.obs.last_state()["sigma_target"] == pytest.approx(0.0)  # type: ignore[index]
    # an accepted command on a healthy device clears the fault
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "rigid", "id": "ok"}))
    st = await wait_for(lambda: (s := rig.obs.last_state()) and s["last_cmd_id"] == "ok" and s, what="ok")
    assert st["fault"] is None and st["sigma_target"] == 1.0


def test_calibration_never_beyond_the_safe_twist() -> None:
    o = VslNodeSettings(flexible_counts=100, rigid_counts=50100, max_safe_counts=50100)
    assert o.counts_for_sigma(1.0) == 50100 and o.counts_for_sigma(0.0) == 100
    assert o.counts_for_sigma(7.0) == 50100 and o.counts_for_sigma(-1.0) == 100
    rev = VslNodeSettings(flexible_counts=0, rigid_counts=-40000, max_safe_counts=-40000)
    assert rev.counts_for_sigma(1.0) == -40000 and rev.sigma_for_counts(-20000) == pytest.approx(0.5)
    for bad in ({"max_safe_counts": 100}, {"rigid_counts": 0}, {"load_scale": 0.0}):
        with pytest.raises(ValueError):
            VslNodeSettings(**bad)  # type: ignore[arg-type]


async def test_firmware_refusal_becomes_a_fault(embedded_broker: BrokerHandle) -> None:
    # a calibration past the firmware's own limit (59500): the Arduino NAKs, the node reports it
    r = await make_rig(embedded_broker, rigid_counts=60000, max_safe_counts=60000)
    try:
        # the node knows the firmware limits from INF and refuses before sending
        await publish(embedded_broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "rigid"}))
        st = await wait_for(lambda: (s := r.obs.last_state()) and s["fault"] and s, what="fault")
        assert "limits" in st["fault"] and r.hw.target == 0
        r.node.info = None  # without INF the Arduino itself refuses
        await publish(embedded_broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "rigid"}))
        await wait_for(lambda: r.hw.refused == 1, what="NAK")
        st = await wait_for(lambda: (s := r.obs.last_state()) and s["fault"] and "refused the target"
                            in s["fault"] and s, what="NAK fault")
        assert r.hw.target == 0
    finally:
        await close_rig(r)


# ------------------------------------------------------------------ serial faults


async def test_garbage_serial_lines_are_counted_and_skipped(rig: Rig) -> None:
    n_states = len(rig.obs.states())
    rig.hw.write_raw(b"\x00\xffnoise\r\n$VSL,ST,1,2,3,4,5,0x00*00\r\n$VSL,ST,1,2*" +
                     format(vp.checksum("VSL,ST,1,2"), "02X").encode() + b"\r\n" + b"x" * 500 + b"\n")
    await wait_for(lambda: rig.node.bad_lines >= 4, what="bad lines counted")
    await wait_for(lambda: len(rig.obs.states()) > n_states + 5, what="states continue")
    assert rig.obs.last_state()["fault"] is None  # type: ignore[index]
    assert rig.obs.last_state()["bad_lines"] >= 4  # type: ignore[index]


async def test_serial_port_vanishes_and_comes_back(rig: Rig) -> None:
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"sigma": 0.3, "id": "before"}))
    want = rig.node.opt.counts_for_sigma(0.3)
    # (the Arduino can hold the target before the node's write returns and counts it)
    await wait_for(lambda: rig.hw.target == want and rig.node.commands_ok == 1, what="target")
    sent = rig.node.tgt_sent
    assert sent == 1
    rig.hw.stop_serving()  # the USB cable is pulled: connection and port gone
    st = await wait_for(lambda: (s := rig.obs.last_state()) and s["fault"] and "serial" in s["fault"] and s,
                        what="serial fault")
    assert st["serial"] is False
    # a command while the Arduino is away is refused, not queued
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "rigid", "id": "during"}))
    await wait_for(lambda: rig.node.commands_refused == 1, what="refused during outage")
    await asyncio.sleep(0.3)  # a few failed reconnects
    rig.hw.serve_tcp(port=rig.port)
    await wait_for(lambda: rig.node.serial_connects == 2 and rig.node.readback.is_set(), what="reconnect")
    # (the first states after the reconnect may still say the controller was silent)
    st = await wait_for(lambda: (s := rig.obs.last_state()) and s["serial"]
                        and "no state" not in (s["fault"] or "") and s, what="serial back")
    # the target was read back, not reset
    assert rig.hw.target == want and rig.node.tgt_sent == sent
    assert st["motor_target"] == want and st["sigma_target"] == pytest.approx(0.3, abs=1e-3)
    # the refused command's fault stays until an accepted command clears it
    assert "not applied" in st["fault"]
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"sigma": 0.3, "id": "again"}))
    await wait_for(lambda: (s := rig.obs.last_state()) and s["fault"] is None and s["last_cmd_id"] == "again",
                   what="fault cleared")


async def test_restarted_node_reads_the_target_back(embedded_broker: BrokerHandle) -> None:
    r = await make_rig(embedded_broker)
    try:
        await publish(embedded_broker.url, f"vsl/{V1}/cmd", json.dumps({"sigma": 0.7}))
        want = r.node.opt.counts_for_sigma(0.7)
        await wait_for(lambda: r.hw.target == want, what="target")
        await r.node.stop()
        await wait_for(lambda: r.obs.status() == "offline", what="offline")
        node2 = VslNode(f"socket://127.0.0.1:{r.port}", embedded_broker.url, V1, **FAST)
        await node2.start()
        try:
            await wait_for(lambda: node2.readback.is_set(), what="readback")
            await wait_for(lambda: r.obs.status() == "online", what="online again")
            assert node2.target_counts == want and node2.tgt_sent == 0 and r.hw.target == want
            st = await wait_for(lambda: node2.state(), what="state")
            assert st["sigma_target"] == pytest.approx(0.7, abs=1e-3)
        finally:
            await node2.stop()
    finally:
        await close_rig(r)


# ------------------------------------------------------------------ broker faults


async def test_broker_killed_and_restarted(rig: Rig) -> None:
    before = rig.node.mqtt_connects
    await rig.obs.stop()
    rig.broker.stop()
    await wait_for(lambda: not rig.node.mqtt_up, what="node sees the broker gone")
    rig.broker.start()
    await wait_for(lambda: rig.node.mqtt_up and rig.node.mqtt_connects == before + 1, timeout_s=8,
                   what="node reconnects")
    obs = await Observer(rig.broker.url).start()
    rig.obs = obs
    await wait_for(lambda: len(obs.states()) > 3, what="states resume")
    assert obs.status() == "online"
    await publish(rig.broker.url, f"vsl/{V1}/cmd", json.dumps({"sigma": 0.2, "id": "after"}))
    await wait_for(lambda: rig.hw.target == rig.node.opt.counts_for_sigma(0.2), what="command after")


async def test_two_vehicles_on_one_broker_without_crosstalk(mqtt_broker: BrokerHandle) -> None:
    a = await make_rig(mqtt_broker, V1)
    b = await make_rig(mqtt_broker, V2)
    try:
        await publish(mqtt_broker.url, f"vsl/{V1}/cmd", json.dumps({"mode": "rigid", "id": "for-1"}))
        await wait_for(lambda: a.hw.target == a.node.opt.counts_for_sigma(1.0), what="uav1 moves")
        await publish(mqtt_broker.url, f"vsl/{V2}/cmd", b"{broken")
        await wait_for(lambda: b.node.commands_refused == 1, what="uav2 refusal")
        await asyncio.sleep(0.2)
        assert b.hw.target == 0 and b.node.commands_ok == 0
        assert a.node.commands_refused == 0 and a.node.commands_ok == 1
        sa, sb = a.obs.last_state(V1), a.obs.last_state(V2)
        assert sa and sb and sa["last_cmd_id"] == "for-1" and sb["last_cmd_id"] is None
        assert sb["fault"] and not sa["fault"]
    finally:
        await close_rig(b)
        await close_rig(a)


ROOT = str(ROOT)
NODE_SCRIPT = """
import asyncio, sys
from groundstation.devices.vsl.node import VslNode
asyncio.run(VslNode(sys.argv[1], sys.argv[2], sys.argv[3], reconnect_min_s=0.05).run())
"""


async def test_killed_node_process_fires_the_last_will(embedded_broker: BrokerHandle) -> None:
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    obs = await Observer(embedded_broker.url).start()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", NODE_SCRIPT, f"socket://127.0.0.1:{port}", embedded_broker.url, V1,
        cwd=ROOT)
    try:
        await wait_for(lambda: obs.status() == "online" and obs.last_state(), timeout_s=15, what="online")
        proc.kill()  # SIGKILL by its pid: no chance to say goodbye
        await proc.wait()
        await wait_for(lambda: obs.status() == "offline", what="the last will")
        assert hw.target == 0  # and nothing moved
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await obs.stop()
        hw.close()


CLI_SCRIPT = """
import argparse, sys
from groundstation.commands import vsl_node
p = argparse.ArgumentParser()
vsl_node.add_arguments(p)
sys.exit(vsl_node.main(p.parse_args(sys.argv[1:])))
"""


async def test_cli_runs_with_a_config_file_and_stops_cleanly(embedded_broker: BrokerHandle,
                                                             tmp_path: Path) -> None:
    import signal

    cfg = tmp_path / "node.toml"
    cfg.write_text('[vsl_node]\nrigid_counts = 40000\nmax_safe_counts = 41000\nstate_rate_hz = 30\n')
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    obs = await Observer(embedded_broker.url).start()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CLI_SCRIPT, "--serial", f"socket://127.0.0.1:{port}", "--mqtt",
        embedded_broker.url, "--vehicle", V7, "--config", str(cfg), cwd=ROOT)
    try:
        await wait_for(lambda: obs.status(V7) == "online" and obs.last_state(V7), timeout_s=15,
                       what="CLI node online")
        await publish(embedded_broker.url, f"vsl/{V7}/cmd", json.dumps({"mode": "rigid"}))
        await wait_for(lambda: hw.target == 40000, what="the config's calibration used")
        proc.send_signal(signal.SIGTERM)
        assert await asyncio.wait_for(proc.wait(), 10) == 0
        await wait_for(lambda: obs.status(V7) == "offline", what="offline on a clean stop")
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        await obs.stop()
        hw.close()


async def test_cli_refuses_a_bad_calibration(tmp_path: Path) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[vsl_node]\nrigid_counts = 40000\nmax_safe_counts = 1000\n')
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CLI_SCRIPT, "--serial", "socket://127.0.0.1:1", "--config", str(cfg),
        cwd=ROOT, stderr=asyncio.subprocess.PIPE)
    _, err = await asyncio.wait_for(proc.communicate(), 15)
    assert proc.returncode != 0 and b"max_safe_counts" in err
