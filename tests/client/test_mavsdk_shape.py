"""The client in MAVSDK-Python's shape, driven against a real `groundstation run` + `groundstation
sim` (the aircraft starts landed and disarmed), never a stand-in: `System().connect`, the
telemetry streams in MAVSDK's units checked against the station's own `/api/state`, `set_rate_*`
reaching the autopilot, the param plugin, the flight actions with their `wait_*` helpers, and
every error the client maps, each from the real server's answer."""

from __future__ import annotations

import asyncio
import math
import statistics
import threading
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from groundstation.api.errors import NO_ROUTE
from groundstation.client import (
    AuthError,
    Client,
    EulerAngle,
    FixType,
    FlightMode,
    GroundStationError,
    InvalidRequest,
    LinkLost,
    NotFound,
    Position,
    Refused,
    System,
    Timeout,
    Unavailable,
    connect,
)
from groundstation.client.telemetry import euler_frd_deg
from tests.support.ports import free_tcp_port
from tests.support.procs import GsProcess, Ports, Process, SimProcess, http
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

TOKEN = "mavsdk-shape-token-0123456789"
FLY_S = 90.0  # generous: two cores shared by the whole team


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    tmp: Path = tmp_path_factory.mktemp("mavsdk")
    p = Ports()
    gs = GsProcess(p, tmp, vehicle="msd").start()
    sim = SimProcess(p, tmp, f"mqtt://127.0.0.1:{p.mqtt}", vehicle="msd",
                     extra=["--leader", "none", "--start", "ground"]).start()
    try:
        def ready() -> bool:
            v = gs.state()["vehicle"]
            return bool(v["connected"] and v["position"] and v.get("global_position") and v["gps"])

        wait_until(ready, 90, "the simulated vehicle with its global position")
        yield gs
    finally:
        sim.stop()
        gs.stop()


@pytest.fixture
async def drone(rig: GsProcess) -> AsyncIterator[System]:
    d = System()
    await d.connect(rig.base)
    try:
        yield d
    finally:
        await d.close()


def problem(e: GroundStationError) -> dict[str, Any]:
    """The server's problem document an error carries (every mapped error has one)."""
    assert e.problem is not None, e
    return e.problem


async def first(gen: Any) -> Any:
    try:
        return await anext(gen)
    finally:
        await gen.aclose()


# ------------------------------------------------------------------ connecting


async def test_system_connects_and_reports_the_connection(rig: GsProcess) -> None:
    d = System()
    await d.connect(system_address=rig.base)
    try:
        assert (await first(d.core.connection_state())).is_connected is True
    finally:
        await d.close()
    # a MAVLink address is refused with the fix, nothing is opened
    with pytest.raises(InvalidRequest, match="HTTP API") as exc:
        await System().connect("udpin://0.0.0.0:14540")
    assert isinstance(exc.value, ValueError)
    # nothing at the address: LinkLost
    with pytest.raises(LinkLost):
        await System().connect(f"http://127.0.0.1:{free_tcp_port()}")
    # our connect() is kept, with the same plugins on it
    async with connect(rig.base) as gs:
        assert isinstance(gs, Client) and (await first(gs.telemetry.armed())) is False


# ------------------------------------------------------------------ telemetry, against /api/state


async def test_position_is_global_position_int_and_position_local_is_enu(drone: System,
                                                                         rig: GsProcess) -> None:
    pos = await first(drone.telemetry.position())
    g = rig.state()["vehicle"]["global_position"]
    assert isinstance(pos, Position)
    assert pos.latitude_deg == pytest.approx(g["lat_deg"], abs=1e-6)
    assert pos.longitude_deg == pytest.approx(g["lon_deg"], abs=1e-6)
    assert pos.absolute_altitude_m == pytest.approx(g["alt_m"], abs=0.5)
    assert pos.relative_altitude_m == pytest.approx(0.0, abs=0.3)  # landed, at home
    assert -90 < pos.latitude_deg < 90 and abs(pos.latitude_deg) > 1  # degrees, not ENU metres
    local = await first(drone.telemetry.position_local())
    assert local.z == pytest.approx(pos.relative_altitude_m, abs=0.3)
    assert str(pos).startswith("Position: [latitude_deg: ")  # MAVSDK's print format


