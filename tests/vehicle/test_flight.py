"""groundstation/vehicle/flight.py and its routes: takeoff, land, rtl, hold, kill over HTTP.

Against the simulated aircraft starting on the ground (`FullModel(start="ground")` behind
`sim.aircraft.AircraftEndpoint`), and a scripted autopilot that refuses with STATUSTEXT reasons
as ArduPilot does. The real ArduCopter flies the same routes in tests/vehicle/test_sitl.py.
"""

from __future__ import annotations

from typing import Any

import httpx

from groundstation.devices.mavlink.link import mavlink
from groundstation.sim.aircraft import AircraftEndpoint
from groundstation.sim.dynamics import FullModel
from groundstation.vehicle.service import DEFAULT_STREAM_RATES
from tests.vehicle.test_vehicle import Peer, config, start_gs, wait_for

SLOW = 60.0  # a loaded 2-core machine: generous waits


async def test_takeoff_hold_goto_rtl_land_and_kill_fly_the_simulator_from_the_ground() -> None:
    gs, svc, port = await start_gs(config())
    model = FullModel(start="ground")
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=SLOW) as c:
            await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES), SLOW)
            assert model.on_ground and not model.armed
            for path, body in [("/api/vehicle/takeoff", {}), ("/api/vehicle/takeoff", {"alt_m": -1}),
                               ("/api/vehicle/takeoff", {"alt_m": 1e4}), ("/api/vehicle/land", {"x": 1}),
                               ("/api/vehicle/kill", {}), ("/api/vehicle/kill", {"confirm": False})]:
                r = await c.post(path, json=body)
                assert r.status_code == 422, (path, body, r.text)
            assert not model.armed

            r = await c.post("/api/vehicle/takeoff", json={"alt_m": 1.5})
            assert r.status_code == 200, r.text
            assert r.json()["steps"][:3] == ["GUIDED", "armed", "NAV_TAKEOFF"]
            assert model.armed and not model.on_ground and model.position[2] > 1.2

            r = await c.post("/api/vehicle/hold", json={})
            assert r.status_code == 200 and r.json()["mode"] == "BRAKE", r.text
            r = await c.post("/api/vehicle/mode", json={"mode": "GUIDED"})
            assert r.status_code == 200
            r = await c.post("/api/vehicle/goto", json={"x": 1.0, "y": 0.5, "z": 1.5})
            assert r.status_code == 200
            await wait_for(lambda: abs(model.position[0] - 1.0) < 0.3, SLOW)

            r = await c.post("/api/vehicle/rtl")
            assert r.status_code == 200 and r.json()["mode"] == "RTL"
            # RTL comes back over the origin and lands there; the simulated autopilot disarms
            await wait_for(lambda: not model.armed, SLOW)
            assert model.on_ground and abs(model.position[0]) < 0.4

            r = await c.post("/api/vehicle/takeoff", json={"alt_m": 1.0})
            assert r.status_code == 200, r.text
            r = await c.post("/api/vehicle/land")
            assert r.status_code == 200 and r.json()["mode"] == "LAND"
            await wait_for(lambda: svc.last_heartbeat is not None and not svc.last_heartbeat.armed, SLOW)
            assert model.on_ground

            r = await c.post("/api/vehicle/takeoff", json={"alt_m": 1.0})
            assert r.status_code == 200, r.text
            r = await c.post("/api/vehicle/kill", json={"confirm": True})
            assert r.status_code == 200 and r.json()["armed"] is False, r.text
            assert not model.armed
            await wait_for(lambda: model.on_ground, SLOW)  # nothing holds it up any more
    finally:
        await ac.stop()
        await gs.stop()


class RefusingAutopilot(Peer):
    """Takes GUIDED, refuses to arm with ArduPilot's STATUSTEXT reason, or takes off never."""

    def __init__(self, port: int, arm_ok: bool) -> None:
        super().__init__(port, ack=self.answer)
        self.arm_ok = arm_ok
        self.reset_on_arm = False
        self.hb = (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 0, 3)

    def answer(self, m: Any) -> int | None:
        if m.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.hb = (self.hb[0], self.hb[1], self.hb[2], int(m.param2), 3)
            return mavlink.MAV_RESULT_ACCEPTED
        if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if not self.arm_ok:
                self.link.send(self.link.mav.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL,
                                                               b"Arm: Need Position Estimate"))
                return mavlink.MAV_RESULT_FAILED
            # arming here also drops the mode to STABILIZE, as ArduPilot's boot-time reset can
            self.hb = (self.hb[0], self.hb[1], self.hb[2] | mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                       0 if self.reset_on_arm else self.hb[3], 4)
            return mavlink.MAV_RESULT_ACCEPTED
        return mavlink.MAV_RESULT_ACCEPTED


async def test_refusals_carry_the_autopilot_reasons_and_a_climb_that_never_ends_times_out() -> None:
    gs, svc, port = await start_gs(config())
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=SLOW) as c:
            r = await c.post("/api/vehicle/takeoff", json={"alt_m": 2.0})
            assert r.status_code == 503  # no vehicle
            ap = await RefusingAutopilot(port, arm_ok=False).start()
            try:
                await wait_for(lambda: svc.connected, SLOW)
                r = await c.post("/api/vehicle/takeoff", json={"alt_m": 2.0})
                assert r.status_code == 409, r.text
                assert r.json()["reasons"] == ["Arm: Need Position Estimate"]
                assert "Need Position Estimate" in r.json()["detail"]
                assert not ap.commands(mavlink.MAV_CMD_NAV_TAKEOFF)
                # the takeoff is accepted, but the altitude never comes: 504 after timeout_s;
                # the mode lost at arming was asserted again before NAV_TAKEOFF
                ap.arm_ok = ap.reset_on_arm = True
                r = await c.post("/api/vehicle/takeoff", json={"alt_m": 2.0, "timeout_s": 0.5})
                assert r.status_code == 504, r.text
                assert r.json()["steps"] == ["GUIDED", "armed", "GUIDED again", "NAV_TAKEOFF"]
                assert svc.last_heartbeat.mode == "GUIDED"
                (t,) = ap.commands(mavlink.MAV_CMD_NAV_TAKEOFF)
                assert t.param7 == 2.0
                r = await c.post("/api/vehicle/kill", json={"confirm": True})
                assert r.status_code == 200
                kill = ap.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)[-1]
                assert (kill.param1, kill.param2) == (0.0, 21196.0)
            finally:
                await ap.stop()
    finally:
        await gs.stop()


async def test_takeoff_while_already_flying_climbs_in_guided() -> None:
    gs, svc, port = await start_gs(config())
    model = FullModel(start="air")  # hovering at 2 m in POSHOLD, as the paper's experiments start
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=SLOW) as c:
            await wait_for(lambda: svc.connected and len(svc.stream_results) == len(DEFAULT_STREAM_RATES), SLOW)
            r = await c.post("/api/vehicle/takeoff", json={"alt_m": 3.0})
            assert r.status_code == 200, r.text
            assert r.json()["steps"] == ["GUIDED", "already flying: goto"]
            assert model.position[2] > 2.7 and svc.last_heartbeat.mode == "GUIDED"
    finally:
        await ac.stop()
        await gs.stop()
