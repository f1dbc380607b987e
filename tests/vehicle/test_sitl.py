"""The ground station against the real ArduCopter (SITL, ArduPilot's own physics): a peer we did
not write. Streams, modes (and the boot-time mode reset), arming refused with the autopilot's
reasons and then accepted, takeoff from the ground, GUIDED goto, hold, RTL, land, disarm.

The SITL binary is found through `GROUNDSTATION_SITL` (the `arducopter` executable; the
`copter.parm` beside it is used as its defaults when present), else the shared checkout's copy
next to the repository; without it every test here skips. One SITL, sped up, serves the module
(instance 2); the boot test has its own at real speed (instance 1), as the reset is a matter of
the first 1.4 s.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.sim.sitl import SitlProcess
from groundstation.vehicle.service import DEFAULT_STREAM_RATES
from tests.brokers import free_port
from tests.support.sitl import BINARY, free_sitl_instance, sitl_binary  # noqa: F401 - sitl_binary: the old import path

SPEEDUP = 10
BOOT_SPEEDUP = 0.3  # the boot test's SITL: slower than real time
SLOW = 120.0  # wall seconds: generous, the machine is shared


pytestmark = [pytest.mark.slow, pytest.mark.skipif(BINARY is None, reason="no ArduCopter SITL binary (set GROUNDSTATION_SITL)")]


def sitl(instance: int | None, port: int, speedup: float = SPEEDUP, model: str = "quad",
         defaults: tuple[Path, ...] | None = None, extra: tuple[str, ...] = ()) -> SitlProcess:
    assert BINARY is not None
    if defaults is None:
        parm = BINARY.with_name("copter.parm")
        defaults = (parm,) if parm.is_file() else ()
    if instance is None:  # one no other test process holds (xdist workers, other runs)
        instance = free_sitl_instance()
    return SitlProcess(BINARY, instance, port, model=model, speedup=speedup, defaults=defaults, extra=extra)


def gs_config(port: int) -> Config:
    return Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0", mavlink_out=[],
                  sections={"mavlink": {"link_timeout_s": 3.0, "ack_timeout_s": 1.0, "mode_confirm_s": 3.0}})


async def wait_until(pred: Any, timeout_s: float = SLOW, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s:g} s")
        await asyncio.sleep(0.02)


async def station(port: int) -> tuple[GroundStation, Any, httpx.AsyncClient]:
    gs = GroundStation(gs_config(port), services=["groundstation.vehicle"])
    heard: list[str] = []  # every STATUSTEXT, whatever its severity (only some are alarms)
    gs.bus.listen("vehicle/statustext", lambda _t, m: heard.append(m.text))
    _HEARD[id(gs)] = heard
    await gs.start()
    svc = gs.services["vehicle"]
    client = httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=SLOW)
    return gs, svc, client


_HEARD: dict[int, list[str]] = {}


def texts(gs: GroundStation) -> list[str]:
    """The autopilot's texts: its alarms, and every STATUSTEXT the station heard."""
    return [a.text for a in gs.alarms.listed() if a.source == "autopilot"] + _HEARD.get(id(gs), [])


def alt(gs: GroundStation) -> float:
    lp = gs.bus.latest("vehicle/local_position")
    return float(lp.z) if lp is not None else float("nan")


# ------------------------------------------------------------------ boot, at real speed


