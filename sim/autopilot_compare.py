"""The same scenario flown by our emulated ArduPilot and by the real ArduCopter (SITL, JSON backend).

One timeline, in simulated seconds from a settled hover at 2 m with the 2 kg plate at the tip:

| t (s) | event | window measured |
| --- | --- | --- |
| 0 | flexible (sigma 0) | |
| 5 | tip impulse 2 N s east | `impact_flexible`: 8 s |
| 13 | flexible -> rigid at 1/7.8 per s | `to_rigid_2kg`: 10 s |
| 25 | the same impulse | `impact_rigid`: 8 s |
| 33 | rigid -> flexible | `to_flexible_2kg`: 10 s |
| 45 | the plate released (0 kg) | |
| 55 | flexible -> rigid | `to_rigid_0kg`: 10 s |
| 67 | rigid -> flexible | `to_flexible_0kg`: 10 s |

Per window: the UAV tilt sqrt(roll^2 + pitch^2) RMS and peak (deg), and the tip's swing relative
to the UAV (RMS of its horizontal offset around the mean, mm). The emulated run steps
`FullModel` in its own position control; the SITL run puts `FullModel` in control "external"
behind `sim.sitl_backend.SitlBackend`, takes off with GUIDED + NAV_TAKEOFF over MAVLink and runs
the same timeline from the model's own clock once it hovers.

    python -m groundstation.sim.autopilot_compare --sitl PATH/arducopter [--speedup 10]
    python -m groundstation.sim.autopilot_compare --goto [--sitl PATH/arducopter]   # a 3 m move
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundstation.sim.dynamics import FullModel

DT = 1.0 / 800.0
RAMP_PER_S = 1.0 / 7.8
IMPULSE_N_S = (2.0, 0.0, 0.0)
SETTLE_S = 8.0  # hover this long before the timeline starts
HOVER_Z_M = 2.0
WINDOWS: tuple[tuple[str, float, float], ...] = (
    ("impact_flexible", 5.0, 13.0),
    ("to_rigid_2kg", 13.0, 23.0),
    ("impact_rigid", 25.0, 33.0),
    ("to_flexible_2kg", 33.0, 43.0),
    ("to_rigid_0kg", 55.0, 65.0),
    ("to_flexible_0kg", 67.0, 77.0),
)
END_S = 78.0


@dataclass
class Timeline:
    """Applies the events to a model and collects the windows' samples (call `step` per dt)."""

    t0: float | None = None
    target: float = 0.0
    done: set[str] = field(default_factory=set)
    samples: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    times: dict[str, list[float]] = field(default_factory=dict)

    def step(self, m: Any, dt: float) -> bool:
        """Before each model step: the events due, and a sample; False once the timeline ended."""
        if self.t0 is None:
            return True
        t = m.t - self.t0
        for name, at, action in (("impact1", 5.0, "impulse"), ("rigid1", 13.0, "rigid"),
                                 ("impact2", 25.0, "impulse"), ("flex1", 33.0, "flexible"),
                                 ("release", 45.0, "release"), ("rigid2", 55.0, "rigid"),
                                 ("flex2", 67.0, "flexible")):
            if t >= at and name not in self.done:
                self.done.add(name)
                if action == "impulse":
                    m.apply_tip_impulse(IMPULSE_N_S)
                elif action == "rigid":
                    self.target = 1.0
                elif action == "flexible":
                    self.target = 0.0
                else:
                    m.payload_kg = 0.0
        s = m.sigma
        if s != self.target:
            step = RAMP_PER_S * dt
            m.sigma = min(self.target, s + step) if self.target > s else max(self.target, s - step)
        roll, pitch, _ = (float(v) for v in m.attitude)
        tip, pos = m.tip_position(), m.position
        for name, a, b in WINDOWS:
            if a <= t < b:
                self.samples.setdefault(name, []).append(
                    (math.hypot(roll, pitch), float(tip[0] - pos[0]), float(tip[1] - pos[1])))
                self.times.setdefault(name, []).append(t)
        return t < END_S

    def metrics(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for name, _, _ in WINDOWS:
            xs = self.samples.get(name, [])
            if not xs:
                continue
            tilt = [x[0] for x in xs]
            mx = sum(x[1] for x in xs) / len(xs)
            my = sum(x[2] for x in xs) / len(xs)
            swing = math.sqrt(sum((x[1] - mx) ** 2 + (x[2] - my) ** 2 for x in xs) / len(xs))
            out[name] = {"tilt_rms_deg": math.degrees(math.sqrt(sum(v * v for v in tilt) / len(tilt))),
                         "tilt_max_deg": math.degrees(max(tilt)), "tip_swing_rms_mm": 1000.0 * swing}
            out[name].update(decay(self.times.get(name, []), tilt))
        return out


@dataclass
class GotoTimeline:
    """A 3 m GUIDED move, the link set to `sigma` 5 s before: the peak tilt over the 12 s after.

    `goto` is set by the runner: how to send the setpoint (ENU m) to whoever flies the model."""

    sigma: float
    distance_m: float = 3.0
    t0: float | None = None
    goto: Callable[[float, float, float], None] | None = None
    sent: bool = False
    tilt_max: float = 0.0
    arrived_s: float | None = None

    def step(self, m: Any, dt: float) -> bool:
        if self.t0 is None:
            return True
        t = m.t - self.t0
        m.sigma = self.sigma
        if t >= 5.0 and not self.sent and self.goto is not None:
            self.goto(self.distance_m, 0.0, HOVER_Z_M)
            self.sent = True
        if self.sent:
            roll, pitch, _ = (float(v) for v in m.attitude)
            self.tilt_max = max(self.tilt_max, math.hypot(roll, pitch))
            if self.arrived_s is None and abs(float(m.position[0]) - self.distance_m) < 0.05:
                self.arrived_s = t - 5.0
        return t < 17.0

    def metrics(self) -> dict[str, dict[str, float]]:
        return {f"goto_sigma{self.sigma:g}": {"tilt_max_deg": math.degrees(self.tilt_max),
                                               "arrived_s": -1.0 if self.arrived_s is None else self.arrived_s}}


def decay(ts: list[float], tilt: list[float]) -> dict[str, float]:
    """Frequency and damping ratio of the ringing, from the successive peaks of the tilt's
    magnitude (one peak per half period), the log decrement of the first few."""
    peaks: list[tuple[float, float]] = []
    top = max(tilt, default=0.0)
    for i in range(1, len(tilt) - 1):
        if tilt[i] >= tilt[i - 1] and tilt[i] > tilt[i + 1] and tilt[i] > 0.1 * top:
            if not peaks or ts[i] - peaks[-1][0] > 0.2:  # sensor noise makes close double peaks
                peaks.append((ts[i], tilt[i]))
    if len(peaks) < 3:
        return {}
    peaks = peaks[:6]
    half = (peaks[-1][0] - peaks[0][0]) / (len(peaks) - 1)
    delta = 2.0 * math.log(peaks[0][1] / peaks[-1][1]) / (len(peaks) - 1)  # per full period
    return {"ring_hz": 1.0 / (2.0 * half), "zeta": delta / math.sqrt(4.0 * math.pi ** 2 + delta ** 2)}


def run_emulated(payload_kg: float = 2.0, tl: Timeline | GotoTimeline | None = None) -> dict[str, dict[str, float]]:
    """Our ArduPilot emulation: `FullModel` hovering in position control, stepped headless."""
    m = FullModel(payload_kg=payload_kg, start="air")
    tl = Timeline() if tl is None else tl
    if isinstance(tl, GotoTimeline):
        tl.goto = lambda x, y, z: setattr(m, "position_setpoint", [x, y, z])
    m.step_many(int(SETTLE_S / DT), DT)
    tl.t0 = m.t
    while tl.step(m, DT):
        m.step(DT)
    return tl.metrics()


async def run_sitl(binary: str, instance: int = 5, speedup: float = 10.0, payload_kg: float = 2.0,
                   timeout_s: float = 900.0, log: Callable[[str], None] = print,
                   tl: Timeline | GotoTimeline | None = None) -> dict[str, dict[str, float]]:
    """The real ArduCopter: SITL with `--model JSON`, flying `FullModel` through the backend."""
    from groundstation.devices.mavlink.link import MavlinkLink, mavlink
    from groundstation.sim.sitl import SitlProcess, json_port
    from groundstation.sim.sitl_backend import SitlBackend

    m = FullModel(payload_kg=payload_kg, start="ground")
    tl = Timeline() if tl is None else tl
    finished = asyncio.Event()

    def before(dt: float) -> None:
        if not tl.step(m, dt):
            finished.set()

    backend = SitlBackend(m, json_port(instance), speedup=0.0, before_step=before)
    await backend.start()
    hb: dict[str, Any] = {}
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=lambda msg: hb.update(
        {"mode": msg.custom_mode, "armed": bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)})
        if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1 else None,
        source_system=255, source_component=190)
    await link.start()
    assert link.local_address is not None
    parm = Path(__file__).with_name("sitl_copter.parm")
    proc = SitlProcess(binary, instance, link.local_address[1], model="JSON:127.0.0.1", speedup=speedup,
                       defaults=[parm], extra=["--rate", "800"]).start()
    t_wall = time.monotonic()
    try:
        def cmd(c: int, *p: float) -> None:
            q = list(p) + [0.0] * (7 - len(p))
            link.send(link.mav.command_long_encode(1, 1, c, 0, *q))

        def goto(x: float, y: float, z: float) -> None:  # a GUIDED position target, NED: north = ENU y
            link.send(link.mav.set_position_target_local_ned_encode(
                0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b110111111000, y, x, -z, 0, 0, 0, 0, 0, 0, 0, 0))

        if isinstance(tl, GotoTimeline):
            tl.goto = goto

        hover_since: float | None = None
        while not finished.is_set():
            if time.monotonic() - t_wall > timeout_s:
                raise TimeoutError(f"SITL run not finished in {timeout_s:g} s (sim t {m.t:.1f} s)")
            if not proc.running():
                raise RuntimeError("SITL exited:\n" + proc.output())
            if tl.t0 is None:
                link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4))
                if hb.get("mode") != 4:
                    cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
                elif not hb.get("armed"):
                    cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                elif m.position[2] < 0.2:
                    cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, HOVER_Z_M)
                elif abs(m.position[2] - HOVER_Z_M) < 0.15:
                    hover_since = hover_since if hover_since is not None else m.t
                    if m.t - hover_since >= SETTLE_S:
                        tl.t0 = m.t
                        log(f"sitl: hovering at sim t {m.t:.1f} s ({time.monotonic() - t_wall:.0f} s wall)")
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(finished.wait(), 0.5)
    finally:
        proc.stop()
        await link.stop()
        await backend.stop()
    log(f"sitl: done in {time.monotonic() - t_wall:.0f} s wall, {backend.frames} frames")
    return tl.metrics()


