"""Issue 22, the pilot's instrument row: in Debian Chromium, while `groundstation sim` flies a
GUIDED goto north-east, the dashboard's roll, pitch and heading cells read what the autopilot's
own ATTITUDE says (NED/FRD, degrees, as QGroundControl shows it), and the altitude, ground speed
and climb cells read GLOBAL_POSITION_INT and VFR_HUD. The autopilot's values come from the
MAVLink stream itself, as a GCS beside us sees it: a `--mavlink-out` output this test listens on.

The check allows for the display's lag: a cell sampled at time t must lie within 2 degrees of the
range the autopilot sent in the `LAG_S` before t. As a control, the FLU values the row showed
before (pitch of the opposite sign, "yaw" = 90 - heading) fail the same check.
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import threading
import time
from bisect import bisect_left, bisect_right
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeVar

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from tests.browser.test_browser import console_errors
from tests.e2e.harness import GsProcess, Ports, Process, free_udp_port, sim_args, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
    pytest.mark.timeout(300),
]
pytest.importorskip("playwright.async_api")

ARTIFACTS = Path(os.environ.get("GROUNDSTATION_TEST_ARTIFACTS", Path(__file__).parents[1] / "artifacts"))
T = TypeVar("T", bound=tuple[float, ...])
LAG_S = 1.0  # the sim -> ground station -> 25 Hz frame -> WebSocket -> page path, on a loaded machine
TOL_DEG = 2.0

# Samples the row's cells every 50 ms into window.__rows (time in seconds, this machine's clock).
SAMPLER = """() => {
  window.__rows = [];
  const txt = (id) => document.getElementById(id).textContent;
  window.__sampler = setInterval(() => {
    window.__rows.push([Date.now() / 1000, txt('att-roll'), txt('att-pitch'), txt('att-heading'),
                        txt('hud-alt'), txt('hud-groundspeed'), txt('hud-climb')]);
  }, 50);
}"""


class MavlinkTap(threading.Thread):
    """The `--mavlink-out` output's far end: every message the autopilot sent, with its arrival time."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True, name="mavlink-tap")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.attitude: list[tuple[float, float, float, float]] = []  # t, roll, pitch, heading (deg)
        self.rel_alt: list[tuple[float, float]] = []  # t, m (GLOBAL_POSITION_INT.relative_alt)
        self.hud: list[tuple[float, float, float]] = []  # t, groundspeed, climb (VFR_HUD)
        self.stopping = False

    def run(self) -> None:
        while not self.stopping:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            now = time.time()
            for m in self.parser.parse_buffer(data) or []:
                t = m.get_type()
                if t == "ATTITUDE":
                    self.attitude.append((now, math.degrees(m.roll), math.degrees(m.pitch),
                                          math.degrees(m.yaw) % 360.0))
                elif t == "GLOBAL_POSITION_INT":
                    self.rel_alt.append((now, m.relative_alt / 1000.0))
                elif t == "VFR_HUD":
                    self.hud.append((now, float(m.groundspeed), float(m.climb)))

    def stop(self) -> None:
        self.stopping = True
        self.join(5)
        self.sock.close()


def _artifact(name: str) -> str:
    """The path of a screenshot (gitignored; docs/dashboard.md describes it), its directory made."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return str(ARTIFACTS / name)


def _num(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def _ang(a: float, b: float) -> float:
    """The smallest angle between two headings, deg."""
    d = (a - b) % 360.0
    return min(d, 360.0 - d)


def _within(value: float, recent: Sequence[float], tol: float, circular: bool = False) -> bool:
    """`value` within `tol` of the range the autopilot's `recent` values span."""
    if circular:
        ref = recent[-1]
        offsets = [((r - ref + 180.0) % 360.0) - 180.0 for r in recent]
        v = ((value - ref + 180.0) % 360.0) - 180.0
        return min(offsets) - tol <= v <= max(offsets) + tol
    return min(recent) - tol <= value <= max(recent) + tol


def _recent(series: Sequence[T], t: float, lag_s: float) -> Sequence[T]:
    """The samples of `series` (time first, in order) from the `lag_s` before `t`."""
    times = [s[0] for s in series]
    return series[bisect_left(times, t - lag_s):bisect_right(times, t)]


def check_rows(rows: list[list[Any]], tap: MavlinkTap, flu: bool = False) -> tuple[int, list[str]]:
    """(cells checked, mismatches) of the sampled attitude cells against the autopilot's ATTITUDE.

    `flu`: compare the FLU/ENU reading of the same attitude (the old row) instead, as a control.
    """
    checked, bad = 0, []
    for t, roll_s, pitch_s, hdg_s, *_ in rows:
        roll, pitch, hdg = _num(roll_s), _num(pitch_s), _num(hdg_s)
        if roll is None or pitch is None or hdg is None:
            continue
        recent = _recent(tap.attitude, t, LAG_S)
        if len(recent) < 5:
            continue
        if flu:  # what a FLU/ENU row would show for the same aircraft
            pitch, hdg = -pitch, (90.0 - hdg) % 360.0
        checked += 1
        for name, value, col, circ in (("roll", roll, 1, False), ("pitch", pitch, 2, False),
                                       ("heading", hdg, 3, True)):
            vals = [r[col] for r in recent]
            if not _within(value, vals, TOL_DEG, circ):
                bad.append(f"t={t:.2f} {name} {value:.1f} vs autopilot {min(vals):.1f}..{max(vals):.1f}")
    return checked, bad


