"""The emulation's tuning held against the real ArduCopter (docs/comparison.md section 3): a 3 m
GUIDED move with the 2 kg at a flexible link, flown by ArduCopter SITL through the JSON backend
(`sim/autopilot_compare.py --goto`), and by our emulated ArduPilot. Skips without the SITL
binary (tests/vehicle/test_sitl.py). SITL instance 4, x10.
"""

from __future__ import annotations

import asyncio

import pytest

from groundstation.sim.autopilot_compare import GotoTimeline, run_emulated, run_sitl
from tests.support.sitl import BINARY, free_sitl_instance

pytestmark = [pytest.mark.slow, pytest.mark.skipif(BINARY is None, reason="no ArduCopter SITL binary (set GROUNDSTATION_SITL)")]


def test_a_flexible_transit_leans_as_much_under_arducopter_as_emulated() -> None:
    assert BINARY is not None
    sitl = asyncio.run(run_sitl(str(BINARY), instance=free_sitl_instance(), speedup=10.0, timeout_s=300.0, log=lambda _s: None,
                                tl=GotoTimeline(0.0)))["goto_sigma0"]
    emulated = run_emulated(tl=GotoTimeline(0.0))["goto_sigma0"]
    # ArduCopter accelerates at WPNAV_ACCEL 2.5 m/s^2: ~atan(2.5 / g) = 14 deg (measured 15.0)
    assert 12.0 < sitl["tilt_max_deg"] < 18.0, sitl
    assert abs(emulated["tilt_max_deg"] - sitl["tilt_max_deg"]) < 0.2 * sitl["tilt_max_deg"], (emulated, sitl)
    assert 0.0 < sitl["arrived_s"] < 6.0, sitl
