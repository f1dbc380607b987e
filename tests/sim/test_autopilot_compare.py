"""sim/autopilot_compare.py, the emulated half (the SITL half needs the binary: docs/comparison.md)."""

from __future__ import annotations

from groundstation.sim.autopilot_compare import WINDOWS, run_emulated, table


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