async def test_dashboard_attitude_row_matches_the_autopilots_attitude_in_a_goto_north_east(
        tmp_path: Path, browser: Any) -> None:
    p = Ports()
    tap_port = free_udp_port()
    tap = MavlinkTap(tap_port)
    tap.start()
    v = "pil"
    gs = GsProcess(p, tmp_path, vehicle=v, extra=["--mavlink-out", f"udpout:127.0.0.1:{tap_port}"]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none"]), tmp_path / "sim.log").start()
    try:
        await asyncio.to_thread(wait_until, lambda: (s := gs.state())["vehicle"]["connected"]
                                and s["vehicle"]["position"] is not None, 90, "the vehicle and its position")
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(gs.base + "/")
        await page.wait_for_function("document.getElementById('att-heading').textContent !== '-'",
                                     timeout=30_000)
        # the mode select offers every mode of the vehicle's type (pymavlink's Copter table)
        await page.wait_for_function("['ZIGZAG', 'FLOWHOLD', 'AUTOTUNE'].every((m) => [...document"
                                     ".getElementById('mode-select').options].some((o) => o.value === m))",
                                     timeout=10_000)
        code, res = await asyncio.to_thread(gs.post, "/api/vehicle/takeoff", {"alt_m": 2.0}, 90.0)
        assert code == 200, res
        start = gs.state()["vehicle"]["position"]
        await page.evaluate(SAMPLER)
        # north-east in ENU: +x east, +y north
        goal = {"x": start[0] + 6.0, "y": start[1] + 6.0, "z": 2.0}
        code, res = await asyncio.to_thread(gs.post, "/api/vehicle/goto", goal)
        assert code == 200, res
        shot = False
        for _ in range(160):  # up to 8 s of transit
            await asyncio.sleep(0.05)
            if not shot and abs(tap.attitude[-1][2]) > 5.0:  # mid-transit, leaning: the doc's picture
                await page.locator("#vehicle-card").screenshot(path=_artifact("pilot-row-transit.png"))
                shot = True
            pos = gs.state()["vehicle"]["position"]
            if math.hypot(pos[0] - goal["x"], pos[1] - goal["y"]) < 0.3:
                break
        await asyncio.sleep(1.0)
        await page.evaluate("clearInterval(window.__sampler)")
        rows: list[list[Any]] = await page.evaluate("window.__rows")

        checked, bad = check_rows(rows, tap)
        assert checked >= 40, f"only {checked} samples had values: {rows[:5]}"
        assert not bad, f"{len(bad)} of {checked} samples off the autopilot's ATTITUDE: {bad[:10]}"
        # it was a manoeuvre: the aircraft leaned (nose down into the transit, and rolled)
        pitches = [_num(r[2]) or 0.0 for r in rows]
        rolls = [_num(r[1]) or 0.0 for r in rows]
        assert min(pitches) < -4.0, f"no nose-down lean in the transit: {min(pitches)}"
        assert max(abs(x) for x in rolls) > 2.0, f"no roll in the transit: {rolls[:20]}"
        # the control: the FLU/ENU reading of the same flight is far off (pitch sign, yaw vs heading)
        checked_flu, bad_flu = check_rows(rows, tap, flu=True)
        assert len(bad_flu) > checked_flu // 2, (checked_flu, len(bad_flu))

        # altitude above home, ground speed and climb: the autopilot's own figures
        alt_bad, gs_bad, n = [], [], 0
        for t, *_, alt_s, gs_s, climb_s in rows:
            alt, gspd, climb = _num(alt_s), _num(gs_s), _num(climb_s)
            ra, hud = _recent(tap.rel_alt, t, 1.0), _recent(tap.hud, t, 1.0)
            if alt is None or gspd is None or climb is None or not ra or not hud:
                continue
            n += 1
            if not _within(alt, [a for _, a in ra], 0.11):
                alt_bad.append((t, alt, ra))
            if not _within(gspd, [h[1] for h in hud], 0.11) or not _within(climb, [h[2] for h in hud], 0.11):
                gs_bad.append((t, gspd, climb, hud))
        assert n >= 40, n
        assert not alt_bad, alt_bad[:5]
        assert not gs_bad, gs_bad[:5]
        assert max(_num(r[5]) or 0.0 for r in rows) > 0.5, "the ground speed never showed the transit"
        assert 1.5 < (_num(rows[-1][4]) or 0.0) < 2.5, rows[-1]
        assert not errors, errors
    finally:
        sim.stop()
        gs.stop()
        tap.stop()