async def test_attitude_euler_is_frd_degrees_and_attitude_enu_is_flu_radians(drone: System,
                                                                              rig: GsProcess) -> None:
    e = await first(drone.telemetry.attitude_euler())
    enu = await first(drone.telemetry.attitude_enu())
    assert isinstance(e, EulerAngle) and enu.yaw is not None
    r, p, y = euler_frd_deg(enu.roll or 0.0, enu.pitch or 0.0, enu.yaw)
    assert (e.roll_deg, e.pitch_deg) == pytest.approx((r, p), abs=1.0)
    assert math.cos(math.radians(e.yaw_deg - y)) > math.cos(math.radians(2.0))
    # independently: the station's pilot row is heading 0-360 clockwise from north (FRD/NED)
    pilot = rig.state()["vehicle"].get("pilot") or {}
    if pilot.get("heading_deg") is not None:
        assert math.cos(math.radians(e.yaw_deg - pilot["heading_deg"])) > math.cos(math.radians(2.0))
    assert -180.0 <= e.yaw_deg <= 180.0


async def test_battery_gps_health_mode_in_air_and_armed(drone: System, rig: GsProcess) -> None:
    bat = await first(drone.telemetry.battery())
    v = rig.state()["vehicle"]
    assert bat.voltage_v == pytest.approx(v["battery"]["voltage_v"], rel=0.05)
    assert 0.0 <= bat.remaining_percent <= 100.0
    gps = await first(drone.telemetry.gps_info())
    assert gps.fix_type is FixType(v["gps"]["fix_type"]) and gps.num_satellites == v["gps"]["satellites"]
    health = await first(drone.telemetry.health())
    assert health.is_global_position_ok and health.is_home_position_ok and health.is_local_position_ok
    assert health.is_armable and health.is_gyrometer_calibration_ok
    mode = await first(drone.telemetry.flight_mode())
    assert isinstance(mode, FlightMode) and mode == v["mode"] and mode is FlightMode.of(v["mode"])
    assert await first(drone.telemetry.in_air()) is False
    assert await first(drone.telemetry.armed()) is False


async def test_set_rate_asks_the_autopilot(drone: System, rig: GsProcess) -> None:
    async def intervals(n: int) -> float:
        stamps: list[float] = []
        gen = drone.stream()
        try:
            last = None
            async for st in gen:
                t = st["vehicle"]["global_position"]["t"]
                if t != last:
                    last = t
                    stamps.append(t)
                if len(stamps) > n:
                    break
        finally:
            await gen.aclose()
        return statistics.median(b - a for a, b in zip(stamps, stamps[1:], strict=False))

    await drone.telemetry.set_rate_position(2.0)
    assert rig.get("/api/vehicle/message_interval")[1]["rates_hz"]["GLOBAL_POSITION_INT"] == 2.0
    slow = await intervals(4)
    await drone.telemetry.set_rate_position(20.0)
    fast = await intervals(20)
    assert fast < 0.5 * slow, (fast, slow)  # the autopilot sends it faster: the stream follows
    # a rate that is no rate: refused here, nothing sent
    with pytest.raises(InvalidRequest):
        await drone.telemetry.set_rate_battery(-5)
    # a message the autopilot does not have: the station's 422, mapped
    with pytest.raises(InvalidRequest) as exc:
        await drone.post("/api/vehicle/message_interval", {"message": "NOT_A_MESSAGE", "rate_hz": 1})
    assert exc.value.status_code == 422 and exc.value.problem is not None
    assert problem(exc.value)["errors"][0]["loc"] == ["body", "message"]
    await drone.telemetry.set_rate_position(5.0)


async def test_rate_hz_is_honoured_with_the_websocket_up(drone: System) -> None:
    """`stream(rate_hz)` and the telemetry generators thin the 25 Hz `/ws` frames to the rate
    asked for: a 2 Hz stream yields about a fifth of a 10 Hz one over the same window (a ratio,
    not a timing on this machine), and the polled fallback is never used (the WebSocket is up)."""
    async def not_polled(rate_hz: float) -> AsyncIterator[dict[str, Any]]:
        raise AssertionError("polled /api/state: the WebSocket should be up")
        yield {}  # pragma: no cover

    drone._polled = not_polled  # type: ignore[method-assign,assignment]
    await first(drone.frames())  # the WebSocket is there

    async def ratio(slow_gen: Any, fast_gen: Any, fast_n: int) -> tuple[int, int]:
        counts = [0, 0]

        async def count(i: int, gen: Any) -> None:
            try:
                async for _ in gen:
                    counts[i] += 1
            finally:
                await gen.aclose()

        slow = asyncio.create_task(count(0, slow_gen))
        try:
            fast = fast_gen
            try:
                async for _ in fast:
                    counts[1] += 1
                    if counts[1] >= fast_n:
                        break
            finally:
                await fast.aclose()
        finally:
            slow.cancel()
            await asyncio.gather(slow, return_exceptions=True)
        return counts[0], counts[1]

    n_slow, n_fast = await ratio(drone.stream(2.0), drone.stream(10.0), 40)
    assert n_fast == 40 and 4 <= n_slow <= 14, (n_slow, n_fast)  # 2/10 of 40 is 8
    # and a sample stream (every ATTITUDE in the frames' series, 10 Hz or more in the sim)
    n_slow, n_fast = await ratio(drone.telemetry.attitude_euler(2.0),
                                 drone.telemetry.attitude_euler(10.0), 40)
    assert 4 <= n_slow <= 14, (n_slow, n_fast)
    # a rate above the frame rate keeps every frame: 50 Hz against the raw frames
    n_all, n_raw = await ratio(drone.stream(50.0), drone.frames(), 40)
    assert n_all >= 32, (n_all, n_raw)