async def test_boot_time_mode_reset_is_reported_truthfully() -> None:
    port = free_port()
    gs, svc, c = await station(port)
    # below real speed: the reset comes BOOT_SPEEDUP^-1 x 1.4 s after boot, time enough on a
    # loaded machine for the mode to be set before it (the test used to skip when it was not)
    proc = sitl(None, port, speedup=BOOT_SPEEDUP).start()
    try:
        await wait_until(lambda: svc.connected, 30, "first heartbeat")
        t_boot = time.monotonic()
        r = await c.post("/api/vehicle/mode", json={"mode": "LOITER"})
        assert "ArduPilot Ready" not in texts(gs), \
            f"SITL at x{BOOT_SPEEDUP} booted past its mode reset before the mode was set: {texts(gs)[-5:]}"
        assert r.status_code == 200, r.text  # acknowledged and shown in the heartbeat ...
        assert svc.last_heartbeat.mode == "LOITER"
        # ... then lost at "ArduPilot Ready": the heartbeat, /api/state and the bus say so
        await wait_until(lambda: svc.last_heartbeat.mode == "STABILIZE", 30, "the boot-time mode reset")
        # its text comes with the reset (the heartbeat may show the mode a moment before)
        await wait_until(lambda: "ArduPilot Ready" in texts(gs), 10, "ArduPilot Ready")
        state = (await c.get("/api/state")).json()
        assert state["vehicle"]["mode"] == "STABILIZE"
        assert time.monotonic() - t_boot < 30
        # after the reset a mode sticks
        r = await c.post("/api/vehicle/mode", json={"mode": "ALT_HOLD"})
        assert r.status_code == 200 and svc.last_heartbeat.mode == "ALT_HOLD"
    finally:
        await c.aclose()
        await gs.stop()
        proc.stop()


# ------------------------------------------------------------------ one sped-up SITL for the rest


@pytest.fixture(scope="module")
def shared_sitl() -> Iterator[tuple[SitlProcess, int]]:
    port = free_port()
    proc = sitl(None, port).start()
    yield proc, port
    proc.stop()


@pytest.fixture
async def gs_on_sitl(shared_sitl: tuple[SitlProcess, int]) -> AsyncIterator[tuple[GroundStation, Any, httpx.AsyncClient]]:
    proc, port = shared_sitl
    assert proc.running(), proc.output()
    gs, svc, c = await station(port)
    try:
        await wait_until(lambda: svc.connected, 30, "SITL heartbeat")
        yield gs, svc, c
    finally:
        await c.aclose()
        await gs.stop()


