"""The paper's last experiment: LiCAS at the tip, a scripted leader picks up a 600 g box and
releases it in the Pelican case; flexible only against combined.

The leader is scripted through the ground station's virtual leader (`gs.teleop.leader`), the
same relay and safety gates as the AC1. "When operated with the flexible VSL oscillations at
the VSL tip were observed but remained within stable limits. Combining stiffness modes
produced limited improvement, likely due to the additional mass of the manipulator."

    groundstation mission run examples/licas_pick_and_place.py
"""

from __future__ import annotations

import asyncio
import contextlib

from _metrics import Sampler, hover_ready, start_recording, stop_recording, table
from _pickplace import fly

from groundstation.client import Refused

# q1..q4 per arm, rad; inside LiCAS A1's limits on both (mirrored) arms.
REST = ([0.0, 0.2, 0.0, 0.6], [0.0, 0.2, 0.0, 0.6])
OPEN = ([0.4, 0.3, 0.2, 1.1], [0.4, 0.3, 0.2, 1.1])
CLOSED = ([0.8, 0.3, 0.2, 0.5], [0.8, 0.3, 0.2, 0.5])


class ScriptedLeader:
    """Streams the current pose at 20 Hz, moving between poses in `move_s`."""

    def __init__(self, gs, pose=REST) -> None:  # type: ignore[no-untyped-def]
        self.gs, self.pose, self.target, self.task = gs, pose, pose, None

    async def run(self) -> None:
        while True:
            step = 0.05 / 1.5  # a pose change in 1.5 s
            self.pose = tuple(
                [a + max(-step, min(step, b - a)) for a, b in zip(cur, tgt, strict=True)]
                for cur, tgt in zip(self.pose, self.target, strict=True))
            try:
                await self.gs.teleop.leader(*self.pose)
            except Refused:
                pass  # not enabled yet, or held by a gate: keep streaming like a real leader
            await asyncio.sleep(0.05)

    async def go(self, pose, settle_s: float = 1.8) -> None:  # type: ignore[no-untyped-def]
        self.target = pose
        await asyncio.sleep(settle_s)


async def main(gs):  # type: ignore[no-untyped-def]
    await gs.phase("setup: LiCAS (2 kg) at the tip")
    await gs.sim.payload(2.0)
    log = await start_recording(gs, "licas_pick_and_place")
    home = await hover_ready(gs)
    leader = ScriptedLeader(gs)
    task = asyncio.get_running_loop().create_task(leader.run())
    try:
        await gs.phase("teleop: virtual leader, align")
        await gs.teleop.enable(source="virtual")
        await gs.wait_for(lambda s: s["teleop"]["state"] == "tracking", timeout=20, what="teleop tracking")

        async def grasp() -> None:
            await gs.record.marker("grasp")
            await leader.go(OPEN)
            await leader.go(CLOSED)

        async def release() -> None:
            await gs.record.marker("release")
            await leader.go(OPEN)

        rows = {}
        async with Sampler(gs) as sampler:
            for strategy in ("flexible", "combined"):
                await leader.go(REST, 0.5)
                rows[strategy] = await fly(gs, strategy, sampler, box_kg=0.6, grasp=grasp, release=release,
                                           home=home, tolerance_m=0.25)
        await leader.go(REST)
        await gs.teleop.disable()
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        await stop_recording(gs)  # a failed mission must not leave the recorder running
    keys = ["tip_alpha_rms_pickup_deg", "tip_swing_rms_pickup_m", "uav_tilt_rms_transit_deg", "task_time_s"]
    print(table(rows, keys))
    f, c = rows["flexible"], rows["combined"]
    gain = None
    if f["tip_alpha_rms_pickup_deg"] and c["tip_alpha_rms_pickup_deg"] is not None:
        gain = round(1 - c["tip_alpha_rms_pickup_deg"] / f["tip_alpha_rms_pickup_deg"], 2)
    return {"experiment": "LiCAS pick-and-place (box into the case)", "log": log, "results": rows,
            "pickup_oscillation_reduction_by_combining": gain}
