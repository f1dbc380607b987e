"""The mission client against the real thing: a `groundstation run` with a `groundstation sim`
flying to it (the aircraft starts landed and disarmed in STABILIZE, the real VSL node on the
run's embedded broker, the simulated AC1 leader streaming), one pair for the module.

`stream()`, `wait_for` and the typed streams ride the run's `WS /ws`; the vehicle actions go
through the real routes to the simulated autopilot's COMMAND_ACKs; the VSL ramps at the
simulated hardware's own speed (about 8 s from flexible to rigid). A lost link is the simulator
stopped (SIGSTOP) and a missing COMMAND_ACK the same within the vehicle link's timeout (set to
10 s here, one 0.5 s attempt per command). The calls that need a station without a WebSocket,
without teleop or scenario control, or one that stops, use an in-process `GroundStation` (the
same services `run` builds) that reads the same simulator: its MAVLink on a second link, its
VSL node on the run's broker.

Where the old bus stand-in's values differ from the simulator's, the real ones are asserted
and the comment says so.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import time
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.client import (
    AuthError,
    Client,
    GroundStationError,
    InvalidRequest,
    LinkLost,
    Refused,
    Timeout,
    Unavailable,
    connect,
)
from groundstation.core import config
from tests.support.ports import free_udp_port
from tests.support.procs import GsProcess, Ports, SimProcess, http
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

TOKEN = "s3cret-token-of-20-chars"
VEHICLE = "cli"
FLY_S = 90.0  # generous: two cores shared by the whole team
RAMP_S = 40.0  # a full VSL transition is about 8 s on the simulated hardware
MAVLINK_CFG = "[mavlink]\nlink_timeout_s = 10.0\nack_timeout_s = 0.5\nretries = 1\n"


@dataclass
class Rig:
    gs: TokenGs
    sim: SimProcess
    mav2: int  # the simulator's second MAVLink link, for the in-process stations
    mqtt: str
    tmp: Path

    @property
    def url(self) -> str:
        return self.gs.base

    def state(self) -> dict[str, Any]:
        return self.gs.state()


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    tmp: Path = tmp_path_factory.mktemp("client")
    (tmp / "token").write_text(TOKEN)
    p, mav2 = Ports(), free_udp_port()
    gs = TokenGs(p, tmp, vehicle=VEHICLE, config=MAVLINK_CFG, cwd=tmp,
                 extra=["--token-file", str(tmp / "token")])
    mqtt = f"mqtt://127.0.0.1:{p.mqtt}"
    sim = SimProcess(p, tmp, mqtt, vehicle=VEHICLE, cwd=tmp,
                     extra=["--start", "ground", "--mavlink", f"udpout:127.0.0.1:{mav2}"])
    r = Rig(gs, sim, mav2, mqtt, tmp)
    try:
        gs.start()
        sim.start()
        wait_until(lambda: ready(state_with_token(r)), FLY_S, "the simulated vehicle, VSL and leader")
        yield r
    finally:
        sim.stop()
        gs.stop()


class TokenGs(GsProcess):
    """`groundstation run` with the module's token: its reads need it too."""

    def state(self) -> dict[str, Any]:
        if not self.alive():
            raise AssertionError(f"the ground station died:\n{self.output()[-3000:]}")
        code, s = http("GET", self.base + "/api/state", timeout=5,
                       headers={"authorization": f"Bearer {TOKEN}"})
        assert code == 200, (code, s)
        return s  # type: ignore[no-any-return]


def state_with_token(r: Rig) -> dict[str, Any]:
    return r.gs.state()


def marker_texts(path: str) -> list[bytes]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.data for _s, ch, m in make_reader(f).iter_messages() if "marker" in ch.topic]


def ready(s: dict[str, Any]) -> bool:
    return bool(s and s["vehicle"]["connected"] and s["vehicle"]["position"] is not None
                and s["vsl"]["sigma"] is not None and s["teleop"]["leader"] is not None)


@contextlib.contextmanager
def frozen(r: Rig) -> Iterator[None]:
    """The simulator stopped (SIGSTOP: its sockets open, nothing answers), then resumed and back."""
    os.kill(r.sim.pid, signal.SIGSTOP)
    try:
        yield
    finally:
        os.kill(r.sim.pid, signal.SIGCONT)
    wait_until(lambda: ready(state_with_token(r)) and state_with_token(r)["links"]["vsl"]["up"],
               FLY_S, "the simulator back")


