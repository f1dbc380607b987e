"""groundstation/mocap.py (poses -> vehicle pose, tip, alpha, autopilot) and sim/mocap.py.

The service is fed through the bus (the MQTT link's output) and, end to end, from the simulated
OptiTrack through a real broker and the real MQTT link; the autopilot side ends at a plain
pymavlink peer on loopback UDP.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import httpx
import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.app import GroundStation
from groundstation.core.config import Config, ConfigError
from groundstation.core.messages import (
    Alarm,
    CommandResult,
    LocalPosition,
    MocapPose,
    TipState,
    VehiclePose,
    VisionPoseCommand,
)
from groundstation.devices.frames import quat_from_euler, quat_rotate
from groundstation.sim.mocap import MocapSim

MOCAP = "groundstation.mocap"


async def wait_for(pred: Callable[[], Any], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.005)


@contextlib.asynccontextmanager
async def station(services: list[str] | None = None, **cfg: Any) -> AsyncIterator[GroundStation]:
    # alarms at once: no start-up grace, no debounce (the tests that check those set them)
    sections = {"links": {"grace_s": 0}, "mocap": {"grace_s": 0, "dropout_debounce_s": 0},
                **cfg.pop("sections", {})}
    gs = GroundStation(Config(http="127.0.0.1:0", mavlink="udpin:127.0.0.1:0", sections=sections, **cfg),
                       services=services or [MOCAP])
    await gs.start()
    try:
        yield gs
    finally:
        await gs.stop()


def pose(body: str, t: float, p=(0.0, 0.0, 2.0), q=(1.0, 0.0, 0.0, 0.0)) -> MocapPose:
    return MocapPose(t, body, p, q)


async def api_state(gs: GroundStation) -> dict[str, Any]:
    async with httpx.AsyncClient() as c:
        r = await c.get(f"http://127.0.0.1:{gs.http_port}/api/state")
        r.raise_for_status()
        return r.json()


# ------------------------------------------------------------------ the service, fed on the bus


async def test_vehicle_pose_tip_and_alpha_reach_api_state():
    async with station() as gs:
        await asyncio.sleep(0.05)  # the consumer task subscribes
        # UAV facing north (yaw 90 deg), tip 1 m below and 0.5 m to the west: to its left
        yaw90 = quat_from_euler(0.0, 0.0, math.pi / 2)
        t = time.time()
        gs.bus.publish("mocap/uav", pose("uav", t, (1.0, 2.0, 3.0), yaw90))
        gs.bus.publish("mocap/tip", pose("tip", t + 0.005, (0.5, 2.0, 2.0)))
        await wait_for(lambda: gs.bus.latest("tip/state") is not None)
        vp: VehiclePose = gs.bus.latest("vehicle/pose")
        tip: TipState = gs.bus.latest("tip/state")
        assert vp == VehiclePose(t, (1.0, 2.0, 3.0), "mocap")
        assert tip.position == (0.5, 2.0, 2.0) and tip.source == "mocap"
        assert tip.alpha == pytest.approx((math.atan(0.5), 0.0))
        gs.links.poll()  # publish link/mocap now rather than at the next 10 Hz tick
        s = await api_state(gs)
    assert s["vehicle"]["position"] == [1.0, 2.0, 3.0]
    assert s["vehicle"]["position_source"] == "mocap"
    assert s["vsl"]["tip"]["alpha"] == pytest.approx([math.atan(0.5), 0.0])
    assert s["vsl"]["tip"]["position"] == [0.5, 2.0, 2.0]
    assert s["mocap"]["bodies"]["uav"]["rx"] == 1 and s["mocap"]["bodies"]["tip"]["rx"] == 1
    assert s["links"]["mocap"]["rx"] == 2


async def test_stale_mocap_falls_back_to_the_autopilot_position():
    async with station() as gs:
        await asyncio.sleep(0.05)
        gs.bus.publish("vehicle/local_position", LocalPosition(time.time(), 7.0, 8.0, 9.0, 0, 0, 0))
        gs.bus.publish("mocap/uav", pose("uav", time.time(), (1.0, 2.0, 3.0)))
        await wait_for(lambda: gs.bus.latest("vehicle/pose") is not None)
        fresh = await api_state(gs)
        n = gs.bus.count("vehicle/pose")
        await asyncio.sleep(0.6)
        stale = await api_state(gs)
        assert gs.bus.count("vehicle/pose") == n  # nothing is published for a stale mocap
    assert (fresh["vehicle"]["position"], fresh["vehicle"]["position_source"]) == ([1.0, 2.0, 3.0], "mocap")
    assert (stale["vehicle"]["position"], stale["vehicle"]["position_source"]) == ([7.0, 8.0, 9.0], "autopilot")
    assert stale["links"]["mocap"]["up"] is False


async def test_body_dropout_alarm_within_half_a_second_and_cleared():
    async with station() as gs:
        await asyncio.sleep(0.05)
        alarms: list[tuple[float, Alarm]] = []
        gs.bus.listen("alarm", lambda _t, a: alarms.append((time.monotonic(), a)))
        t0 = time.time()
        for i in range(20):  # 100 Hz, both bodies
            gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01))
            gs.bus.publish("mocap/tip", pose("tip", t0 + i * 0.01, (0.0, 0.0, 1.0)))
            await asyncio.sleep(0.01)
        t_drop = time.monotonic()
        for i in range(20, 80):  # the tip is occluded; the UAV goes on
            gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01))
            await asyncio.sleep(0.01)
        raised = [(t, a) for t, a in alarms if a.id == "mocap.tip.lost" and a.active]
        assert raised, [a.id for _, a in alarms]
        assert raised[0][0] - t_drop < 0.5
        assert not any(a.id == "mocap.uav.lost" for _, a in alarms)
        assert gs.alarms.is_active("mocap.tip.lost")
        gs.bus.publish("mocap/tip", pose("tip", t0 + 1.0, (0.0, 0.0, 1.0)))
        await wait_for(lambda: not gs.alarms.is_active("mocap.tip.lost"), 1.0)
        # the tip is not published while its UAV partner is stale either
        await asyncio.sleep(0.35)
        n = gs.bus.count("tip/state")
        gs.bus.publish("mocap/tip", pose("tip", t0 + 2.0, (0.0, 0.0, 1.0)))
        await asyncio.sleep(0.05)
        assert gs.bus.count("tip/state") == n
        # the occlusion, then the silence after the lone pose at t0 + 1.0
        assert (await api_state(gs))["mocap"]["bodies"]["tip"]["dropouts"] == 2


async def test_no_body_alarm_within_the_mocap_grace_and_a_short_dropout_is_only_counted():
    """Quiet start (docs/dashboard.md): a body dropout within `[mocap].grace_s` is no alarm; after
    it a dropout shorter than `dropout_debounce_s` is counted and leaves nothing to acknowledge,
    and a longer one is the alarm."""
    async with station(sections={"links": {"grace_s": 0},
                                 "mocap": {"grace_s": 0.8, "dropout_debounce_s": 0.3}}) as gs:
        svc = gs.services["mocap"]
        await asyncio.sleep(0.05)
        t0, i = time.time(), 0

        async def feed(seconds: float, tip: bool) -> None:
            nonlocal i
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01))
                if tip:
                    gs.bus.publish("mocap/tip", pose("tip", t0 + i * 0.01, (0.0, 0.0, 1.0)))
                i += 1
                await asyncio.sleep(0.01)

        await feed(0.1, tip=True)
        await feed(0.6, tip=False)  # 0.6 s without the tip inside the grace: past the debounce
        early = gs.alarms.is_active("mocap.tip.lost")
        await feed(0.3, tip=True)
        await wait_for(lambda: time.monotonic() - svc.started > 0.8)
        assert svc.bodies["tip"].dropouts == 1
        await feed(0.4, tip=False)  # 0.15 s past the body timeout: shorter than the debounce
        short = gs.alarms.is_active("mocap.tip.lost")
        await feed(0.2, tip=True)
        assert (svc.bodies["tip"].dropouts, svc.bodies["tip"].short_dropouts) == (2, 2)
        assert not any(a.id.startswith("mocap.") for a in gs.alarms.listed())
        await feed(0.4, tip=False)  # a real loss now: the alarm, at the debounce
        tip_gone = time.monotonic()
        await wait_for(lambda: gs.alarms.is_active("mocap.tip.lost"), 1.0)
        late = time.monotonic() - tip_gone
        assert (await api_state(gs))["mocap"]["bodies"]["tip"]["short_dropouts"] == 2
    assert early is False and short is False and late < 1.0


async def test_bad_poses_are_rejected_and_counted():
    async with station() as gs:
        await asyncio.sleep(0.05)
        t = time.time()
        gs.bus.publish("mocap/uav", pose("uav", t))
        gs.bus.publish("mocap/uav", pose("uav", t + 0.01, (math.nan, 0.0, 0.0)))  # not finite
        gs.bus.publish("mocap/uav", pose("uav", t + 0.02, (0.0, 0.0, 1.0), (0.0, 0.0, 0.0, 0.0)))  # no rotation
        gs.bus.publish("mocap/uav", pose("tip", t + 0.03))  # the wrong body on the topic
        gs.bus.publish("mocap/uav", pose("uav", t - 1.0))  # out of order
        gs.bus.publish("mocap/uav", "garbage")
        gs.bus.publish("mocap/uav", pose("uav", math.inf))
        await wait_for(lambda: sum(gs.services["mocap"].rejected.values()) == 6)
        gs.links.poll()
        s = await api_state(gs)
        vp: VehiclePose = gs.bus.latest("vehicle/pose")
    assert vp.position == (0.0, 0.0, 2.0) and gs.bus.count("vehicle/pose") == 1
    assert s["links"]["mocap"]["rejected"] == 6 and s["links"]["mocap"]["rx"] == 1
    assert s["mocap"]["rejected"] == {"not finite": 2, "malformed": 1, "wrong body": 2, "out of order": 1}


async def test_a_source_whose_clock_went_back_is_accepted_after_a_dropout():
    async with station() as gs:
        await asyncio.sleep(0.05)
        t = time.time()
        gs.bus.publish("mocap/uav", pose("uav", t))
        await wait_for(lambda: gs.bus.count("vehicle/pose") == 1)
        await asyncio.sleep(0.3)  # stale: the bridge restarted on a machine 60 s behind
        gs.bus.publish("mocap/uav", pose("uav", t - 60.0, (5.0, 0.0, 1.0)))
        await wait_for(lambda: gs.bus.count("vehicle/pose") == 2)
        assert gs.bus.latest("vehicle/pose").position == (5.0, 0.0, 1.0)


def test_bad_settings_name_the_field():
    from groundstation.mocap.service import MocapSettings

    with pytest.raises(ConfigError, match="attach_offset_m"):
        MocapSettings(attach_offset_m=[0.0, 0.0])
    with pytest.raises(ConfigError, match="attach_offset_m"):
        Config(sections={"mocap": {"attach_offset_m": [0.0, 0.0]}}).section("mocap", MocapSettings)
    with pytest.raises(ConfigError, match="vision_rate_hz"):
        Config(sections={"mocap": {"vision_rate_hz": 0.0}}).section("mocap", MocapSettings)


# ------------------------------------------------------------------ mocap -> autopilot (bus side)


async def test_vision_rate_limited_and_content():
    seen: list[tuple[float, VisionPoseCommand]] = []

    async with station(mocap_to_autopilot=True) as gs:
        async def handler(cmd: VisionPoseCommand) -> CommandResult:
            seen.append((time.monotonic(), cmd))
            return CommandResult(True, "accepted", "sent")

        gs.bus.handle("cmd/vehicle/vision", handler)
        await asyncio.sleep(0.05)
        t0 = time.time()
        q = quat_from_euler(0.1, -0.05, 1.0)
        start = time.monotonic()
        i = 0
        while time.monotonic() - start < 1.0:  # a 100 Hz stream for one second
            gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01, (1.0, 2.0, 3.0 + i * 1e-3), q))
            i += 1
            await asyncio.sleep(0.01 - (time.monotonic() - start) % 0.01)
        await asyncio.sleep(0.05)
        s = (await api_state(gs))["mocap"]["to_autopilot"]
    rate = len(seen) / 1.0
    assert 40 <= rate <= 56, (rate, i)  # 50 Hz default out of ~100 Hz
    cmd = seen[-1][1]
    assert cmd.usec == round(cmd.t * 1e6) and cmd.p[:2] == (1.0, 2.0) and cmd.q == pytest.approx(q)
    assert s["enabled"] and s["sent"] == len(seen) and s["failed"] == 0


async def test_slow_autopilot_does_not_hold_up_the_pose_stream():
    async with station(mocap_to_autopilot=True) as gs:
        async def slow(cmd: VisionPoseCommand) -> CommandResult:
            await asyncio.sleep(0.1)
            return CommandResult(False, "unavailable", "no vehicle")

        gs.bus.handle("cmd/vehicle/vision", slow)
        await asyncio.sleep(0.05)
        t0 = time.time()
        for i in range(100):
            gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01))
            await asyncio.sleep(0.005)
        await wait_for(lambda: gs.bus.count("vehicle/pose") == 100, 1.0)
        await wait_for(lambda: gs.alarms.is_active("mocap.vision"), 3.0)
        svc = gs.services["mocap"]
        assert svc.vision.dropped > 0 and svc.vision.failed >= 3
        assert svc._vision_q.qsize() <= 4


# ------------------------------------------------------------------ the simulated OptiTrack


class StandInModel:
    """The simulator contract's four pose members, on a scripted swing (no physics)."""

    def __init__(self) -> None:
        self.t = 0.0
        self.alpha = np.zeros(2)
        self.position = np.array([0.5, -0.2, 2.0])
        self.att = (0.05, -0.03, 0.8)

    def uav_quaternion(self) -> np.ndarray:
        return np.array(quat_from_euler(*self.att))

    def tip_position(self) -> np.ndarray:
        ax, ay = self.alpha
        c, s = math.cos(self.att[2]), math.sin(self.att[2])
        u = np.array([-math.tan(ay), math.tan(ax), -1.0])
        u /= np.linalg.norm(u)
        return self.position + np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]])

    def tip_quaternion(self) -> np.ndarray:
        return np.array(quat_from_euler(*self.alpha, self.att[2]))

    def step(self, dt: float) -> None:
        self.t += dt
        self.alpha = np.array([0.3 * math.sin(2.0 * self.t), 0.2 * math.cos(1.3 * self.t)])


