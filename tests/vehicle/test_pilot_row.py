"""The pilot's instrument row's data (issue 22), over real loopback UDP: a scripted autopilot's
ATTITUDE, GLOBAL_POSITION_INT and VFR_HUD become `/api/state`'s `vehicle.pilot` in NED/FRD
degrees, while `vehicle.attitude` stays FLU/ENU radians (docs/frames.md)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from groundstation.core.messages import VfrHud
from groundstation.core.state import snapshot
from tests.vehicle.test_vehicle import Peer, station, wait_for

__all__ = ["station"]  # the fixture, imported for its use below


async def test_pilot_row_is_the_autopilots_attitude_in_degrees_beside_the_flu_attitude(station: Any) -> None:
    gs, svc, port = station
    ap = await Peer(port).start()
    try:
        await wait_for(lambda: svc.connected)
        # right wing down 10 deg, nose up 5 deg, heading 350 deg (north-north-west), as MAVLink sends
        ap.link.send(ap.link.mav.attitude_encode(0, math.radians(10), math.radians(5), math.radians(-10),
                                                 0.0, 0.0, 0.0))
        ap.link.send(ap.link.mav.global_position_int_encode(0, 557855000, 125211000, 53000, 2500, 0, 0, 0, 0))
        # airspeed, groundspeed, heading, throttle, alt (AMSL), climb
        ap.link.send(ap.link.mav.vfr_hud_encode(3.5, 3.25, 350, 45, 53.0, -0.75))
        await wait_for(lambda: gs.bus.latest("vehicle/attitude") is not None
                       and gs.bus.latest("vehicle/global_position") is not None
                       and gs.bus.latest("vehicle/hud") is not None)
    finally:
        await ap.stop()
    hud: VfrHud = gs.bus.latest("vehicle/hud")
    assert (hud.airspeed_mps, hud.groundspeed_mps, hud.heading_deg, hud.throttle_pct, hud.alt_m,
            hud.climb_mps) == pytest.approx((3.5, 3.25, 350.0, 45.0, 53.0, -0.75))
    veh = snapshot(gs)["vehicle"]
    pilot = veh["pilot"]
    assert pilot["roll_deg"] == pytest.approx(10.0, abs=1e-4)
    assert pilot["pitch_deg"] == pytest.approx(5.0, abs=1e-4)
    assert pilot["heading_deg"] == pytest.approx(350.0, abs=1e-4)
    assert pilot["alt_rel_m"] == pytest.approx(2.5)  # above home, not the 53 m above sea level
    assert pilot["groundspeed_mps"] == pytest.approx(3.25)
    assert pilot["climb_mps"] == pytest.approx(-0.75)
    # the API's attitude is unchanged: FLU radians (pitch nose down positive, yaw from east)
    att = veh["attitude"]
    assert att["pitch"] == pytest.approx(math.radians(-5), abs=1e-6)
    assert att["yaw"] == pytest.approx(math.radians(100), abs=1e-6)


async def test_pilot_row_is_empty_before_the_autopilot_speaks(station: Any) -> None:
    gs, _svc, _port = station
    assert snapshot(gs)["vehicle"]["pilot"] == {"roll_deg": None, "pitch_deg": None, "heading_deg": None,
                                                "alt_rel_m": None, "groundspeed_mps": None, "climb_mps": None}


def test_vfr_hud_is_asked_for_with_the_other_streams() -> None:
    from groundstation.vehicle.service import DATA_STREAM_MESSAGES, DEFAULT_STREAM_RATES, mavlink
    assert DEFAULT_STREAM_RATES["VFR_HUD"] > 0
    assert DATA_STREAM_MESSAGES[mavlink.MAV_DATA_STREAM_EXTRA2] == ("VFR_HUD",)