# ------------------------------------------------------------------ the param plugin


async def test_params_get_set_and_all(drone: System) -> None:
    before = await drone.param.get_param_float("WPNAV_SPEED")
    new = 600.0 if before != 600.0 else 550.0
    await drone.param.set_param_float("WPNAV_SPEED", new)
    assert await drone.param.get_param_float("WPNAV_SPEED") == pytest.approx(new)
    everything = await drone.param.get_all_params()
    floats = {p.name: p.value for p in everything.float_params}
    ints = {p.name: p.value for p in everything.int_params}
    assert floats.get("WPNAV_SPEED", ints.get("WPNAV_SPEED")) == pytest.approx(new)
    assert len(floats) + len(ints) > 10
    await drone.param.set_param_float("WPNAV_SPEED", before)
    # an unknown name is a missing resource (404, not "no route", not "not installed")
    with pytest.raises(NotFound) as exc:
        await drone.param.get_param_float("NO_SUCH_PRM")
    assert exc.value.problem is not None and problem(exc.value)["type"] != NO_ROUTE
    with pytest.raises(InvalidRequest):
        await drone.param.set_param_int("WPNAV_SPEED", 1.5)  # type: ignore[arg-type]


# ------------------------------------------------------------------ refusals, from the real server


async def test_refusals_are_refused_with_the_servers_problem(drone: System, rig: GsProcess) -> None:
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, FLY_S, "landed")
    # goto on the ground, disarmed: 409 straight away, and as an operation's end
    with pytest.raises(Refused) as exc:
        await drone.vehicle.goto(1.0, 0.0, 1.0, wait=False)
    assert exc.value.status_code == 409 and problem(exc.value)["outcome"] == "refused"
    with pytest.raises(Refused) as exc:
        await drone.vehicle.goto(1.0, 0.0, 1.0, wait=True, timeout=10)
    assert problem(exc.value)["status"] == 409 and "operation" in str(exc.value)
    # kill() without confirm: refused here, as an InvalidRequest (and a ValueError), not sent
    with pytest.raises(InvalidRequest) as bad:
        await drone.vehicle.kill()
    assert isinstance(bad.value, ValueError) and isinstance(bad.value, GroundStationError)
    assert rig.state()["vehicle"]["armed"] is False
    # a mistyped path is not "service not installed"; a service this station lacks is
    with pytest.raises(NotFound, match="mistyped"):
        await drone.request("POST", "/api/vehicle/armm", {})
    with pytest.raises(Unavailable, match="not installed"):
        await drone._get("/api/replay")


async def test_a_foreign_host_is_a_ground_station_error_with_the_problems_detail(rig: GsProcess) -> None:
    """A name the station does not serve (a DNS-rebinding name pointing at 127.0.0.1) is the
    station's 421 problem: the client raises the documented class (`GroundStationError` itself,
    no narrower one) with the problem's `detail`, for a read and for a command; nothing changed.
    The positive control: the same client with the station's own Host reads the state."""
    before = rig.state()["vehicle"]
    d = Client(rig.base)
    try:
        assert (await d.state())["vehicle"]["connected"] is True  # own Host: answered
        port = rig.base.rsplit(":", 1)[1]
        d._http.headers["Host"] = f"rebound.attacker.example:{port}"
        for call in (d.state(), d.post("/api/vehicle/arm", {})):
            with pytest.raises(GroundStationError) as exc:
                await call
            e = exc.value
            assert type(e) is GroundStationError and e.status_code == 421, repr(e)
            prob = problem(e)
            assert prob["status"] == 421 and prob["detail"] and e.detail == prob["detail"]
            assert prob["detail"] in str(e) and "421" in str(e)
    finally:
        await d.aclose()
    after = rig.state()["vehicle"]
    assert after["armed"] is before["armed"] is False and after["mode"] == before["mode"]