@contextlib.asynccontextmanager
async def station(r: Rig, token: str | None = None) -> AsyncIterator[tuple[GroundStation, str]]:
    """An in-process ground station without the dashboard (no `WS /ws`), teleop or scenario
    control, reading the module's simulator; its teleop routes are there, with nobody behind."""
    from groundstation.teleop import routes as teleop_api

    cfg = config.load(env={}, overrides={
        "mavlink": f"udpin:127.0.0.1:{r.mav2}", "mqtt": r.mqtt, "vehicle": VEHICLE,
        "http": "127.0.0.1:0"})
    cfg.token = token
    gs = GroundStation(cfg, services=["groundstation.vehicle", "groundstation.mqtt", "groundstation.vsl",
                                      "groundstation.mocap", "groundstation.scheduler"])
    gs.add_router(teleop_api.router)
    await gs.start()
    try:
        yield gs, f"http://127.0.0.1:{gs.http_port}"
    finally:
        await gs.stop()


async def at_sigma(c: Client, sigma: float | str) -> None:
    await c.vsl.set(sigma, timeout=RAMP_S)  # type: ignore[arg-type]


async def landed(c: Client) -> None:
    """Back on the ground, disarmed, in STABILIZE (where the module's aircraft started)."""
    s = await c.state()
    if s["vehicle"]["armed"]:
        await c.vehicle.land(wait=True, timeout=FLY_S)
        await c.wait_for(lambda s: not s["vehicle"]["armed"], timeout=FLY_S, what="disarmed")
    await c.vehicle.set_mode("STABILIZE")


@pytest.fixture
async def live(rig: Rig) -> AsyncIterator[tuple[Rig, Client]]:
    async with connect(rig.url, token=TOKEN) as c:
        yield rig, c


# ---------------------------------------------------------------- every call