def test_sim_noise_level_and_dropouts_are_realistic_and_repeatable():
    m = StandInModel()
    sim = MocapSim(m, "mqtt://127.0.0.1:1", seed=3, dropout_rate_hz=1.0)
    true_p = np.array(sim.true_poses()["uav"][0])
    errs, angles, missing = [], [], 0
    q_true = sim.true_poses()["uav"][1]
    for k in range(6000):  # 60 s at 100 Hz
        frame = sim.sample(1000.0 + k * 0.01)
        if frame["uav"] is None:
            missing += 1
            continue
        p, q = frame["uav"]
        errs.append(np.array(p) - true_p)
        d = abs(sum(a * b for a, b in zip(q, q_true, strict=True)))
        angles.append(2 * math.degrees(math.acos(min(1.0, d))))
    std = np.std(np.array(errs), axis=0)
    assert np.all((std > 0.00015) & (std < 0.00025)), std  # 0.2 mm per axis
    assert 0.1 < float(np.sqrt(np.mean(np.square(angles)))) < 0.25  # 0.1 deg per axis, sqrt(3) total
    # one dropout a second of 50-400 ms: ~22% of frames missing, 10..35% allowed
    assert 0.10 < missing / 6000 < 0.35, missing
    a = MocapSim(StandInModel(), "mqtt://127.0.0.1:1", seed=3, dropout_rate_hz=1.0)
    b = MocapSim(StandInModel(), "mqtt://127.0.0.1:1", seed=3, dropout_rate_hz=1.0)
    frames_a = [a.sample(1000.0 + k * 0.01) for k in range(500)]
    assert frames_a == [b.sample(1000.0 + k * 0.01) for k in range(500)]  # same seed, same run
    exact = MocapSim(m, "mqtt://127.0.0.1:1", noise=False, dropouts=False)
    assert exact.sample(5.0)["uav"] == sim.true_poses()["uav"]


