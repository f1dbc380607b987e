"""The pick-and-place flight of the paper (VSL standalone and with LiCAS), shared by examples.

Pick-up point A (the UAV's start), release point B 3 m east. Sequence (paper Fig. "Full
sequence"): approach A, stiffen (per strategy), descend and insert the tip / grasp, lift the
box, relax (per strategy), transit to B, stiffen, descend, release, climb.

Strategies: "flexible" (never switch), "rigid" (rigid all along), "combined" (the operator's
switching: rigid at A and B, flexible in transit), "scheduler" (groundstation's scheduler with
target points A and B, and the phase "transit" from the mission after the lift; the mission
never commands the stiffness, it waits for the link before the next step as a pilot would).
"""

from __future__ import annotations

import time
from typing import Any

from _metrics import QUICK, Sampler, quick, set_stiffness

RELEASE_DX_M = 3.0
CRUISE_Z_M = 2.0
WORK_Z_M = 1.5  # the tip 1 m lower: in the box
BOX_KG = 2.0  # the paper's box with a 2 kg plate inside (VSL standalone)


async def stiffness(gs: Any, strategy: str, want: str) -> None:
    """Set the link for the next step as the strategy does it."""
    if strategy == "combined":
        await set_stiffness(gs, want)
    elif strategy == "scheduler":
        # The mission tells the scheduler the phase (transit) or hands back to the target
        # points (None); the scheduler switches, and a careful pilot waits for the link.
        await gs.scheduler.set_phase("transit" if want == "flexible" else None)
        lo, hi = (0.95, 1.0) if want == "rigid" else (0.0, 0.05)
        # Up to a minute: the scheduler waits for a calm tip (settle), its dwell and the 7.8 s
        # transition, and a swinging arrival at A can take two rounds of that.
        await gs.wait_for(lambda s: lo <= (s["vsl"]["sigma"] or 0) <= hi, timeout=60,
                          what=f"the scheduler's {want} link", links=["vsl"])


async def window(gs: Any, sampler: Sampler, strategy: str, name: str | None) -> None:
    """Open the measuring window `name` ("pick-up", "transit", "release"), or close it (None).

    The sampler files what follows under `<strategy>/<name>`, and the recording gets the marker
    "<name> (<strategy>)" / "end of <name> (<strategy>)": `groundstation report` measures the
    same window from the log (a phase runs from its marker to the next marker).
    """
    if name is None:
        if sampler.label is not None:
            await gs.record.marker(f"end of {sampler.label.split('/', 1)[1]} ({strategy})")
        sampler.label = None
        return
    await gs.record.marker(f"{name} ({strategy})")
    sampler.label = f"{strategy}/{name}"


async def fly(gs: Any, strategy: str, sampler: Sampler, box_kg: float = BOX_KG,
              grasp: Any = None, release: Any = None, home: Any = None,
              tolerance_m: float = 0.15) -> dict[str, Any]:
    """One pick-and-place; the figures of its pickup, transit and release windows.

    Args:
        gs: the mission's client.
        strategy: "flexible", "rigid", "combined" or "scheduler".
        sampler: where the windows are filed (labels `<strategy>/<window>`).
        box_kg: the parcel's mass.
        grasp / release: optional coroutines run at the pick-up / release (LiCAS arms).
        home: the pick-up point A (x, y), default where the UAV is now.
        tolerance_m: of the position waits at the work height.
    """
    if home is None:
        home = (await gs.state())["vehicle"]["position"]
    ax, ay = float(home[0]), float(home[1])
    bx, by = ax + RELEASE_DX_M, ay
    if strategy == "scheduler":
        await gs.scheduler.set_targets([
            {"kind": "pickup", "x": ax, "y": ay, "z": 0.0, "radius_m": 0.6, "name": "box"},
            {"kind": "release", "x": bx, "y": by, "z": 0.0, "radius_m": 0.6, "name": "case"}])
        await gs.scheduler.set_phase(None)
        await gs.scheduler.enable("combined")
    else:
        await gs.scheduler.disable()
        await set_stiffness(gs, "rigid" if strategy == "rigid" else "flexible")
    await gs.vehicle.set_mode("GUIDED")
    t0 = time.monotonic()
    await gs.phase(f"{strategy}: approach pick-up")
    await gs.vehicle.goto(ax, ay, CRUISE_Z_M, tolerance=0.2, timeout=45)
    await stiffness(gs, strategy, "rigid")
    await gs.phase(f"{strategy}: descend and insert")
    await gs.vehicle.goto(ax, ay, WORK_Z_M, tolerance=tolerance_m, timeout=45)
    await window(gs, sampler, strategy, "pick-up")
    # Aligning the tip with the box, the paper's critical step: the tip touches the box's edge.
    for push in ([0.4, 0.2, 0.0], [-0.3, 0.3, 0.0]):
        await gs.sim.impact(push)
        await gs.sleep(quick(2.0, 1.5))
    if grasp is not None:
        await grasp()
    await gs.sim.parcel_attach(box_kg)
    await window(gs, sampler, strategy, None)
    await gs.phase(f"{strategy}: lift")
    await gs.vehicle.goto(ax, ay, CRUISE_Z_M, tolerance=0.2, timeout=45)
    await stiffness(gs, strategy, "flexible")
    await gs.phase(f"{strategy}: transit")
    await window(gs, sampler, strategy, "transit")
    await gs.vehicle.goto(bx, by, CRUISE_Z_M, tolerance=0.2, timeout=60)
    await window(gs, sampler, strategy, None)
    await stiffness(gs, strategy, "rigid")
    await gs.phase(f"{strategy}: descend and release")
    await gs.vehicle.goto(bx, by, WORK_Z_M, tolerance=tolerance_m, timeout=45)
    await window(gs, sampler, strategy, "release")
    await gs.sleep(quick(3.0, 1.5))
    if release is not None:
        await release()
    await gs.sim.parcel_release()
    await window(gs, sampler, strategy, None)
    await gs.vehicle.goto(bx, by, CRUISE_Z_M, tolerance=0.2, timeout=45)
    task_s = time.monotonic() - t0
    if not QUICK:  # quick mode: the next flight's approach brings the UAV back to A
        await gs.phase(f"{strategy}: back to the start")
        await stiffness(gs, strategy, "flexible")
        await gs.vehicle.goto(ax, ay, CRUISE_Z_M, tolerance=0.2, timeout=40)
    if strategy == "scheduler":
        st = await gs.scheduler.status()
        await gs.scheduler.disable()
    else:
        st = {}
    await gs.vehicle.set_mode("LOITER")
    pick = sampler.summary(f"{strategy}/pick-up")
    transit = sampler.summary(f"{strategy}/transit")
    rel = sampler.summary(f"{strategy}/release")
    return {
        "tip_alpha_rms_pickup_deg": pick.get("tip_alpha_rms_deg"),
        "tip_swing_rms_pickup_m": pick.get("tip_swing_rms_m"),
        "uav_tilt_rms_transit_deg": transit.get("uav_tilt_rms_deg"),
        # the peak does not depend on how long the goto takes to settle at B (the RMS does)
        "uav_tilt_max_transit_deg": transit.get("uav_tilt_max_deg"),
        "tip_alpha_rms_release_deg": rel.get("tip_alpha_rms_deg"),
        "task_time_s": round(task_s, 1),
        "automatic_switches": [f"{h['mode']}: {h['reason']}" for h in st.get("history", [])],
    }