async def test_state_and_stream(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    s = await c.state()
    assert s["vehicle_id"] == VEHICLE and "scheduler" in s  # the run's --vehicle (the stand-in's uav1)
    frames = []
    async for f in c.stream():
        frames.append(f)
        if len(frames) == 3:
            break
    # the snapshots themselves, not the WS envelopes ({"type": "hello"}, {"type": "frame"})
    assert all("type" not in f and f["vsl"]["sigma"] is not None for f in frames)
    # the simulator's own mode (the stand-in started in LOITER; the landed sim is in STABILIZE)
    assert frames[-1]["t"] > frames[0]["t"] and frames[0]["vehicle"]["mode"] == s["vehicle"]["mode"]
    raw = []
    async for f in c.frames():  # the envelopes, for who wants the fast series too
        raw.append(f)
        if len(raw) == 2:
            break
    assert raw[0]["type"] == "frame" and raw[1]["seq"] > raw[0]["seq"] and "att" in raw[0]["series"]


async def test_stream_without_websocket_polls(rig: Rig) -> None:
    async with station(rig) as (_, url), connect(url) as c:
        await c.wait_for(lambda s: s["vehicle"]["connected"] and s["vehicle"]["attitude"], timeout=30)
        with pytest.raises(Unavailable, match="WS /ws"):
            async for _ in c.frames():
                pass
        n = 0
        async for f in c.stream(rate_hz=50):
            n += 1
            assert "vsl" in f
            if n == 2:
                break
        assert n == 2
        att = await anext(aiter(c.telemetry.attitude()))
        # the landed simulator's roll, as the station reports it (the stand-in sent 0.1 rad)
        assert att.roll == pytest.approx((await c.state())["vehicle"]["attitude"]["roll"], abs=0.02)
        assert await c.wait_for(lambda s: s["vsl"]["sigma"] is not None, timeout=30)


class _CountingClient(Client):
    """Counts `GET /api/state` calls, to tell a WebSocket wait from a polled one."""

    polls = 0

    async def state(self):  # type: ignore[no-untyped-def]
        self.polls += 1
        return await super().state()


async def test_wait_for_rides_the_websocket(rig: Rig) -> None:
    c = _CountingClient(rig.url, token=TOKEN)
    try:
        await c.vsl.set("rigid", timeout=RAMP_S)
        await c.wait_for(lambda s: s["vsl"]["sigma"] > 0.95, timeout=5)
        assert c.polls == 0  # every snapshot came over WS /ws
        with pytest.raises(Timeout, match="never"):
            await c.wait_for(lambda s: False, timeout=0.3, what="never")
    finally:
        await c.aclose()
    async with station(rig) as (_, url2):
        c2 = _CountingClient(url2, poll_s=0.02)
        try:
            await c2.wait_for(lambda s: s["vsl"]["sigma"] is not None, timeout=30)
            assert c2.polls >= 1  # no WebSocket: polled
        finally:
            await c2.aclose()


async def test_typed_streams(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await at_sigma(c, "flexible")
    yaw = (await c.state())["vehicle"]["attitude"]["yaw"]
    atts = []
    async for att in c.telemetry.attitude():
        atts.append(att)
        if len(atts) == 6:
            break
    # the landed simulator's attitude (the stand-in sent roll 0.1, yaw 1.5)
    assert all(a.roll == pytest.approx(0.0, abs=0.05) and a.yaw == pytest.approx(yaw, abs=0.05) for a in atts)
    assert [a.t for a in atts] == sorted(a.t for a in atts) and len({a.t for a in atts}) == 6
    await c.vehicle.set_mode("GUIDED")
    await c.vehicle.arm()
    await c.vehicle.takeoff(1.0, timeout=FLY_S)  # the simulator flies a goto only off the ground
    await c.vehicle.goto(0.5, 0.0, 1.0, wait=False)
    async for p in c.telemetry.position_local():  # ENU m (position() is MAVSDK's lat/lon)
        if p.z is not None and p.z > 0.9 and p.x is not None and p.x > 0.4:
            break
    async for tip in c.telemetry.tip():
        # the station's tip (mocap), as /api/state has it (the stand-in put it 1 m below)
        st = (await c.state())["vsl"]["tip"]
        assert len(tip.alpha) == 2 and all(math.isfinite(a) for a in tip.alpha)
        assert tip.position[2] == pytest.approx(st["position"][2], abs=0.3)
        break
    await c.vsl.set("rigid", wait=False)
    sigmas = []
    async for v in c.vsl.states():
        sigmas.append(v.sigma)
        assert v.sigma_target == 1.0 or len(sigmas) < 3
        if v.sigma is not None and v.sigma > 0.95:
            break
    assert sigmas == sorted(sigmas) and len(sigmas) >= 3  # every sample of the ramp, in order
    async for links in c.links():
        assert links["mavlink"].up and links["vsl"].up and links["vsl"].rx > 0
        assert links["leader"].up  # the simulator's AC1 leader streams (the stand-in had none)
        break
    async for mode in c.telemetry.flight_mode():
        assert mode == "GUIDED"
        break
    await landed(c)


async def test_vehicle_actions(live) -> None:  # type: ignore[no-untyped-def]
    """The client's flight actions through the real routes to the simulated autopilot."""
    rig, c = live
    await c.vehicle.set_mode("GUIDED")
    await c.vehicle.arm()
    await c.vehicle.takeoff(1.5, tolerance=0.1, timeout=FLY_S)
    s = await c.state()
    assert s["vehicle"]["mode"] == "GUIDED" and s["vehicle"]["armed"]
    assert abs(s["vehicle"]["position"][2] - 1.5) <= 0.2  # waited for the climb
    assert (await c.vehicle.hold())["mode"] == "BRAKE"  # ArduCopter's hold
    assert (await c.vehicle.rtl())["mode"] == "RTL"
    await c.vehicle.land(wait=True, timeout=FLY_S)
    assert (await c.state())["vehicle"]["mode"] == "LAND"
    await c.wait_for(lambda s: not s["vehicle"]["armed"], timeout=FLY_S, what="disarmed after landing")
    # a refusal with its reason: the simulated autopilot will not arm in LAND
    with pytest.raises(Refused, match="not armable") as ei:
        await c.vehicle.arm()
    assert ei.value.call == "POST /api/vehicle/arm"
    # nobody answers: the station's 504 (no COMMAND_ACK, or the heartbeat never shows RTL)
    with frozen(rig), pytest.raises(Timeout, match="COMMAND_ACK|heartbeat still shows") as et:
        await c.vehicle.rtl()
    assert et.value.status_code == 504
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(InvalidRequest):
            await c.vehicle.takeoff(bad)
    with pytest.raises(InvalidRequest, match="alt_m"):  # the route's own range check
        await c.vehicle.takeoff(500.0, wait=False)
    await c.vehicle.set_mode("STABILIZE")
    await c.vehicle.arm()
    assert (await c.state())["vehicle"]["armed"]
    for confirm in (False, None, 1, "yes"):
        with pytest.raises(ValueError, match="confirm=True"):
            await c.vehicle.kill(confirm=confirm)  # type: ignore[arg-type]
    assert (await c.state())["vehicle"]["armed"]  # nothing was sent
    await c.vehicle.kill(confirm=True)
    await c.wait_for(lambda s: not s["vehicle"]["armed"], timeout=10, what="disarmed by the kill")


async def test_vsl_set_waits_for_measured_sigma(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await at_sigma(c, "flexible")
    res = await c.vsl.set("rigid", timeout=RAMP_S)
    assert res["sigma"] == pytest.approx(1.0, abs=0.05) and res["id"]
    assert (await c.state())["vsl"]["sigma"] > 0.95  # the measured value, not just the target
    assert res["elapsed_s"] > 1.0  # the simulated VSL's ramp from 0 takes seconds (the stand-in's 0.25)
    await c.vsl.set(0.4, timeout=RAMP_S, tolerance=0.02)
    assert abs(await c.vsl.sigma() - 0.4) <= 0.03  # type: ignore[operator]
    res = await c.vsl.set("flexible", wait=False)
    assert res["sigma"] is None
    await c.wait_for(lambda s: s["vsl"]["sigma_target"] == 0.0, timeout=10)


async def test_vehicle_mode_arm_goto_disarm(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await c.vehicle.set_mode("guided")
    assert (await c.state())["vehicle"]["mode"] == "GUIDED"
    await c.vehicle.arm()
    assert (await c.state())["vehicle"]["armed"]
    await c.vehicle.takeoff(1.5, timeout=FLY_S)  # the simulator flies a goto only off the ground
    await c.vehicle.goto(1.0, 2.0, 1.5, tolerance=0.1, timeout=FLY_S)
    assert math.dist(await c.vehicle.position() or [], [1.0, 2.0, 1.5]) <= 0.2
    await c.vehicle.land(wait=True, timeout=FLY_S)
    await c.wait_for(lambda s: not s["vehicle"]["armed"], timeout=FLY_S, what="landed")
    await c.vehicle.set_mode("STABILIZE")
    await c.vehicle.arm()
    await c.vehicle.disarm()
    assert not (await c.state())["vehicle"]["armed"]


async def test_teleop_record_phase(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await c.teleop.enable()
    await c.wait_for(lambda s: s["teleop"]["state"] in ("aligning", "tracking"), timeout=10)
    await c.teleop.disable()
    await c.wait_for(lambda s: s["teleop"]["state"] == "disabled", timeout=10)
    await c.teleop.estop()
    st = await c.wait_for(lambda s: s["teleop"]["state"] == "estop", timeout=10)
    assert st["teleop"]["state"] == "estop"
    path = str(rig.tmp / "recordings" / "x.mcap")  # the API records only inside its folder
    res = await c.record.start(path)
    assert res["file"] == path and res["recording"]
    with pytest.raises(Refused, match="already recording"):
        await c.record.start()
    await c.record.marker("box lifted")
    seen: list[str] = []
    c.on_phase = lambda name, t: seen.append(name)
    await c.phase("pickup")
    assert seen == ["pickup"]
    # the virtual leader is taken once selected (the stand-in took it in any state): the
    # station's teleop state shows the sample
    await c.teleop.disable()
    await c.teleop.enable(source="virtual")
    await c.teleop.leader([0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8])
    got = await c.wait_for(lambda s: s["teleop"]["leader"] is not None
                           and s["teleop"]["leader"]["q_left"] == pytest.approx([0.1, 0.2, 0.3, 0.4]),
                           timeout=10, what="the virtual leader sample")
    assert got["teleop"]["leader"]["q_right"] == pytest.approx([0.5, 0.6, 0.7, 0.8])
    with pytest.raises(InvalidRequest):
        await c.teleop.leader([0.1, 0.2, 0.3], [0.5, 0.6, 0.7, 0.8])
    await c.teleop.disable()
    res = await c.record.stop()
    assert not (await c.state())["record"]["recording"]
    texts = marker_texts(path)  # both markers reached the recording (the stand-in kept a list)
    assert any(b"box lifted" in t for t in texts) and any(b"phase: pickup" in t for t in texts), texts


async def test_scheduler_calls(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await at_sigma(c, "flexible")
    st = await c.scheduler.enable("phase", min_dwell_s=0.0)
    assert st["enabled"] and st["policy"] == "phase"
    await c.scheduler.set_targets([{"kind": "pickup", "x": 5, "y": 5, "radius_m": 1}])
    await c.scheduler.set_phase("pickup")
    await c.wait_for(lambda s: s["vsl"]["sigma_target"] == 1.0, timeout=10)
    assert (await c.scheduler.status())["history"][-1]["mode"] == "rigid"
    await c.scheduler.disable()
    assert not (await c.scheduler.status())["enabled"]
    with pytest.raises(InvalidRequest):
        await c.scheduler.enable("random")


# ---------------------------------------------------------------- every failure


async def test_refused_says_why(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await c.vehicle.set_mode("LAND")  # the simulated autopilot's own refusal (the stand-in's PreArm)
    try:
        with pytest.raises(Refused, match="not armable") as ei:
            await c.vehicle.arm()
        assert ei.value.status_code == 409 and ei.value.call == "POST /api/vehicle/arm"
        with pytest.raises(Refused, match="needs GUIDED"):
            await c.vehicle.goto(1, 1, 1)
    finally:
        await c.vehicle.set_mode("STABILIZE")


async def test_timeouts(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    # the station's 504: no COMMAND_ACK, or the heartbeat never shows the mode
    with frozen(rig), pytest.raises(Timeout, match="COMMAND_ACK|heartbeat still shows") as ei:
        await c.vehicle.set_mode("GUIDED")
    assert ei.value.status_code == 504
    await at_sigma(c, "flexible")
    t0 = time.monotonic()
    with pytest.raises(Timeout, match="measured sigma 1"):  # the real ramp takes seconds
        await c.vsl.set("rigid", timeout=0.5)
    assert 0.4 < time.monotonic() - t0 < 3.0


async def test_unavailable(rig: Rig) -> None:
    # a station without the teleop service and without scenario control (the run has both)
    async with station(rig) as (_, url), connect(url) as c:
        with pytest.raises(Unavailable, match="no service handles cmd/teleop") as ei:
            await c.teleop.enable()
        assert ei.value.status_code == 503
        with pytest.raises(Unavailable, match="/api/sim/impact"):  # no scenario control here
            await c.sim.impact([1.0, 0.0, 0.0])
        assert await c.sim.online() is False
    async with connect(rig.url, token=TOKEN) as c:
        assert await c.sim.online() is True  # and the run beside the simulator has it


async def test_invalid_nothing_sent(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await c.vehicle.set_mode("GUIDED")
    before = await c.state()
    with pytest.raises(InvalidRequest, match="x"):
        await c.vehicle.goto(1000.0, 0.0, 1.0)  # the route's range check
    for bad in (1.5, -0.1, math.nan, "wobbly"):
        with pytest.raises(InvalidRequest):
            await c.vsl.set(bad)  # type: ignore[arg-type]
    with pytest.raises(InvalidRequest):
        await c.vehicle.goto(math.inf, 0, 1)
    after = await c.state()
    # nothing reached the aircraft: no stiffness command, still landed where it was
    assert after["vsl"]["last_cmd_id"] == before["vsl"]["last_cmd_id"]
    assert after["vsl"]["sigma_target"] == before["vsl"]["sigma_target"]
    assert not after["vehicle"]["armed"]
    assert math.dist(after["vehicle"]["position"], before["vehicle"]["position"]) < 0.05
    with pytest.raises(InvalidRequest):
        await c.sim.impact([1.0])
    await c.vehicle.set_mode("STABILIZE")


async def test_link_lost_during_a_wait(live) -> None:  # type: ignore[no-untyped-def]
    rig, c = live
    await at_sigma(c, "rigid")
    with frozen(rig), pytest.raises(LinkLost, match="vsl link is down"):  # the VSL node goes quiet
        await c.vsl.set("flexible", timeout=30)


async def test_ground_station_gone(rig: Rig) -> None:
    async with station(rig) as (gs, url):
        c = Client(url)
        await c.state()
        await gs.stop()
        # A fresh connection: the stopped server's keep-alive connections may linger in-process.
        c2 = Client(url)
        with pytest.raises(LinkLost, match="unreachable"):
            await c2.state()
        await c.aclose()
        await c2.aclose()
    with pytest.raises(LinkLost):
        async with connect(url):
            pass


async def test_auth(rig: Rig) -> None:
    url = rig.url  # the run has a token (--token-file)
    # with a token set, reading the state needs it too (docs/security.md): connect says so
    with pytest.raises(AuthError, match="bearer token") as ei:
        async with connect(url):
            pass
    assert ei.value.status_code == 401
    async with connect(url, token=TOKEN) as c:
        await c.teleop.disable()
        await c.wait_for(lambda s: s["teleop"]["state"] == "disabled", timeout=10)
    c = Client(url)
    with pytest.raises(AuthError, match="bearer token") as ei:
        await c.teleop.enable()
    await c.aclose()
    assert ei.value.status_code == 401
    assert state_with_token(rig)["teleop"]["state"] == "disabled"  # nothing was sent
    with pytest.raises(AuthError):
        async with connect(url, token="wrong-token-xxxxxxxxxx"):
            pass
    async with connect(url, token=TOKEN) as c:
        await c.teleop.enable()
        await c.wait_for(lambda s: s["teleop"]["state"] in ("aligning", "tracking"), timeout=10)
        await c.teleop.disable()
    assert issubclass(AuthError, GroundStationError)
