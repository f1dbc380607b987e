"""The mission client against a live ground station on ephemeral ports.

The station runs the real API layer (`/api/state`, the vehicle and teleop routes, the scheduler)
and the real dashboard service, whose `WS /ws` feeds `stream()`, `wait_for` and the typed
streams; a stand-in vehicle, VSL node and marker handler answer on its bus (the aircraft cannot
run here), and stand-in routes cover the recorder's start/stop answers. The vehicle actions go
through the real routes (`POST /api/vehicle/takeoff|land|rtl|hold|kill`) to the stand-in's bus
handlers.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import math
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse

from groundstation.api.common import get_gs, require_token, result_response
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
from groundstation.core.config import Config
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import (
    ArmCommand,
    Attitude,
    CommandResult,
    GotoCommand,
    Heartbeat,
    LeaderSample,
    LocalPosition,
    Marker,
    MarkerCommand,
    SetModeCommand,
    TeleopCommand,
    TeleopState,
    TipState,
    VslCommand,
    VslState,
)

TOKEN = "s3cret-token-of-20-chars"


@dataclass
class FakeAircraft:
    """Stand-in vehicle + VSL node on the bus: modes, arming, GUIDED goto, a VSL ramp."""

    gs: GroundStation
    mode: str = "LOITER"
    armed: bool = False
    pos: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    target: list[float] | None = None
    sigma: float = 0.0
    sigma_target: float = 0.0
    vsl_rate: float = 4.0  # 1/s: a fast VSL, so tests stay short
    prearm_fail: str | None = None
    vsl_stuck: bool = False
    vsl_silent: bool = False
    mode_no_ack: bool = False
    last_cmd: str | None = None
    teleop: list[str] = field(default_factory=list)
    markers: list[str] = field(default_factory=list)
    leader: list[tuple[float, ...]] = field(default_factory=list)
    recording: str | None = None
    actions: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    action_answer: str = "accepted"

    def install(self) -> None:
        bus = self.gs.bus
        self.mav = self.gs.links.add(LinkMonitor("mavlink", 0.5))
        self.vsl = self.gs.links.add(LinkMonitor("vsl", 0.3))
        bus.handle("cmd/vehicle/mode", self.on_mode)
        bus.handle("cmd/vehicle/arm", self.on_arm)
        bus.handle("cmd/vehicle/goto", self.on_goto)
        bus.handle("cmd/vsl", self.on_vsl)
        bus.handle("cmd/teleop", self.on_teleop)
        bus.handle("cmd/marker", self.on_marker)
        bus.handle("cmd/teleop/virtual_leader", self.on_virtual)
        for name in ("takeoff", "land", "rtl", "hold", "kill"):
            bus.handle(f"cmd/vehicle/{name}", self._action(name))
        self.gs.supervisor.start("fake-aircraft", self.run)

    def _action(self, name: str) -> Callable[[Any], Awaitable[CommandResult]]:
        """A flight action as the real routes send it on the bus, answered as `action_answer` says."""

        async def on_action(cmd: Any) -> CommandResult:
            body = {"alt_m": cmd.alt_m} if name == "takeoff" else (
                {"confirm": cmd.confirm} if name == "kill" else {})
            self.actions.append((name, body))
            if self.action_answer == "refused":
                return CommandResult(False, "refused", f"{name}: not armed")
            if self.action_answer == "timeout":
                return CommandResult(False, "timeout", f"no COMMAND_ACK for {name}")
            if name == "takeoff":
                self.mode, self.armed, self.target = "GUIDED", True, [self.pos[0], self.pos[1], float(cmd.alt_m)]
            elif name == "land":
                self.mode, self.armed = "LAND", False
            elif name == "kill":
                self.armed = False
            return CommandResult(True, "accepted", name)

        return on_action

    async def on_mode(self, c: SetModeCommand) -> CommandResult:
        if self.mode_no_ack:
            return CommandResult(False, "timeout", "no COMMAND_ACK for SET_MODE within 1.5 s")
        if c.mode not in ("LOITER", "GUIDED", "LAND", "STABILIZE"):
            return CommandResult(False, "refused", f"unknown mode {c.mode}")
        self.mode = c.mode
        return CommandResult(True, "accepted", f"mode {c.mode}")

    async def on_arm(self, c: ArmCommand) -> CommandResult:
        if c.arm and self.prearm_fail:
            return CommandResult(False, "refused", f"MAV_RESULT_FAILED: {self.prearm_fail}")
        self.armed = c.arm
        return CommandResult(True, "accepted", "armed" if c.arm else "disarmed")

    async def on_goto(self, c: GotoCommand) -> CommandResult:
        if self.mode != "GUIDED":
            return CommandResult(False, "refused", f"goto needs GUIDED (mode is {self.mode})")
        self.target = [c.x, c.y, c.z]
        return CommandResult(True, "accepted", "target set")

    async def on_vsl(self, c: VslCommand) -> CommandResult:
        self.sigma_target = 1.0 if c.mode == "rigid" else 0.0 if c.mode == "flexible" else float(c.sigma or 0)
        self.last_cmd = c.id or f"fake-{time.monotonic_ns()}"  # the stiffness service names it
        return CommandResult(True, "accepted", id=self.last_cmd)

    async def on_teleop(self, c: TeleopCommand) -> CommandResult:
        self.teleop.append(c.action)
        state = {"enable": "tracking", "disable": "disabled", "estop": "estop"}[c.action]
        self.gs.bus.publish("teleop/state", TeleopState(time.time(), state))  # type: ignore[arg-type]
        return CommandResult(True, "accepted", state)

    async def on_virtual(self, sample: LeaderSample) -> CommandResult:
        self.leader.append(sample.q_left + sample.q_right)
        return CommandResult(True, "accepted")

    async def on_marker(self, c: MarkerCommand) -> CommandResult:
        self.markers.append(c.text)
        self.gs.bus.publish("marker", Marker(time.time(), c.text))
        return CommandResult(True, "accepted")

    async def run(self) -> None:
        dt = 0.02
        while True:
            t = time.time()
            if self.target is not None and self.mode == "GUIDED":
                d = [b - a for a, b in zip(self.pos, self.target, strict=True)]
                n = math.sqrt(sum(x * x for x in d))
                step = min(n, 10.0 * dt)
                if n > 0:
                    self.pos = [a + step * x / n for a, x in zip(self.pos, d, strict=True)]
            self.gs.bus.publish("vehicle/heartbeat", Heartbeat(t, self.mode, 0, self.armed, 4, 2, 3, 1, 1))
            self.gs.bus.publish("vehicle/local_position", LocalPosition(t, *self.pos, 0.0, 0.0, 0.0))
            self.gs.bus.publish("vehicle/attitude", Attitude(t, 0.1, -0.05, 1.5, 0.0, 0.0, 0.0))
            self.gs.bus.publish("tip/state", TipState(t, (self.pos[0], self.pos[1], self.pos[2] - 1.0),
                                                      (0.02, -0.01)))
            self.mav.rx()
            if not self.vsl_stuck:
                e = self.sigma_target - self.sigma
                self.sigma += max(-self.vsl_rate * dt, min(self.vsl_rate * dt, e))
            if not self.vsl_silent:
                self.gs.bus.publish("vsl/state", VslState(
                    t, self.sigma_target, self.sigma, 0, 0, 20.0, abs(self.sigma_target - self.sigma) > 0.01,
                    None, self.last_cmd))
                self.vsl.rx()
            await asyncio.sleep(dt)


def standin_router() -> APIRouter:
    """Routes whose owners have not written them yet (docs/interfaces.md)."""
    r = APIRouter()
    if importlib.util.find_spec("groundstation.vsl.routes") is None:
        @r.post("/api/vsl/stiffness", dependencies=[Depends(require_token)], status_code=202)
        async def stiffness(body: dict[str, Any], request: Request) -> JSONResponse:
            mode, sigma = body.get("mode"), body.get("sigma")
            if (mode not in (None, "rigid", "flexible") or (mode is None) == (sigma is None)
                    or (sigma is not None and not (isinstance(sigma, int | float) and 0 <= sigma <= 1))):
                return JSONResponse({"detail": "body must be {mode: rigid|flexible} or {sigma: 0..1}"}, 422)
            cmd = VslCommand(id=f"c{time.monotonic_ns()}", t=time.time(), mode=mode, sigma=sigma)
            return result_response(await get_gs(request).bus.request("cmd/vsl", cmd), 202)

    @r.post("/api/record/start", dependencies=[Depends(require_token)])
    async def rec_start(body: dict[str, Any], request: Request) -> JSONResponse:
        fake = request.app.state.fake
        if fake.recording:
            return JSONResponse({"ok": False, "status": "refused",
                                 "detail": f"already recording to {fake.recording}"}, 409)
        fake.recording = body.get("path") or "/tmp/auto.mcap"
        return JSONResponse({"ok": True, "status": "accepted", "path": fake.recording})

    @r.post("/api/record/stop", dependencies=[Depends(require_token)])
    async def rec_stop(request: Request) -> JSONResponse:
        request.app.state.fake.recording = None
        return JSONResponse({"ok": True, "status": "accepted"})

    @r.post("/api/record/marker", dependencies=[Depends(require_token)])
    async def marker(body: dict[str, Any], request: Request) -> JSONResponse:
        res = await get_gs(request).bus.request("cmd/marker", MarkerCommand(str(body.get("text", ""))))
        return result_response(res)

    return r


@contextlib.asynccontextmanager
async def station(token: str | None = None, ws: bool = True) -> AsyncIterator[tuple[GroundStation, FakeAircraft, str]]:
    from groundstation.teleop import routes as teleop_api
    from groundstation.vehicle import routes as vehicle_api

    services = ["groundstation.scheduler"] + (["groundstation.dashboard"] if ws else [])
    gs = GroundStation(Config(http="127.0.0.1:0", token=token), services=services)
    fake = FakeAircraft(gs)
    fake.install()
    gs.add_router(vehicle_api.router)
    gs.add_router(teleop_api.router)
    if importlib.util.find_spec("groundstation.vsl.routes") is not None:
        from groundstation.vsl import routes as vsl_api

        gs.add_router(vsl_api.router)
    gs.add_router(standin_router())
    await gs.start()
    gs.http_server.config.app.state.fake = fake
    try:
        yield gs, fake, f"http://127.0.0.1:{gs.http_port}"
    finally:
        await gs.stop()


@pytest.fixture
async def live() -> AsyncIterator[tuple[GroundStation, FakeAircraft, str]]:
    async with station() as s:
        yield s


# ---------------------------------------------------------------- every call


async def test_state_and_stream(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        s = await c.state()
        assert s["vehicle_id"] == "uav1" and "scheduler" in s
        frames = []
        async for f in c.stream():
            frames.append(f)
            if len(frames) == 3:
                break
        # the snapshots themselves, not the WS envelopes ({"type": "hello"}, {"type": "frame"})
        assert all("type" not in f and f["vsl"]["sigma"] is not None for f in frames)
        assert frames[-1]["t"] > frames[0]["t"] and frames[0]["vehicle"]["mode"] == "LOITER"
        raw = []
        async for f in c.frames():  # the envelopes, for who wants the fast series too
            raw.append(f)
            if len(raw) == 2:
                break
        assert raw[0]["type"] == "frame" and raw[1]["seq"] > raw[0]["seq"] and "att" in raw[0]["series"]


async def test_stream_without_websocket_polls() -> None:
    async with station(ws=False) as (_, _, url), connect(url) as c:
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
        assert att.roll == pytest.approx(0.1)
        assert await c.wait_for(lambda s: s["vsl"]["sigma"] is not None, timeout=5)


class _CountingClient(Client):
    """Counts `GET /api/state` calls, to tell a WebSocket wait from a polled one."""

    polls = 0

    async def state(self):  # type: ignore[no-untyped-def]
        self.polls += 1
        return await super().state()


async def test_wait_for_rides_the_websocket(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    c = _CountingClient(url)
    try:
        await c.vsl.set("rigid", timeout=5)
        await c.wait_for(lambda s: s["vsl"]["sigma"] > 0.95, timeout=5)
        assert c.polls == 0  # every snapshot came over WS /ws
        with pytest.raises(Timeout, match="never"):
            await c.wait_for(lambda s: False, timeout=0.3, what="never")
    finally:
        await c.aclose()
    async with station(ws=False) as (_, _, url2):
        c2 = _CountingClient(url2, poll_s=0.02)
        try:
            await c2.wait_for(lambda s: s["vsl"]["sigma"] is not None, timeout=5)
            assert c2.polls >= 1  # no WebSocket: polled
        finally:
            await c2.aclose()


async def test_typed_streams(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        atts = []
        async for att in c.telemetry.attitude():
            atts.append(att)
            if len(atts) == 6:
                break
        assert all(a.roll == pytest.approx(0.1) and a.yaw == pytest.approx(1.5) for a in atts)
        assert [a.t for a in atts] == sorted(a.t for a in atts) and len({a.t for a in atts}) == 6
        await c.vehicle.set_mode("GUIDED")
        await c.vehicle.goto(0.5, 0.0, 1.0, wait=False)
        async for p in c.telemetry.position_local():  # ENU m (position() is MAVSDK's lat/lon)
            if p.z is not None and p.z > 0.9:
                break
        async for tip in c.telemetry.tip():
            assert tip.alpha == (pytest.approx(0.02), pytest.approx(-0.01))
            assert tip.position[2] == pytest.approx(p.z - 1.0, abs=0.3)  # type: ignore[operator]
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
            assert links["leader"].detail == "not configured"
            break
        async for mode in c.telemetry.flight_mode():
            assert mode == "GUIDED"
            break


async def test_vehicle_actions(live) -> None:  # type: ignore[no-untyped-def]
    """The client's flight actions through the real routes to the stand-in's bus handlers."""
    gs, fake, url = live
    async with connect(url) as c:
        await c.vehicle.takeoff(1.5, tolerance=0.05, timeout=5)
        assert fake.actions[-1] == ("takeoff", {"alt_m": 1.5})
        assert abs(fake.pos[2] - 1.5) <= 0.05  # waited for the climb
        await c.vehicle.hold()
        await c.vehicle.rtl()
        await c.vehicle.land(wait=True, timeout=5)
        assert [a for a, _ in fake.actions] == ["takeoff", "hold", "rtl", "land"]
        fake.action_answer = "refused"
        with pytest.raises(Refused, match="not armed") as ei:
            await c.vehicle.hold()
        assert ei.value.call == "POST /api/vehicle/hold"
        fake.action_answer = "timeout"
        with pytest.raises(Timeout, match="COMMAND_ACK"):
            await c.vehicle.rtl()
        fake.action_answer = "accepted"
        for bad in (0.0, -1.0, math.nan):
            with pytest.raises(InvalidRequest):
                await c.vehicle.takeoff(bad)
        with pytest.raises(InvalidRequest, match="alt_m"):  # the route's own range check
            await c.vehicle.takeoff(500.0, wait=False)
        n = len(fake.actions)
        fake.armed = True
        for confirm in (False, None, 1, "yes"):
            with pytest.raises(ValueError, match="confirm=True"):
                await c.vehicle.kill(confirm=confirm)  # type: ignore[arg-type]
        assert len(fake.actions) == n and fake.armed  # nothing was sent
        await c.vehicle.kill(confirm=True)
        assert fake.actions[-1] == ("kill", {"confirm": True}) and not fake.armed


async def test_vsl_set_waits_for_measured_sigma(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        res = await c.vsl.set("rigid", timeout=5)
        assert res["sigma"] == pytest.approx(1.0, abs=0.05) and res["id"]
        assert fake.sigma > 0.95  # the measured value, not just the target, got there
        assert res["elapsed_s"] > 0.15  # a 4/s ramp from 0 cannot be instant
        await c.vsl.set(0.4, timeout=5, tolerance=0.02)
        assert abs(await c.vsl.sigma() - 0.4) <= 0.03  # type: ignore[operator]
        res = await c.vsl.set("flexible", wait=False)
        assert res["sigma"] is None and fake.sigma_target == 0.0


async def test_vehicle_mode_arm_goto_disarm(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        await c.vehicle.set_mode("guided")
        assert (await c.state())["vehicle"]["mode"] == "GUIDED"
        await c.vehicle.arm()
        assert fake.armed
        await c.vehicle.goto(1.0, 2.0, 1.5, tolerance=0.05, timeout=5)
        assert math.dist(await c.vehicle.position() or [], [1.0, 2.0, 1.5]) <= 0.05
        await c.vehicle.disarm()
        assert not fake.armed


async def test_teleop_record_phase(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        await c.teleop.enable()
        await c.teleop.disable()
        await c.teleop.estop()
        assert fake.teleop == ["enable", "disable", "estop"]
        await c.record.marker("box lifted")
        seen: list[str] = []
        c.on_phase = lambda name, t: seen.append(name)
        await c.phase("pickup")
        assert fake.markers == ["box lifted", "phase: pickup"] and seen == ["pickup"]
        st = await c.wait_for(lambda s: s["teleop"]["state"] == "estop", timeout=2)
        assert st["teleop"]["state"] == "estop"
        await c.teleop.leader([0.1, 0.2, 0.3, 0.4], [0.5, 0.6, 0.7, 0.8])
        assert fake.leader == [(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)]
        with pytest.raises(InvalidRequest):
            await c.teleop.leader([0.1, 0.2, 0.3], [0.5, 0.6, 0.7, 0.8])
        assert (await c.record.start("/tmp/x.mcap"))["path"] == "/tmp/x.mcap"
        with pytest.raises(Refused, match="already recording"):
            await c.record.start()
        await c.record.stop()
        assert fake.recording is None


async def test_scheduler_calls(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        st = await c.scheduler.enable("phase", min_dwell_s=0.0)
        assert st["enabled"] and st["policy"] == "phase"
        await c.scheduler.set_targets([{"kind": "pickup", "x": 5, "y": 5, "radius_m": 1}])
        await c.scheduler.set_phase("pickup")
        await c.wait_for(lambda s: s["vsl"]["sigma_target"] == 1.0, timeout=3)
        assert (await c.scheduler.status())["history"][-1]["mode"] == "rigid"
        await c.scheduler.disable()
        assert not (await c.scheduler.status())["enabled"]
        with pytest.raises(InvalidRequest):
            await c.scheduler.enable("random")


# ---------------------------------------------------------------- every failure


async def test_refused_says_why(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    fake.prearm_fail = "PreArm: Battery below minimum arming voltage"
    async with connect(url) as c:
        with pytest.raises(Refused, match="Battery below minimum") as ei:
            await c.vehicle.arm()
        assert ei.value.status_code == 409 and ei.value.call == "POST /api/vehicle/arm"
        with pytest.raises(Refused, match="needs GUIDED"):
            await c.vehicle.goto(1, 1, 1)


async def test_timeouts(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        fake.mode_no_ack = True
        with pytest.raises(Timeout, match="COMMAND_ACK") as ei:
            await c.vehicle.set_mode("GUIDED")
        assert ei.value.status_code == 504
        fake.vsl_stuck = True
        t0 = time.monotonic()
        with pytest.raises(Timeout, match="measured sigma 1"):
            await c.vsl.set("rigid", timeout=0.5)
        assert 0.4 < time.monotonic() - t0 < 3.0


async def test_unavailable(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    gs.bus.unhandle("cmd/teleop")
    async with connect(url) as c:
        with pytest.raises(Unavailable, match="no service handles cmd/teleop") as ei:
            await c.teleop.enable()
        assert ei.value.status_code == 503
        with pytest.raises(Unavailable, match="/api/sim/impact"):  # no scenario control here
            await c.sim.impact([1.0, 0.0, 0.0])
        assert await c.sim.online() is False


async def test_invalid_nothing_sent(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        await c.vehicle.set_mode("GUIDED")
        with pytest.raises(InvalidRequest, match="x"):
            await c.vehicle.goto(1000.0, 0.0, 1.0)  # the route's range check
        assert fake.target is None
        for bad in (1.5, -0.1, math.nan, "wobbly"):
            with pytest.raises(InvalidRequest):
                await c.vsl.set(bad)  # type: ignore[arg-type]
        with pytest.raises(InvalidRequest):
            await c.vehicle.goto(math.inf, 0, 1)
        assert fake.last_cmd is None
        with pytest.raises(InvalidRequest):
            await c.sim.impact([1.0])


async def test_link_lost_during_a_wait(live) -> None:  # type: ignore[no-untyped-def]
    gs, fake, url = live
    async with connect(url) as c:
        await c.vsl.set("rigid", timeout=5)
        fake.vsl_stuck = True
        fake.vsl_silent = True  # the VSL node goes quiet mid-transition
        with pytest.raises(LinkLost, match="vsl link is down"):
            await c.vsl.set("flexible", timeout=5)


async def test_ground_station_gone() -> None:
    async with station() as (gs, fake, url):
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


async def test_auth() -> None:
    async with station(token=TOKEN) as (gs, fake, url):
        # with a token set, reading the state needs it too (docs/security.md): connect says so
        with pytest.raises(AuthError, match="bearer token") as ei:
            async with connect(url):
                pass
        assert ei.value.status_code == 401
        c = Client(url)
        with pytest.raises(AuthError, match="bearer token") as ei:
            await c.teleop.enable()
        assert ei.value.status_code == 401 and fake.teleop == []
        await c.aclose()
        with pytest.raises(AuthError):
            async with connect(url, token="wrong-token-xxxxxxxxxx"):
                pass
        async with connect(url, token=TOKEN) as c:
            await c.teleop.enable()
            assert fake.teleop == ["enable"]
    assert issubclass(AuthError, GroundStationError)
