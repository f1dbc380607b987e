"""The paper's fan experiment: a continuous aerodynamic force at the VSL tip while hovering.

"With the VSL in flexible configuration the tip oscillates while the UAV remains stable ...
using the rigid configuration the VSL tip shows a larger angular and position deviation that is
transmitted mechanically to the UAV position and attitude." An empty box at the tip (payload
0.2 kg) makes the perturbation noticeable.

    groundstation mission run examples/fans.py
"""

from __future__ import annotations

from _metrics import Sampler, hover_ready, quick, set_stiffness, start_recording, stop_recording, table

FAN_N = [0.0, 2.5, 0.0]  # two fans pushing the tip towards +y
GUST_N = 1.0
GUST_HZ = 0.6
WINDOW_S = quick(15.0, 6.0)


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: empty box at the tip, hover")
    await gs.sim.payload(0.2)
    log = await start_recording(gs, "fans")
    try:
        await hover_ready(gs)
        rows = {}
        async with Sampler(gs) as sampler:
            for config in ("flexible", "rigid"):
                await gs.phase(f"{config}: stiffness")
                await set_stiffness(gs, config)
                await gs.phase(f"{config}: fans on")
                await gs.sim.fan(FAN_N, gust_n=GUST_N, gust_hz=GUST_HZ)
                await gs.sleep(2.0)  # the steady deflection builds up
                sampler.label = config
                await gs.sleep(WINDOW_S)
                sampler.label = None
                await gs.sim.fan_off()
                await gs.phase(f"{config}: fans off")
                await gs.sleep(quick(4.0, 2.0))
                rows[config] = sampler.summary(config)
    finally:
        await stop_recording(gs)
    await gs.sim.payload(2.0)
    keys = ["uav_tilt_max_deg", "uav_tilt_rms_deg", "uav_pos_dev_max_m", "tip_alpha_rms_deg",
            "tip_bend_rms_deg", "tip_swing_rms_m"]
    print(table(rows, keys))
    f, r = rows["flexible"], rows["rigid"]
    return {"experiment": "fans at the tip", "log": log, "results": rows,
            "paper_result_reproduced": {
                "UAV attitude deviation larger when rigid":
                    r.get("uav_tilt_rms_deg", 0) > f.get("uav_tilt_rms_deg", 0),
                "UAV position deviation larger when rigid":
                    r.get("uav_pos_dev_max_m", 0) > f.get("uav_pos_dev_max_m", 0)}}
