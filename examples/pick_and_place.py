"""The simulated pick-and-place flown WITH the autonomous stiffness scheduler.

The scheduler (policy "combined") gets the pick-up and release points; it makes the link rigid
over them and flexible in transit, and flexible whenever a disturbance crosses its thresholds.
The mission only flies (and waits for the rigid link before a precise step, like a pilot).
A gust hits the tip in transit to show the disturbance policy at work.

    groundstation mission run examples/pick_and_place.py
"""

from __future__ import annotations

from _metrics import Sampler, hover_ready, start_recording, stop_recording, table
from _pickplace import fly


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: VSL alone, scheduler on")
    await gs.sim.payload(0.0)
    log = await start_recording(gs, "pick_and_place")
    home = await hover_ready(gs)
    async with Sampler(gs) as sampler:
        row = await fly(gs, "scheduler", sampler, home=home)
    await stop_recording(gs)
    await gs.sim.payload(2.0)
    print(table({"scheduler": row}, ["tip_alpha_rms_pickup_deg", "uav_tilt_rms_transit_deg",
                                     "task_time_s"]))
    for line in row["automatic_switches"]:
        print("  automatic switch ->", line)
    return {"experiment": "pick-and-place with the scheduler", "log": log, "results": row}
