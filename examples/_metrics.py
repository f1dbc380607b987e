"""What the example missions measure, from the ground station's own snapshots.

`Sampler` polls `/api/state` (about 20 Hz) in the background and files every sample under the
label that is current (`sampler.label = "pickup"`); `summary(label)` gives the figures the
paper compares: the tip's oscillation, the UAV's attitude deviation and position deviation.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

from groundstation.client import Refused

# `GS_MISSION_QUICK=1`: the same missions with fewer impacts and shorter holds (tests, CI).
QUICK = os.environ.get("GS_MISSION_QUICK", "") not in ("", "0")


def quick(full: float, short: float) -> float:
    """`short` in quick mode, `full` otherwise."""
    return short if QUICK else full


async def set_stiffness(gs: Any, mode: str, timeout_s: float = 25.0, attempts: int = 3) -> None:
    """`gs.vsl.set(mode)`, tried again when the VSL node refuses with a momentary fault.

    On a loaded machine (or a noisy serial line) the node can see its controller silent for
    half a second and refuse one command; a pilot would simply ask again.

    Args:
        gs: the mission's client.
        mode: "rigid" or "flexible".
        timeout_s: of each attempt, s.
        attempts: how many times to ask.
    """
    from groundstation.client import Refused

    for k in range(attempts):
        try:
            await gs.vsl.set(mode, timeout=timeout_s)
            return
        except Refused as exc:
            if k == attempts - 1 or "fault" not in str(exc):
                raise
            print(f"(vsl.set({mode!r}) refused: {exc}; asking again)", flush=True)
            await gs.sleep(1.0)


@dataclass
class Sample:
    t: float
    pos: tuple[float, float, float]
    tilt: float  # sqrt(roll^2 + pitch^2), rad
    rp: tuple[float, float]  # (roll, pitch), rad
    alpha: tuple[float, float] | None
    tip: tuple[float, float, float] | None
    sigma: float | None
    load_n: float | None


@dataclass
class Sampler:
    """Background sampling of the snapshot, filed by label.

    Args:
        gs: the mission's client.
        rate_hz: sampling rate.
    """

    gs: Any
    rate_hz: float = 20.0
    label: str | None = None
    samples: dict[str, list[Sample]] = field(default_factory=dict)
    _task: asyncio.Task[None] | None = None

    async def _run(self) -> None:
        while True:
            s = await self.gs.state()
            lab = self.label
            v, vsl = s.get("vehicle") or {}, s.get("vsl") or {}
            att, pos = v.get("attitude"), v.get("position")
            if lab is not None and att and pos:
                tip = (vsl.get("tip") or {})
                self.samples.setdefault(lab, []).append(Sample(
                    time.monotonic(), tuple(pos), math.hypot(att["roll"], att["pitch"]),  # type: ignore[arg-type]
                    (att["roll"], att["pitch"]),
                    tuple(tip["alpha"]) if tip.get("alpha") else None,  # type: ignore[arg-type]
                    tuple(tip["position"]) if tip.get("position") else None,  # type: ignore[arg-type]
                    vsl.get("sigma"), vsl.get("load_n")))
            await asyncio.sleep(1.0 / self.rate_hz)

    async def __aenter__(self) -> Sampler:
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task

    def summary(self, label: str) -> dict[str, Any]:
        """Figures of one window: tilt max/RMS (deg), alpha RMS/peak (deg), tip swing (m)."""
        ss = self.samples.get(label, [])
        if len(ss) < 2:
            return {"samples": len(ss)}
        tilts = [s.tilt for s in ss]
        alphas = [math.hypot(*s.alpha) for s in ss if s.alpha is not None]
        p0 = ss[0].pos
        out: dict[str, Any] = {
            "samples": len(ss),
            "duration_s": round(ss[-1].t - ss[0].t, 1),
            "uav_tilt_max_deg": round(math.degrees(max(tilts)), 2),
            "uav_tilt_rms_deg": round(math.degrees(_rms(tilts)), 2),
            "uav_pos_dev_max_m": round(max(math.dist(s.pos, p0) for s in ss), 3),
        }
        if alphas:
            out["tip_alpha_rms_deg"] = round(math.degrees(_rms(alphas)), 2)
            out["tip_alpha_peak_deg"] = round(math.degrees(max(alphas)), 2)
            # The link's own bending, alpha - (roll, pitch): a rigid link has none (docs/frames.md).
            bends = [math.hypot(s.alpha[0] - s.rp[0], s.alpha[1] - s.rp[1]) for s in ss if s.alpha is not None]
            out["tip_bend_rms_deg"] = round(math.degrees(_rms(bends)), 2)
        rel = [(s.tip[0] - s.pos[0], s.tip[1] - s.pos[1]) for s in ss if s.tip is not None]
        if rel:
            mx = sum(r[0] for r in rel) / len(rel)
            my = sum(r[1] for r in rel) / len(rel)
            out["tip_swing_rms_m"] = round(_rms([math.hypot(r[0] - mx, r[1] - my) for r in rel]), 3)
        return out


def _rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else 0.0


def table(rows: dict[str, dict[str, Any]], keys: list[str]) -> str:
    """A small markdown table: one row per trial, one column per key."""
    head = "| trial | " + " | ".join(keys) + " |"
    sep = "|---" * (len(keys) + 1) + "|"
    lines = [head, sep]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(str(r.get(k, "-")) for k in keys) + " |")
    return "\n".join(lines)


async def start_recording(gs: Any, name: str) -> str | None:
    """Start a recording if the ground station has a recorder; its file, or None."""
    from groundstation.client import GroundStationError, Refused

    try:
        res = await gs.record.start()
    except Refused:  # already recording (`--record`): that log has this mission too
        res = await gs.request("GET", "/api/record")
    except GroundStationError as exc:
        print(f"(not recording: {exc})")
        return None
    return str(res.get("path") or res.get("file") or name)


async def stop_recording(gs: Any) -> None:
    from groundstation.client import GroundStationError

    with contextlib.suppress(GroundStationError):
        await gs.record.stop()


ARM_WAIT_S = 120.0  # how long a take-off from the ground retries an autopilot not ready to arm


async def hover_ready(gs: Any, z: float = 2.0, arm_wait_s: float = ARM_WAIT_S) -> list[float]:
    """Make sure the vehicle hovers in position hold; its position.

    The simulator's emulated autopilot starts in the air (armed, position hold); a landed
    vehicle (the real ArduCopter: `groundstation demo --autopilot sitl`) takes off to `z`
    through `POST /api/vehicle/takeoff`, which arms and switches to GUIDED first (a landed
    ArduCopter ignores a GUIDED goto). Returns the hover position, ENU m.
    """
    s = await gs.wait_for(lambda s: s["vehicle"]["connected"] and s["vehicle"]["position"] is not None,
                          timeout=60, what="vehicle connected with a position")
    pos = s["vehicle"]["position"]
    if not s["vehicle"]["armed"] or pos[2] < 0.5:
        await gs.phase(f"take-off to {z:g} m")
        # a freshly booted autopilot refuses to arm until its EKF is ready ("Arm: ..."): retry
        deadline = time.monotonic() + arm_wait_s
        while True:
            try:
                await gs.vehicle.takeoff(z, tolerance=0.25, timeout=90)
                break
            except Refused as exc:
                if time.monotonic() > deadline:
                    raise
                print(f"take-off refused, trying again in 3 s: {exc}")
                await asyncio.sleep(3.0)
        pos = await gs.vehicle.position()
    await gs.vehicle.set_mode("LOITER")
    return [float(x) for x in pos]
