"""The paper's first experiment: impacts at the VSL tip while hovering, flexible against rigid.

"External impacts are applied to the VSL tip while the UAV hovered in position mode. During the
flexible configuration the tip exhibits oscillations that are not transmitted to the UAV ...
when the VSL is rigid, coupling increases ... Attitude deviations are larger." (EXPERIMENTS,
Disturbance rejection). 2 kg plate at the tip.

Run against the simulator:  groundstation demo   then
    groundstation mission run examples/hover_impacts.py
The report gives, per configuration, the UAV's attitude deviation and the tip's oscillation
after the impacts; the paper's result is tilt(rigid) > tilt(flexible), and the tip swinging
relative to the UAV (the link's bend, alpha - attitude) more when flexible.
"""

from __future__ import annotations

from _metrics import Sampler, hover_ready, quick, set_stiffness, start_recording, stop_recording, table

IMPULSE_N_S = [2.0, 0.0, 0.0]  # a firm push along +x at the tip
HITS = int(quick(3, 2))
HIT_EVERY_S = quick(4.0, 3.0)


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: 2 kg plate, hover")
    await gs.sim.payload(2.0)
    log = await start_recording(gs, "hover_impacts")
    try:
        await hover_ready(gs)
        rows = {}
        async with Sampler(gs) as sampler:
            for config in ("flexible", "rigid"):
                await gs.phase(f"{config}: stiffness")
                await set_stiffness(gs, config)
                await gs.sleep(quick(3.0, 2.0))  # let the transition's own motion settle
                await gs.phase(f"{config}: impacts")
                sampler.label = config
                for k in range(HITS):
                    await gs.record.marker(f"impact {k + 1} ({config})")
                    await gs.sim.impact(IMPULSE_N_S)
                    await gs.sleep(HIT_EVERY_S)
                sampler.label = None
                rows[config] = sampler.summary(config)
    finally:
        await stop_recording(gs)
    keys = ["uav_tilt_max_deg", "uav_tilt_rms_deg", "uav_pos_dev_max_m", "tip_alpha_rms_deg",
            "tip_alpha_peak_deg", "tip_bend_rms_deg"]
    f, r = rows["flexible"], rows["rigid"]
    verdict = {
        "attitude deviation larger when rigid": r.get("uav_tilt_rms_deg", 0) > f.get("uav_tilt_rms_deg", 0),
        "tip oscillates relative to the UAV more when flexible":
            f.get("tip_bend_rms_deg", 0) > r.get("tip_bend_rms_deg", 0),
    }
    print(table(rows, keys))
    return {"experiment": "hover with impacts", "log": log, "results": rows, "paper_result_reproduced": verdict}
