"""The paper's VSL-standalone pick-and-place: flexible only against combined flexible/rigid.

No payload at the tip; the tip slides into a hole of the box (2 kg plate inside) and lifts it.
"The VSL tip oscillation is noticeable, specially during the pickup step ... [combined] confirms
a significant reduction in VSL tip oscillations while the rigid VSL is in use."

    groundstation mission run examples/pick_and_place_vsl.py
"""

from __future__ import annotations

from _metrics import Sampler, hover_ready, start_recording, stop_recording, table
from _pickplace import fly


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: VSL alone, no payload")
    await gs.sim.payload(0.0)
    log = await start_recording(gs, "pick_and_place_vsl")
    try:
        home = await hover_ready(gs)
        rows = {}
        async with Sampler(gs) as sampler:
            for strategy in ("flexible", "combined"):
                rows[strategy] = await fly(gs, strategy, sampler, home=home)
    finally:
        await stop_recording(gs)
    await gs.sim.payload(2.0)
    keys = ["tip_alpha_rms_pickup_deg", "tip_swing_rms_pickup_m", "uav_tilt_rms_transit_deg", "task_time_s"]
    print(table(rows, keys))
    f, c = rows["flexible"], rows["combined"]
    return {"experiment": "VSL standalone pick-and-place", "log": log, "results": rows,
            "paper_result_reproduced": {
                "less tip oscillation at pick-up when combined":
                    (c["tip_alpha_rms_pickup_deg"] or 0) < (f["tip_alpha_rms_pickup_deg"] or 0)}}