def test_sim_frames_carry_status_changes():
    sim = MocapSim(StandInModel(), "mqtt://127.0.0.1:1", noise=False, seed=1, dropout_rate_hz=2.0)
    status: list[tuple[float, str, bytes]] = []
    poses = 0
    for k in range(3000):
        for topic, payload, qos, retain in sim.frame_messages(2000.0 + k * 0.01):
            if topic.endswith("/status"):
                assert qos == 1 and retain
                status.append((2000.0 + k * 0.01, topic, payload))
            else:
                assert topic in ("mocap/uav1/uav/pose", "mocap/uav1/tip/pose") and qos == 0
                assert json.loads(payload)["t"] == pytest.approx(2000.0 + k * 0.01)
                poses += 1
    lost = [s for s in status if s[2] == b"lost"]
    assert lost and sim.lost_events == len(lost)
    assert status[0][2] == b"tracking"
    assert poses + sim.dropped == 2 * 3000


async def test_sim_to_groundstation_alpha_matches_the_model(embedded_broker):
    """MocapSim -> broker -> MQTT link -> mocap service: alpha within a degree of the model's."""
    from groundstation.sim.dynamics import FullModel

    model = FullModel(payload_kg=2.0, start="air")
    model.set_fan(np.array([6.0, -4.0]), gust_n=3.0, gust_hz=0.7, seed=1)
    for _ in range(200):
        model.step(0.005)
    sim = MocapSim(model, embedded_broker.url, rate_hz=100, noise=False, dropouts=False)
    pairs: list[tuple[np.ndarray, tuple[float, float]]] = []
    async with station(["groundstation.mqtt", MOCAP], mqtt=embedded_broker.url) as gs:
        gs.bus.listen("tip/state", lambda _t, tip: pairs.append((model.alpha.copy(), tip.alpha)))

        async def physics() -> None:
            while True:
                for _ in range(2):
                    model.step(0.005)
                await asyncio.sleep(0.01)

        task = asyncio.create_task(physics())
        await sim.start()
        try:
            await wait_for(lambda: len(pairs) >= 100, 8.0)
        finally:
            await sim.stop()
            task.cancel()
        s = await api_state(gs)
    errs = [max(abs(a[0] - b[0]), abs(a[1] - b[1])) for a, b in pairs]
    swing = max(max(abs(a[0]), abs(a[1])) for a, _ in pairs)
    assert swing > math.radians(2), "the fan should swing the tip for a meaningful test"
    # the model moves between a pose's sampling and our read-out: compare within a degree
    assert np.percentile(errs, 95) < math.radians(1.0), max(errs)
    assert s["vehicle"]["position_source"] == "mocap"
    assert s["links"]["mocap"]["up"] is True