def table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """A markdown table: one row per window, emulated | SITL per metric."""
    names = list(results)
    extra = []
    for w in ("impact_flexible", "impact_rigid"):
        for n in names:
            d = results[n].get(w, {})
            if "zeta" in d:
                extra.append(f"{w}, {n}: ringing {d['ring_hz']:.2f} Hz, damping ratio {d['zeta']:.3f}")
    lines = ["| window | " + " | ".join(f"tilt RMS / max (deg), {n}" for n in names) + " | "
             + " | ".join(f"tip swing RMS (mm), {n}" for n in names) + " |",
             "|---|" + "---|" * (2 * len(names))]
    for w, _, _ in WINDOWS:
        cells = []
        for n in names:
            r = results[n].get(w)
            cells.append(f"{r['tilt_rms_deg']:.2f} / {r['tilt_max_deg']:.2f}" if r else "-")
        for n in names:
            r = results[n].get(w)
            cells.append(f"{r['tip_swing_rms_mm']:.0f}" if r else "-")
        lines.append(f"| {w} | " + " | ".join(cells) + " |")
    return "\n".join(lines + [""] + extra)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sitl", help="the arducopter SITL binary (without: the emulated run only)")
    ap.add_argument("--instance", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=10.0)
    ap.add_argument("--goto", action="store_true",
                    help="instead: a 3 m GUIDED move with the 2 kg, flexible then rigid (the peak tilt)")
    args = ap.parse_args(argv)
    if args.goto:
        for sigma in (0.0, 1.0):
            rows = {"emulated": run_emulated(tl=GotoTimeline(sigma))}
            if args.sitl:
                rows["ArduCopter SITL"] = asyncio.run(run_sitl(
                    args.sitl, args.instance, args.speedup, log=lambda s: print(s, file=sys.stderr),
                    tl=GotoTimeline(sigma)))
            for name, r in rows.items():
                for w, v in r.items():
                    arrived = f"arrived within 5 cm after {v['arrived_s']:.1f} s" if v["arrived_s"] >= 0 \
                        else "did not arrive within 12 s"
                    print(f"{w}, {name}: peak tilt {v['tilt_max_deg']:.1f} deg, {arrived}")
        return 0
    results = {"emulated": run_emulated()}
    if args.sitl:
        results["ArduCopter SITL"] = asyncio.run(run_sitl(args.sitl, args.instance, args.speedup,
                                                          log=lambda s: print(s, file=sys.stderr)))
    print(table(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