def set_sitl_param(proc: SitlProcess, name: str, value: float) -> None:
    """PARAM_SET over SITL's SERIAL1 (TCP 5762 + 10 x instance), beside the ground station's
    link, until SITL answers with the new value."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{5762 + 10 * proc.instance}", source_system=250)
    try:
        assert m.wait_heartbeat(timeout=30) is not None, "no heartbeat on SITL's SERIAL1"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m.param_set_send(name, value)
            msg = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=2)
            if msg is not None and msg.param_id == name and abs(msg.param_value - value) < 1e-3:
                return
        raise AssertionError(f"SITL did not take {name} = {value}")
    finally:
        m.close()


async def test_arming_refused_with_the_autopilot_reasons_then_accepted(
        shared_sitl: tuple[SitlProcess, int], gs_on_sitl: Any) -> None:
    gs, svc, c = gs_on_sitl
    # a refusal whatever the EKF's state: a minimum arming voltage above the simulated pack's
    # (the test used to skip when SITL was ready before its first attempt)
    await asyncio.to_thread(set_sitl_param, shared_sitl[0], "BATT_ARM_VOLT", 30.0)
    r = await c.post("/api/vehicle/arm")
    assert r.status_code == 409 and r.json()["result"] == "MAV_RESULT_FAILED", r.text
    assert any(x.startswith("Arm") for x in r.json()["reasons"]), r.text  # in the answer ...
    await wait_until(lambda: any(t.startswith(("Arm:", "PreArm:")) for t in texts(gs)), 10,
                     "an Arm: STATUSTEXT alarm")  # ... and as alarms
    # takeoff's refusal carries the reasons in its answer (not only in the alarms)
    r = await c.post("/api/vehicle/takeoff", json={"alt_m": 2.0})
    assert r.status_code == 409, r.text
    reasons = r.json()["reasons"]
    assert reasons and all(isinstance(x, str) for x in reasons), r.text
    assert any(x.startswith(("Arm", "PreArm")) for x in reasons), r.text
    assert "arming refused" in r.json()["detail"]
    assert not svc.last_heartbeat.armed
    await asyncio.to_thread(set_sitl_param, shared_sitl[0], "BATT_ARM_VOLT", 0.0)
    # the EKF converges (GPS fix, then the EKF uses it): arming is accepted
    deadline = time.monotonic() + SLOW
    while True:
        r = await c.post("/api/vehicle/arm")
        if r.status_code == 200:
            break
        assert r.status_code == 409, r.text
        assert time.monotonic() < deadline, f"never armed; alarms: {texts(gs)[-5:]}"
        await asyncio.sleep(0.5)
    assert svc.last_heartbeat.armed
    r = await c.post("/api/vehicle/disarm")
    assert r.status_code == 200 and not svc.last_heartbeat.armed


async def test_stream_rates_are_requested_and_arrive(gs_on_sitl: Any) -> None:
    gs, svc, c = gs_on_sitl
    await wait_until(lambda: len(svc.stream_results) == len(DEFAULT_STREAM_RATES), 30, "stream requests answered")
    assert all(v.endswith("Hz") for v in svc.stream_results.values()), svc.stream_results
    # streams that SITL sends only on request: attitude, positions and battery now arrive
    topics = ("vehicle/attitude", "vehicle/local_position", "vehicle/global_position", "vehicle/battery")
    before = {t: gs.bus.count(t) for t in topics}
    await wait_until(lambda: all(gs.bus.count(t) > before[t] + 3 for t in topics), 30, "the streams")
    att = gs.bus.latest("vehicle/attitude")
    assert abs(att.roll) < 0.2 and abs(att.pitch) < 0.2  # on the ground, level


async def test_mode_changes_are_confirmed_by_the_heartbeat(gs_on_sitl: Any) -> None:
    gs, svc, c = gs_on_sitl
    for mode in ("ALT_HOLD", "LOITER", "GUIDED", "STABILIZE"):
        r = await c.post("/api/vehicle/mode", json={"mode": mode})
        assert r.status_code == 200 and r.json()["mode"] == mode, r.text
        assert svc.last_heartbeat.mode == mode
        assert (await c.get("/api/state")).json()["vehicle"]["mode"] == mode


async def test_takeoff_goto_hold_rtl_land_and_disarm(gs_on_sitl: Any) -> None:
    gs, svc, c = gs_on_sitl
    t0 = time.monotonic()
    # up from the ground through the API: GUIDED, arm, NAV_TAKEOFF, wait for the altitude
    deadline = time.monotonic() + SLOW
    while True:
        r = await c.post("/api/vehicle/takeoff", json={"alt_m": 3.0, "timeout_s": 60})
        if r.status_code == 200:
            break
        assert r.status_code == 409 and "arming refused" in r.json()["detail"], r.text
        assert time.monotonic() < deadline, r.text
        await asyncio.sleep(0.5)
    assert r.json()["alt_m"] >= 2.8 and svc.last_heartbeat.armed and svc.last_heartbeat.mode == "GUIDED"
    # GUIDED goto: a position target, ENU
    r = await c.post("/api/vehicle/goto", json={"x": 4.0, "y": -2.0, "z": 3.0})
    assert r.status_code == 200, r.text

    def near(x: float, y: float) -> bool:
        lp = gs.bus.latest("vehicle/local_position")
        return lp is not None and abs(lp.x - x) < 0.5 and abs(lp.y - y) < 0.5

    await wait_until(lambda: near(4.0, -2.0), SLOW, "the goto target")
    r = await c.post("/api/vehicle/hold", json={})
    assert r.status_code == 200 and r.json()["mode"] in ("BRAKE", "LOITER", "POSHOLD"), r.text
    r = await c.post("/api/vehicle/rtl", json={})
    assert r.status_code == 200 and svc.last_heartbeat.mode == "RTL", r.text
    # land here (the autopilot disarms once it detects the landing)
    r = await c.post("/api/vehicle/land", json={})
    assert r.status_code == 200 and svc.last_heartbeat.mode == "LAND", r.text
    await wait_until(lambda: not svc.last_heartbeat.armed, SLOW, "disarm after landing")
    assert alt(gs) < 0.5
    # kill needs its confirmation; on the ground it is a plain (forced) disarm
    assert (await c.post("/api/vehicle/kill", json={})).status_code == 422
    r = await c.post("/api/vehicle/kill", json={"confirm": True})
    assert r.status_code == 200 and not svc.last_heartbeat.armed, r.text
    print(f"SITL flight (x{SPEEDUP}): {time.monotonic() - t0:.1f} s wall")
