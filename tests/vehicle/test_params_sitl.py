"""Parameters against the real ArduCopter (SITL): the whole list, WPNAV_ACCEL read, set, read
back, and flown: the same GUIDED move takes longer at a lower WPNAV_ACCEL (ArduCopter takes it
when GUIDED starts, so the test re-enters the mode after each set). Skips without the
SITL binary (tests/support/sitl.py). Times are the autopilot's own (LOCAL_POSITION_NED's
time_boot_ms, SITL's simulated clock), so the machine's load does not enter them.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from tests.support.ports import free_udp_port
from tests.support.sitl import SITL_SKIP, sitl_process
from tests.support.waiting import wait_until_async

pytestmark = [pytest.mark.slow, SITL_SKIP]

SLOW = 120.0  # wall seconds: the machine is shared


async def test_wpnav_accel_read_set_read_back_and_flown() -> None:
    port = free_udp_port()
    cfg = Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0", mavlink_out=[],
                 sections={"mavlink": {"link_timeout_s": 3.0, "ack_timeout_s": 1.0, "mode_confirm_s": 3.0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    proc = sitl_process(port).start()
    # LOCAL_POSITION_NED as the autopilot stamps it: (time_boot_ms, north, east)
    track: list[tuple[int, float, float]] = []
    handler = svc._handlers["LOCAL_POSITION_NED"]

    def on_local(m: Any, now: float) -> None:
        track.append((int(m.time_boot_ms), float(m.x), float(m.y)))
        handler(m, now)
    svc._handlers["LOCAL_POSITION_NED"] = on_local
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=SLOW) as c:
            await wait_until_async(lambda: svc.connected, 60, "SITL's heartbeat")
            r = await c.get("/api/vehicle/params", params={"wait": 100})
            assert r.status_code == 200, r.text[:500]
            body = r.json()
            assert body["complete"] and body["received"] == body["total"] > 500, {
                k: v for k, v in body.items() if k != "params"}
            by_name = {p["name"]: p for p in body["params"]}
            assert by_name["WPNAV_ACCEL"]["type"] == "REAL32"
            assert by_name["FRAME_CLASS"]["type"] == "INT8"
            r = await c.get("/api/vehicle/params/WPNAV_ACCEL", params={"refresh": "true"})
            assert r.status_code == 200
            default = r.json()["value"]
            assert 50.0 <= default <= 500.0
            # out of range and wrong type: refused here, never sent
            assert (await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": 5000})).status_code == 422
            assert (await c.put("/api/vehicle/params/FRAME_CLASS", json={"value": 1.5})).status_code == 422
            r = await c.put("/api/vehicle/params/NO_SUCH_PARAM_X", json={"value": 1})
            assert r.status_code == 404, r.text
            r = await c.get("/api/vehicle/params/WPNAV_ACCEL", params={"refresh": "true"})
            assert r.json()["value"] == default

            async def transit(accel: float, north: float) -> float:
                """Set WPNAV_ACCEL, fly 8 m north or back; the autopilot's seconds to within 0.5 m."""
                r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": accel})
                assert r.status_code == 200 and r.json()["value"] == accel, r.text
                r = await c.get("/api/vehicle/params/WPNAV_ACCEL", params={"refresh": "true"})
                assert r.json()["value"] == accel  # read back from the autopilot
                # ArduCopter takes GUIDED's limits when the mode starts: leave it and come back
                for mode in ("BRAKE", "GUIDED"):
                    r = await c.post("/api/vehicle/mode", json={"mode": mode})
                    assert r.status_code == 200, r.text
                n0 = len(track)
                r = await c.post("/api/vehicle/goto", json={"x": 0.0, "y": north, "z": 3.0})
                assert r.status_code == 200, r.text
                await wait_until_async(lambda: len(track) > n0 and abs(track[-1][1] - north) < 0.5, SLOW,
                                       f"the goto north={north}")
                start = track[n0][0]
                arrived = next(t for t, x, _ in track[n0:] if abs(x - north) < 0.5)
                await asyncio.sleep(1.0)  # settle (wall: SITL runs at x10)
                return (arrived - start) / 1000.0

            deadline = time.monotonic() + SLOW
            while True:
                r = await c.post("/api/vehicle/takeoff", json={"alt_m": 3.0, "timeout_s": 60})
                if r.status_code == 200:
                    break
                assert r.status_code == 409 and "arming refused" in r.json()["detail"], r.text
                assert time.monotonic() < deadline, r.text
                await asyncio.sleep(0.5)
            fast = await transit(250.0, 8.0)
            slow = await transit(60.0, 0.0)
            print(f"SITL 8 m GUIDED move: WPNAV_ACCEL 250: {fast:.2f} s, 60: {slow:.2f} s")
            # 7.5 m (to within 0.5 m of 8) at a bounded acceleration a takes about 2 sqrt(d / a):
            # 3.5 s at 2.5 m/s^2, 7.1 s at 0.6 m/s^2 (measured 3.65 and 6.95): the autopilot
            # flies with what we set
            assert slow > 1.5 * fast, (fast, slow)
            assert slow > 5.5, slow
            await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": default})
            r = await c.post("/api/vehicle/land", json={})
            assert r.status_code == 200, r.text
    finally:
        await gs.stop()
        proc.stop()
