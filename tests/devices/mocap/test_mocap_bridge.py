"""devices/mocap_bridge.py and `groundstation mocap-bridge`: a motion-capture system -> MQTT.

The bridge runs against libmotioncapture's own "mock" system and a real broker (amqtt on an
ephemeral port). Losing a body mid-flight cannot be shown with the mock (its bodies never
move), so those tests use a stand-in system with the same three members the bridge touches.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib.util
import json
import math
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from groundstation.commands import mocap_bridge as cmd
from groundstation.core.config import ConfigError
from groundstation.devices.mocap.bridge import MocapBridge
from groundstation.devices.mqtt import make_client

# only the three tests against libmotioncapture's own "mock" system need the package; the rest
# use a stand-in system (or none) and run without it
needs_motioncapture = pytest.mark.skipif(importlib.util.find_spec("motioncapture") is None,
                                         reason="needs the motioncapture package (extra 'mocap')")

C45 = math.cos(math.radians(45))


@dataclass
class Seen:
    t: float  # monotonic arrival
    topic: str
    payload: bytes
    retain: bool


@dataclass
class Listener:
    msgs: list[Seen] = field(default_factory=list)
    event: asyncio.Event = field(default_factory=asyncio.Event)

    def poses(self, body: str) -> list[dict]:
        return [json.loads(m.payload) for m in self.msgs if m.topic == f"mocap/uav1/{body}/pose"]

    def statuses(self, body: str) -> list[tuple[float, str]]:
        return [(m.t, m.payload.decode()) for m in self.msgs if m.topic == f"mocap/uav1/{body}/status"]

    async def wait_for(self, pred, timeout_s: float = 5.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            left = deadline - time.monotonic()
            assert left > 0, f"timed out; saw {[(m.topic, m.payload[:60]) for m in self.msgs[-8:]]}"
            self.event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.event.wait(), min(left, 0.2))


@contextlib.asynccontextmanager
async def listening(url: str, pattern: str = "mocap/uav1/#") -> AsyncIterator[Listener]:
    lst = Listener()
    async with make_client(url, identifier=f"test-listener-{id(lst):x}") as c:
        await c.subscribe(pattern, qos=1)

        async def pump() -> None:
            async for m in c.messages:
                lst.msgs.append(Seen(time.monotonic(), str(m.topic), bytes(m.payload), bool(m.retain)))
                lst.event.set()

        task = asyncio.create_task(pump())
        try:
            yield lst
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)


@contextlib.asynccontextmanager
async def running(bridge: MocapBridge) -> AsyncIterator[MocapBridge]:
    task = asyncio.create_task(bridge.run())
    try:
        await asyncio.wait_for(bridge.connected.wait(), 5.0)
        yield bridge
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


# ------------------------------------------------------------------ the real mock system


@needs_motioncapture
async def test_mock_system_end_to_end_y_up(embedded_broker):
    # Motive-style Y-up: the drone at x=1 forward, 3 m up (y), 2 m to the right (z), turned
    # 90 deg left about the up axis; the tip 1 m below it. Hand-written ENU: x=1, y=-2, z=3.
    bodies = "drone(1,3,2,0.7071068,0,0.7071068,0);vsltip(1,2,2,1,0,0,0)"
    bridge = MocapBridge("mock", None, {"uav": "drone", "tip": "vsltip"}, embedded_broker.url,
                         up_axis="y", rate_hz=0, options={"rigid_bodies": bodies, "frequency": "100"})
    async with listening(embedded_broker.url) as lst, running(bridge):
        await lst.wait_for(lambda: len(lst.poses("uav")) >= 10 and len(lst.poses("tip")) >= 10)
        await lst.wait_for(lambda: lst.statuses("uav") and lst.statuses("tip"))
    uav, tip = lst.poses("uav")[-1], lst.poses("tip")[-1]
    assert uav["p"] == pytest.approx([1.0, -2.0, 3.0], abs=1e-6)
    assert uav["q"] == pytest.approx([C45, 0.0, 0.0, C45], abs=1e-6)
    assert tip["p"] == pytest.approx([1.0, -2.0, 2.0], abs=1e-6)
    assert tip["q"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-6)
    assert abs(uav["t"] - time.time()) < 5.0  # Unix time
    assert lst.statuses("uav")[0][1] == "tracking"
    assert any(m.topic == "mocap/uav1/status" and m.payload == b"online" for m in lst.msgs)


@needs_motioncapture
async def test_mock_system_z_up_rate_limit_and_missing_body(embedded_broker):
    bridge = MocapBridge("mock", None, {"uav": "drone", "tip": "not-there"}, embedded_broker.url,
                         up_axis="z", rate_hz=20,
                         options={"rigid_bodies": "drone(1,2,3,1,0,0,0)", "frequency": "100"})
    async with listening(embedded_broker.url) as lst, running(bridge):
        await lst.wait_for(lambda: len(lst.poses("uav")) >= 2)
        t0, n0 = time.monotonic(), len(lst.poses("uav"))
        await asyncio.sleep(1.0)
        rate = (len(lst.poses("uav")) - n0) / (time.monotonic() - t0)
        await lst.wait_for(lambda: lst.statuses("tip"))
    assert lst.poses("uav")[-1]["p"] == pytest.approx([1.0, 2.0, 3.0])
    assert 14 <= rate <= 24, rate  # 20 Hz out of a 100 Hz stream
    assert bridge.stats.frames >= 80
    # a configured body the system does not know is reported lost, never published
    assert lst.statuses("tip")[-1][1] == "lost"
    assert lst.poses("tip") == []


@needs_motioncapture
async def test_clean_stop_leaves_bodies_lost_and_bridge_offline(embedded_broker):
    bridge = MocapBridge("mock", None, {"uav": "drone"}, embedded_broker.url, up_axis="z",
                         options={"rigid_bodies": "drone(0,0,1,1,0,0,0)", "frequency": "100"})
    async with running(bridge):
        await asyncio.sleep(0.2)
    # what a late subscriber sees: the retained state
    async with listening(embedded_broker.url) as lst:
        await lst.wait_for(lambda: lst.statuses("uav") and any(m.topic == "mocap/uav1/status"
                                                                for m in lst.msgs))
    assert lst.statuses("uav")[-1][1] == "lost"
    assert [m.payload for m in lst.msgs if m.topic == "mocap/uav1/status"][-1] == b"offline"


# ------------------------------------------------------------------ dropouts (stand-in system)


class Rot:
    def __init__(self, w: float, x: float, y: float, z: float) -> None:
        self.w, self.x, self.y, self.z = w, x, y, z


class Rb:
    def __init__(self, name: str, p, q) -> None:
        self.name = name
        self.position = np.array(p, dtype=np.float32)
        self.rotation = Rot(*q)


class StandInSystem:
    """What libmotioncapture exposes, with bodies a test can hide or corrupt, and a stream
    that can go silent (waitForNextFrame blocking)."""

    def __init__(self, rate_hz: float = 100.0) -> None:
        self.period = 1.0 / rate_hz
        self.bodies = {"drone": Rb("drone", (0, 0, 1), (1, 0, 0, 0)),
                       "tip": Rb("tip", (0, 0, 0), (1, 0, 0, 0))}
        self.silent = threading.Event()
        self.closed = threading.Event()

    def waitForNextFrame(self) -> None:  # noqa: N802 (the library's name)
        time.sleep(self.period)
        while self.silent.is_set() and not self.closed.is_set():
            time.sleep(0.01)

    @property
    def rigidBodies(self) -> dict[str, Rb]:  # noqa: N802
        return dict(self.bodies)


async def test_dropout_reported_within_half_a_second_and_never_republished(embedded_broker):
    system = StandInSystem()
    bridge = MocapBridge("optitrack", "10.0.0.1", {"uav": "drone", "tip": "tip"}, embedded_broker.url,
                         up_axis="z", rate_hz=0, connect=lambda kind, cfg: system)
    try:
        async with listening(embedded_broker.url) as lst, running(bridge):
            await lst.wait_for(lambda: len(lst.poses("tip")) >= 5)
            # the tip is occluded: absent from the frames
            t_drop = time.monotonic()
            del system.bodies["tip"]
            await lst.wait_for(lambda: lst.statuses("tip")[-1][1] == "lost", 2.0)
            t_lost = lst.statuses("tip")[-1][0]
            n_tip = len(lst.poses("tip"))
            await asyncio.sleep(0.3)
            assert len(lst.poses("tip")) == n_tip, "a lost body was republished"
            # the UAV goes NaN (tracking lost flagged by the system)
            system.bodies["drone"] = Rb("drone", (math.nan, 0, 1), (1, 0, 0, 0))
            t_nan = time.monotonic()
            await lst.wait_for(lambda: lst.statuses("uav")[-1][1] == "lost", 2.0)
            t_uav_lost = lst.statuses("uav")[-1][0]
            # the tip comes back
            system.bodies["tip"] = Rb("tip", (0, 0.5, 0), (1, 0, 0, 0))
            await lst.wait_for(lambda: lst.statuses("tip")[-1][1] == "tracking", 2.0)
            await lst.wait_for(lambda: len(lst.poses("tip")) > n_tip, 2.0)
    finally:
        system.closed.set()
    assert t_lost - t_drop < 0.5, t_lost - t_drop
    assert t_uav_lost - t_nan < 0.5, t_uav_lost - t_nan
    assert all(math.isfinite(v) for pose in lst.poses("uav") for v in pose["p"])
    assert lst.poses("tip")[-1]["p"] == pytest.approx([0.0, 0.5, 0.0])
    assert bridge.body_stats()["tip"]["lost_events"] == 1


async def test_malformed_body_is_lost_not_a_system_failure(embedded_broker):
    system = StandInSystem()
    bridge = MocapBridge("vicon", "10.0.0.1", {"uav": "drone", "tip": "tip"}, embedded_broker.url,
                         up_axis="z", connect=lambda kind, cfg: system)
    try:
        async with listening(embedded_broker.url) as lst, running(bridge):
            await lst.wait_for(lambda: len(lst.poses("tip")) >= 2)
            system.bodies["tip"].position = np.array([1.0])  # a short array from a broken SDK
            await lst.wait_for(lambda: lst.statuses("tip")[-1][1] == "lost", 2.0)
            n = len(lst.poses("uav"))
            await lst.wait_for(lambda: len(lst.poses("uav")) > n + 5, 2.0)
    finally:
        system.closed.set()
    assert bridge.stats.system_errors == 0
    assert bridge.body_stats()["tip"]["invalid"] > 0


async def test_silent_stream_marks_every_body_lost(embedded_broker):
    system = StandInSystem()
    bridge = MocapBridge("vicon", "10.0.0.1", {"uav": "drone", "tip": "tip"}, embedded_broker.url,
                         up_axis="z", connect=lambda kind, cfg: system)
    try:
        async with listening(embedded_broker.url) as lst, running(bridge):
            await lst.wait_for(lambda: len(lst.poses("uav")) >= 3)
            system.silent.set()
            t0 = time.monotonic()
            await lst.wait_for(lambda: lst.statuses("uav")[-1][1] == "lost"
                               and lst.statuses("tip")[-1][1] == "lost", 2.0)
            elapsed = max(lst.statuses("uav")[-1][0], lst.statuses("tip")[-1][0]) - t0
            system.silent.clear()
            await lst.wait_for(lambda: lst.statuses("uav")[-1][1] == "tracking", 2.0)
    finally:
        system.closed.set()
    assert elapsed < 0.5, elapsed


async def test_system_connect_failures_are_retried(embedded_broker):
    system = StandInSystem()
    attempts: list[dict[str, str]] = []

    def connect(kind: str, cfg: dict[str, str]) -> StandInSystem:
        attempts.append(cfg)
        if len(attempts) < 3:
            raise RuntimeError("Could not query NatNet version!")
        return system

    bridge = MocapBridge("optitrack", "192.168.1.20", {"uav": "drone"}, embedded_broker.url,
                         options={"interface_ip": "192.168.1.5"}, connect=connect)
    try:
        async with listening(embedded_broker.url) as lst, running(bridge):
            await lst.wait_for(lambda: len(lst.poses("uav")) >= 1, 8.0)
    finally:
        system.closed.set()
    assert len(attempts) == 3
    assert attempts[0] == {"hostname": "192.168.1.20", "interface_ip": "192.168.1.5"}
    assert bridge.stats.system_errors == 2 and "NatNet" in (bridge.stats.last_error or "")
    # OptiTrack defaults to Y-up: the stand-in's drone at z=1 (1 m to the right) is ENU y=-1
    assert lst.poses("uav")[-1]["p"] == pytest.approx([0.0, -1.0, 0.0])


async def test_errors_retrying_cannot_fix_stop_the_bridge(embedded_broker):
    def connect(kind: str, cfg: dict[str, str]) -> None:
        raise RuntimeError("Invalid argument")  # what libmotioncapture says for a host name

    bridge = MocapBridge("optitrack", "motive.local", {"uav": "drone"}, embedded_broker.url,
                         connect=connect)
    with pytest.raises(RuntimeError, match="IP address"):
        await asyncio.wait_for(bridge.run(), 5.0)


async def test_broker_restart_reconnects(mqtt_broker):  # the embedded broker and mosquitto
    system = StandInSystem()
    bridge = MocapBridge("vicon", "10.0.0.1", {"uav": "drone"}, mqtt_broker.url, up_axis="z",
                         connect=lambda kind, cfg: system)
    try:
        async with running(bridge):
            mqtt_broker.stop()
            # the broker's process stops, then the session sees its socket close: an event,
            # waited for (a loaded machine takes longer than any fixed sleep)
            deadline = asyncio.get_running_loop().time() + 10.0
            while bridge.stats.mqtt_connected:
                assert asyncio.get_running_loop().time() < deadline, "the bridge never saw the broker go"
                await asyncio.sleep(0.02)
            mqtt_broker.start()
            await asyncio.wait_for(bridge.connected.wait(), 8.0)
            async with listening(mqtt_broker.url) as lst:
                await lst.wait_for(lambda: len(lst.poses("uav")) >= 3)
    finally:
        system.closed.set()
    assert bridge.stats.mqtt_connects >= 2
    assert bridge.stats.dropped > 0  # poses during the outage were dropped, not queued


def test_bridge_rejects_bad_arguments():
    with pytest.raises(ValueError, match="up axis"):
        MocapBridge("mock", None, {"uav": "a"}, "mqtt://127.0.0.1:1", up_axis="x")
    with pytest.raises(ValueError, match="no bodies"):
        MocapBridge("mock", None, {}, "mqtt://127.0.0.1:1")
    with pytest.raises(ValueError, match="topic"):
        MocapBridge("mock", None, {"uav/x": "a"}, "mqtt://127.0.0.1:1")
    with pytest.raises(ValueError):
        MocapBridge("mock", None, {"uav": "a"}, "http://nope")


# ------------------------------------------------------------------ the command line


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    return p.parse_args(argv)


def test_cli_flags_and_defaults():
    s = cmd.settings(parse(["--system", "optitrack", "--host", "192.168.1.20", "--body", "uav=VSL_UAV",
                            "--body", "tip=VSL_TIP", "--mqtt", "mqtt://10.0.0.2:1883",
                            "--vehicle", "uav2", "--rate-hz", "120", "--option", "interface_ip=10.0.0.3"]))
    assert s["bodies"] == {"uav": "VSL_UAV", "tip": "VSL_TIP"}
    assert s["up_axis"] == "y"  # OptiTrack's default
    assert (s["host"], s["mqtt"], s["vehicle"], s["rate_hz"]) == ("192.168.1.20", "mqtt://10.0.0.2:1883",
                                                                  "uav2", 120.0)
    assert s["options"] == {"interface_ip": "10.0.0.3"}
    assert cmd.settings(parse(["--system", "vicon", "--host", "h"]))["up_axis"] == "z"


def test_cli_config_file_and_flag_precedence(tmp_path: Path):
    f = tmp_path / "gs.toml"
    f.write_text('[mocap_bridge]\nhost = "10.1.1.1"\nup_axis = "z"\n[mocap_bridge.bodies]\nuav = "U"\n')
    s = cmd.settings(parse(["--config", str(f), "--up-axis", "y"]))
    assert (s["host"], s["up_axis"], s["bodies"]) == ("10.1.1.1", "y", {"uav": "U"})
    f.write_text("[mocap_bridge]\nhots = 1\n")
    with pytest.raises(ConfigError, match="hots"):
        cmd.settings(parse(["--config", str(f)]))


@pytest.mark.parametrize("argv, match", [
    (["--system", "optitrack"], "--host"),
    (["--system", "mock", "--body", "uav"], "KEY=VALUE"),
    (["--system", "mock", "--mqtt", "tcp://x"], "--mqtt"),
    (["--system", "mock", "--vehicle", "a/b"], "--vehicle"),
])
def test_cli_errors_name_the_flag(argv, match):
    with pytest.raises(ConfigError, match=match):
        cmd.settings(parse(argv))