# ------------------------------------------------------------------ end to end to a MAVLink peer


class PlainPeer(asyncio.DatagramProtocol):
    """A plain pymavlink autopilot: heartbeats out, every message in, on loopback UDP."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.vision: list[tuple[float, Any]] = []
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "VISION_POSITION_ESTIMATE":
                self.vision.append((time.monotonic(), m))

    def heartbeat(self) -> None:
        assert self.transport is not None
        hb = self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       81, 5, mavlink.MAV_STATE_ACTIVE)
        self.transport.sendto(hb.pack(self.mav))


async def test_mocap_to_autopilot_end_to_end_to_a_pymavlink_peer():
    async with station(["groundstation.vehicle", MOCAP], mocap_to_autopilot=True) as gs:
        svc = gs.services["vehicle"]
        await asyncio.wait_for(svc.ready.wait(), 3)
        port = svc.link.local_address[1]
        loop = asyncio.get_running_loop()
        _, peer = await loop.create_datagram_endpoint(PlainPeer, remote_addr=("127.0.0.1", port))
        try:
            async def beat() -> None:
                while True:
                    peer.heartbeat()
                    await asyncio.sleep(0.1)

            beating = asyncio.create_task(beat())
            await wait_for(lambda: gs.bus.latest("vehicle/heartbeat") is not None, 3.0)
            q = quat_from_euler(0.1, 0.2, math.radians(30))  # FLU: roll right down, nose down
            t0 = time.time()
            start = time.monotonic()
            i = 0
            while time.monotonic() - start < 1.5:
                gs.bus.publish("mocap/uav", pose("uav", t0 + i * 0.01, (1.0, 2.0, 3.0), q))
                i += 1
                await asyncio.sleep(0.01 - (time.monotonic() - start) % 0.01)
            await asyncio.sleep(0.1)
            beating.cancel()
        finally:
            peer.transport.close()  # type: ignore[union-attr]
    got = [m for t, m in peer.vision if t - start > 0.5]  # the steady second
    span = peer.vision[-1][0] - peer.vision[0][0] if len(peer.vision) > 1 else 0.0
    rate = (len(peer.vision) - 1) / span if span else 0.0
    assert rate >= 30, rate
    m = got[-1]
    # ENU (1, 2, 3) -> NED (2, 1, -3); FLU roll 0.1, pitch 0.2 (nose down), yaw 30 deg CCW from
    # east -> FRD roll 0.1, pitch -0.2 (nose up positive), yaw 60 deg clockwise from north
    assert (m.x, m.y, m.z) == pytest.approx((2.0, 1.0, -3.0), abs=1e-5)
    assert (m.roll, m.pitch, m.yaw) == pytest.approx((0.1, -0.2, math.radians(60)), abs=1e-4)
    assert abs(m.usec / 1e6 - time.time()) < 10.0  # the pose's own Unix time, microseconds


def test_stand_in_model_is_consistent_with_frames():
    # the stand-in's link direction gives back its alpha with the frames definition
    from groundstation.devices.frames import alpha_from_poses

    m = StandInModel()
    m.step(0.4)
    a = alpha_from_poses(tuple(m.position), tuple(m.uav_quaternion()), tuple(m.tip_position()))
    assert a == pytest.approx(tuple(m.alpha), abs=1e-12)
    # pitch -0.03 is nose up: the body's forward axis points above the horizon
    assert quat_rotate(tuple(m.uav_quaternion()), (1.0, 0.0, 0.0))[2] > 0


async def test_simulated_optitrack_becomes_the_simulated_autopilots_position_source(embedded_broker):
    """The whole loop: MocapSim -> MQTT -> ground station -> MAVLink -> simulated ArduPilot."""
    from groundstation.sim.aircraft import AircraftEndpoint
    from groundstation.sim.dynamics import FullModel

    model = FullModel(payload_kg=2.0, start="air")
    async with station(["groundstation.vehicle", "groundstation.mqtt", MOCAP],
                       mqtt=embedded_broker.url, mocap_to_autopilot=True) as gs:
        svc = gs.services["vehicle"]
        await asyncio.wait_for(svc.ready.wait(), 3)
        aircraft = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{svc.link.local_address[1]}",
                                    step_model=True)
        await aircraft.start()
        sim = MocapSim(model, embedded_broker.url, noise=False, dropouts=False)
        try:
            await wait_for(lambda: gs.bus.latest("vehicle/heartbeat") is not None, 5.0)
            await sim.start()
            await wait_for(lambda: aircraft.position_source == "vision", 5.0)
            await sim.stop()  # the OptiTrack goes dark
            await wait_for(lambda: gs.alarms.is_active("mocap.uav.lost"), 1.0)
            alarm = next(a for a in gs.alarms.listed() if a.id == "mocap.uav.lost")
            await wait_for(lambda: aircraft.position_source == "gps", 3.0)
        finally:
            await sim.stop()
            await aircraft.stop()
    assert alarm.severity == "critical"
