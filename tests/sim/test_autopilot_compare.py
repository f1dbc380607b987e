"""sim/autopilot_compare.py, the emulated half (the SITL half needs the binary: docs/comparison.md)."""

from __future__ import annotations

from groundstation.sim.autopilot_compare import WINDOWS, GotoTimeline, run_emulated, table


def test_the_emulated_run_measures_every_window_and_shows_the_papers_impact_claim() -> None:
    r = run_emulated()
    assert set(r) == {w for w, _, _ in WINDOWS}
    # the paper: a blow at the tip reaches the UAV through a rigid link, not a flexible one
    assert r["impact_rigid"]["tilt_max_deg"] > 1.5 * r["impact_flexible"]["tilt_max_deg"]
    # and the flexible link lets the tip swing relative to the UAV where the rigid one carries it
    assert r["to_rigid_2kg"]["tip_swing_rms_mm"] < r["impact_flexible"]["tip_swing_rms_mm"]
    text = table({"emulated": r})
    rows = text.split("\n\n")[0].splitlines()
    assert len(rows) == len(WINDOWS) + 2 and "impact_rigid" in text
    # the rigid link rings lightly damped under the emulated controller (docs/comparison.md)
    assert 0.0 < r["impact_rigid"]["zeta"] < r["impact_flexible"]["zeta"]
    assert "damping ratio" in text


def test_the_emulated_goto_leans_as_arducopter_shapes_it() -> None:
    """ArduCopter's GUIDED target (WPNAV_ACCEL 2.5 m/s^2) leans a flexible transit to ~atan(2.5/g)
    = 14 deg; a rigid 2 kg link adds its rocking, up to the lean limit, and still arrives."""
    flexible = run_emulated(tl=GotoTimeline(0.0))["goto_sigma0"]
    rigid = run_emulated(tl=GotoTimeline(1.0))["goto_sigma1"]
    assert 12.0 < flexible["tilt_max_deg"] < 17.0, flexible
    assert rigid["tilt_max_deg"] > 1.5 * flexible["tilt_max_deg"], rigid
    assert 0.0 < flexible["arrived_s"] < 5.0 and 0.0 < rigid["arrived_s"] < 6.0
