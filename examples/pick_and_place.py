"""The simulated pick-and-place flown WITH the autonomous stiffness scheduler, against flexible only.

The scheduler (policy "combined") gets the pick-up and release points; it makes the link rigid
over them and flexible in transit (the mission tells it the phase), and flexible whenever a
disturbance crosses its thresholds. The mission only flies, and waits for the rigid link before
a precise step, like a pilot. The same pick-and-place is flown first with the link flexible all
along (the paper's baseline), so the mission's figures and its log's report
(`groundstation report LOG.mcap`, `phases` in metrics.json) compare the two: the paper's result
is less tip oscillation at pick-up with the scheduler and no more UAV attitude deviation in
transit.

    groundstation mission run examples/pick_and_place.py
"""

from __future__ import annotations

from _metrics import Sampler, hover_ready, start_recording, stop_recording, table
from _pickplace import fly

# Both strategies fly the transit with the link flexible; the peak tilt of two such live legs
# differs by up to ~15 % (the UAV's and the tip's state when the leg starts): "no more attitude
# deviation" allows 25 % (as `groundstation.report.analysis.TRANSIT_TOLERANCE`, the report's claim).
# The RMS over the leg is printed too but not compared: it shrinks the longer the goto takes
# to settle at B.
TRANSIT_TOLERANCE = 1.25


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: VSL alone, scheduler on")
    await gs.sim.payload(0.0)
    log = await start_recording(gs, "pick_and_place")
    try:
        home = await hover_ready(gs)
        rows = {}
        async with Sampler(gs) as sampler:
            for strategy in ("flexible", "scheduler"):
                rows[strategy] = await fly(gs, strategy, sampler, home=home)
    finally:
        await stop_recording(gs)
    await gs.sim.payload(2.0)
    print(table(rows, ["tip_alpha_rms_pickup_deg", "tip_swing_rms_pickup_m", "uav_tilt_rms_transit_deg",
                       "uav_tilt_max_transit_deg", "task_time_s"]))
    for line in rows["scheduler"]["automatic_switches"]:
        print("  automatic switch ->", line)
    f, s = rows["flexible"], rows["scheduler"]
    return {"experiment": "pick-and-place with the scheduler", "log": log, "results": rows,
            "paper_result_reproduced": {
                "less tip oscillation at pick-up with the scheduler":
                    (s["tip_alpha_rms_pickup_deg"] or 0) < (f["tip_alpha_rms_pickup_deg"] or 0),
                "no more UAV attitude deviation in transit (peak tilt)":
                    (s["uav_tilt_max_transit_deg"] or 0) <= TRANSIT_TOLERANCE * (f["uav_tilt_max_transit_deg"] or 0)}}