# ------------------------------------------------------------------ the flight actions


async def test_arm_takeoff_airborne_goto_location_hold_land_landed(drone: System, rig: GsProcess) -> None:
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, FLY_S, "landed")
    await drone.vehicle.set_mode("STABILIZE")
    await drone.action.arm()
    assert rig.state()["vehicle"]["armed"] is True  # returned on the ack, seen in the heartbeat
    await drone.action.set_takeoff_altitude(2.0)
    t0 = time.monotonic()
    await drone.action.takeoff()
    took = rig.state()["vehicle"]
    assert took["mode"] == "GUIDED" and took["armed"] is True
    await drone.action.wait_until_airborne(timeout=FLY_S)
    assert time.monotonic() - t0 < FLY_S
    assert await first(drone.telemetry.in_air()) is True
    pos = await first(drone.telemetry.position())
    assert pos.relative_altitude_m == pytest.approx(2.0, abs=0.4)
    # 3 m north, same height: through the autopilot's own global and local positions
    lat = pos.latitude_deg + math.degrees(3.0 / 6378137.0)
    await drone.action.goto_location(lat, pos.longitude_deg, pos.absolute_altitude_m, float("nan"))
    await drone.action.wait_until_at(lat, pos.longitude_deg, pos.absolute_altitude_m, tolerance_m=0.5,
                                     timeout=FLY_S)
    # the target in the local frame is 3 m north (ENU y), at the same height: it settles there
    st = await drone.wait_for(lambda s: abs(s["vehicle"]["position"][1] - 3.0) < 0.3
                              and abs(s["vehicle"]["position"][0]) < 0.3, timeout=FLY_S,
                              what="3 m north in the local frame")
    assert st["vehicle"]["position"][2] == pytest.approx(2.0, abs=0.4)
    await drone.action.hold()
    assert rig.state()["vehicle"]["mode"] in ("BRAKE", "LOITER", "POSHOLD")
    await drone.action.land()
    assert rig.state()["vehicle"]["mode"] == "LAND"
    await drone.action.wait_until_landed(timeout=FLY_S)
    assert await first(drone.telemetry.in_air()) is False
    assert rig.state()["vehicle"]["armed"] is False


async def test_vehicle_takeoff_and_land_wait_on_operations(drone: System, rig: GsProcess) -> None:
    wait_until(lambda: rig.state()["vehicle"]["armed"] is False, FLY_S, "landed")
    await drone.vehicle.set_mode("STABILIZE")
    res = await drone.vehicle.takeoff(1.5, tolerance=0.3, timeout=60)
    assert res["alt_m"] >= 1.3 and "NAV_TAKEOFF" in res["steps"]
    op = await drone.vehicle.takeoff(2.5, wait=False, timeout=60)  # a climb, as an operation
    assert op["state"] == "running" and op["location"].startswith("/api/operations/")
    done = await drone.operation(op, 90)
    assert done["alt_m"] >= 2.2
    res = await drone.vehicle.land(wait=True, timeout=FLY_S)
    assert res["ok"] is True and rig.state()["vehicle"]["armed"] is False
    ops = rig.state()["operations"]["recent"]
    assert [o["kind"] for o in ops[-3:]] == ["takeoff", "takeoff", "land"]


# ------------------------------------------------------------------ the station's other answers


class HeartbeatOnly:
    """A MAVLink peer (pymavlink) that is an autopilot by its heartbeat and answers nothing."""

    def __init__(self, port: int) -> None:
        self.m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.m.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                      mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                      mavutil.mavlink.MAV_STATE_STANDBY)
            self.stop.wait(0.2)

    def close(self) -> None:
        self.stop.set()
        self.t.join(5)
        self.m.close()


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    """`groundstation run` with a token (enforced on loopback too) and quick acks, no vehicle."""
    tmp: Path = tmp_path_factory.mktemp("guarded")
    token = tmp / "token"
    token.write_text(TOKEN)
    g = GsProcess(Ports(), tmp, vehicle="grd", extra=["--token-file", str(token)],
                  config="[mavlink]\nack_timeout_s = 0.3\nretries = 1\nlink_timeout_s = 3.0\n")
    Process.start(g)  # GsProcess.start reads /api/state without the token

    def up() -> bool:
        try:
            return http("GET", g.base + "/api/state", headers={"Authorization": f"Bearer {TOKEN}"})[0] == 200
        except OSError:
            return False

    try:
        wait_until(up, 60, "the ground station's API")
        yield g
    finally:
        g.stop()


