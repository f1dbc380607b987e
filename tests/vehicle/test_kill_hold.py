"""`POST /api/vehicle/kill` (forced disarm, confirm required) and `POST /api/vehicle/hold`
(BRAKE, else LOITER) against the simulated aircraft."""

from __future__ import annotations

import httpx

from groundstation.sim.aircraft import SIM_MODES
from tests.vehicle.test_vehicle import StandInModel, aircraft_for, config, start_gs, wait_for


async def test_kill_needs_confirm_and_disarms_in_flight_hold_brakes_or_loiters() -> None:
    gs, svc, port = await start_gs(config())
    model = StandInModel()  # armed, flying: a plain disarm is refused there
    ac = await aircraft_for(port, model)
    base = f"http://127.0.0.1:{gs.http_port}/api/vehicle"
    try:
        await wait_for(lambda: svc.connected and svc.last_heartbeat is not None, 5.0)
        async with httpx.AsyncClient(timeout=10) as c:
            hold = await c.post(f"{base}/hold", json={})
            mode_after_hold = svc.last_heartbeat.mode
            no_confirm = await c.post(f"{base}/kill", json={})
            false_confirm = await c.post(f"{base}/kill", json={"confirm": False})
            still_armed = model.armed
            # an autopilot without BRAKE: LOITER instead
            saved = SIM_MODES
            import groundstation.sim.aircraft as aircraft
            aircraft.SIM_MODES = tuple(m for m in SIM_MODES if m != "BRAKE")
            try:
                fallback = await c.post(f"{base}/hold", json={})
            finally:
                aircraft.SIM_MODES = saved
            mode_after_fallback = svc.last_heartbeat.mode
            kill = await c.post(f"{base}/kill", json={"confirm": True})
    finally:
        await ac.stop()
        await gs.stop()
    assert hold.status_code == 200 and mode_after_hold == "BRAKE"
    assert no_confirm.status_code == 422 and false_confirm.status_code == 422 and still_armed
    assert fallback.status_code == 200 and mode_after_fallback == "LOITER", fallback.text
    assert "BRAKE" in fallback.json()["detail"]
    assert kill.status_code == 200 and kill.json()["confirmed"] is True and not model.armed