async def test_auth_unavailable_timeout_from_the_real_server(guarded: GsProcess) -> None:
    # 401: no token, or a wrong one
    with pytest.raises(AuthError) as exc:
        async with connect(guarded.base, token=""):
            pass
    assert exc.value.status_code == 401 and problem(exc.value)["title"] == "Unauthorized"
    with pytest.raises(AuthError):
        await System(token="wrong-token").connect(guarded.base)
    d = System(token=TOKEN)
    await d.connect(guarded.base)
    try:
        # 503: no vehicle behind the command
        with pytest.raises(Unavailable) as un:
            await d.action.arm()
        assert un.value.status_code == 503 and "no vehicle" in str(un.value)
        # 413: a body past the station's limit is refused before it is read: nothing recorded
        with pytest.raises(InvalidRequest) as big:
            await d.record.marker("x" * (80 * 1024))
        assert big.value.status_code == 413 and problem(big.value)["status"] == 413
        # 415: a body that is not JSON (a form's) is refused before any route
        r = await d._http.post("/api/vehicle/arm", content=b"arm=1",
                               headers={"Content-Type": "application/x-www-form-urlencoded"})
        with pytest.raises(InvalidRequest) as form:
            d._answer("POST /api/vehicle/arm", "/api/vehicle/arm", r)
        assert form.value.status_code == 415 and problem(form.value)["status"] == 415
        # 403: a command from a page of another origin (what a browser would add)
        evil = System(token=TOKEN)
        await evil.connect(guarded.base)
        evil._http.headers["Origin"] = "http://evil.example"
        try:
            with pytest.raises(AuthError) as forbidden:
                await evil.action.arm()
            assert forbidden.value.status_code == 403
            await evil.state()  # a read is not a command: answered
        finally:
            await evil.close()
        # a wait that does not complete: Timeout, which is a TimeoutError
        with pytest.raises(TimeoutError):
            await d.wait_for(lambda s: False, timeout=0.5, what="never")
        # 504: an autopilot that is there (its heartbeat) but never acknowledges
        peer = HeartbeatOnly(guarded.p.mav)
        try:
            async for c in d.core.connection_state():
                if c.is_connected:
                    break
            with pytest.raises(Timeout) as to:
                await d.action.arm()
            assert isinstance(to.value, TimeoutError) and to.value.status_code == 504
            assert problem(to.value)["outcome"] == "timeout" and "COMMAND_ACK" in problem(to.value)["detail"]
        finally:
            peer.close()
        assert (await d.state())["vehicle"]["armed"] is False
    finally:
        await d.close()


async def test_operation_wait_falls_back_to_polling_without_a_websocket(rig: GsProcess) -> None:
    """The client's operation wait polls `GET /api/operations/{id}` when `/ws` is not there."""
    d = System()
    await d.connect(rig.base)
    try:
        async def no_ws() -> AsyncIterator[dict[str, Any]]:
            raise Unavailable("WS /ws: not here")
            yield {}  # pragma: no cover

        d._ws_messages = no_ws  # type: ignore[method-assign,assignment]
        wait_until(lambda: rig.state()["vehicle"]["armed"] is False, FLY_S, "landed")
        with pytest.raises(Refused):  # goto on the ground: the operation fails, found by polling
            await d.vehicle.goto(0.5, 0.0, 1.0, wait=True, timeout=10)
    finally:
        await d.close()
    await asyncio.sleep(0)


async def test_too_many_wrong_tokens_is_an_auth_error_with_429(tmp_path: Path) -> None:
    """A station of its own (the guess counter is per station): after `auth_max_failures`
    wrong tokens, the next request with one is 429, an `AuthError` that says so."""
    token = tmp_path / "token"
    token.write_text(TOKEN)
    g = GsProcess(Ports(), tmp_path, vehicle="tmw", extra=["--token-file", str(token)],
                  config="[web]\nauth_max_failures = 2\nauth_window_s = 600\n")
    Process.start(g)
    try:
        wait_until(lambda: http("GET", g.base + "/api/web/auth")[0] == 200, 60, "the API")
        codes = []
        for _ in range(3):
            with pytest.raises(AuthError) as exc:
                await System(token="wrong-token-0000000000").connect(g.base)
            codes.append(exc.value.status_code)
        assert codes[:2] == [401, 401] and codes[2] == 429, codes
        assert problem(exc.value)["status"] == 429 and problem(exc.value)["title"] == "Too Many Requests"
    finally:
        g.stop()
