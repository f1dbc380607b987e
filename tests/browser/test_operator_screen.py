"""Issue 15, the operator's screen, in headless Debian Chromium: the top bar's flight-critical
status, a battery alarm from a simulated low battery, spoken alerts (a `speechSynthesis` stub in
the page), hands-free stiffness (a synthetic Gamepad), hold-to-confirm stops, the quiet start
of the real `groundstation demo`, and the layout at 1366x768 and 1920x1080 (screenshots in
`tests/artifacts/`, gitignored)."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.vehicle.battery import BatterySettings, BatteryWatch
from tests import ROOT
from tests.brokers import free_port
from tests.browser.test_browser import Feeder, console_errors, url

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
    pytest.mark.timeout(240),
]
pytest.importorskip("playwright.async_api")

ARTIFACTS = Path(os.environ.get("GROUNDSTATION_TEST_ARTIFACTS", ROOT / "tests" / "artifacts"))

# Injected before the page's own script: records every utterance queued to speechSynthesis.
SPEECH_STUB = """
window.__spoken = [];
const stub = { speak(u) { window.__spoken.push(u.text); }, cancel() {}, pause() {}, resume() {},
               getVoices() { return []; }, speaking: false, pending: false };
Object.defineProperty(window, 'speechSynthesis', { value: stub, configurable: true });
if (typeof window.SpeechSynthesisUtterance === 'undefined') {
  window.SpeechSynthesisUtterance = function (text) { this.text = text; };
}
"""

# A synthetic gamepad (a 3-pedal foot switch, as the browser sees it): tests press its buttons.
GAMEPAD_STUB = """
window.__pad = { id: 'Synthetic foot pedal (Vendor: 1234 Product: 5678)', index: 0, connected: true,
                 mapping: '', timestamp: 0, axes: [0, 0],
                 buttons: Array.from({ length: 8 }, () => ({ pressed: false, touched: false, value: 0 })) };
window.__press = (i, down) => { window.__pad.buttons[i] = { pressed: down, touched: down, value: down ? 1 : 0 };
                                window.__pad.timestamp += 1; };
navigator.getGamepads = () => [window.__pad, null, null, null];
"""


def artifact(name: str) -> str:
    """The path of a test artifact (a screenshot), its directory created."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return str(ARTIFACTS / name)


async def start_fed(viser: bool = False, battery: bool = False, vehicle_routes: bool = False,
                    settle_s: float = 0.2) -> tuple[GroundStation, Feeder]:
    """A dashboard fed by `Feeder`, optionally with the battery alarms and the vehicle routes."""
    services = ["groundstation.dashboard"] + (["groundstation.view3d"] if viser else [])
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0"), services=services)
    feeder = Feeder(gs)
    feeder.install()
    if battery:
        watch = BatteryWatch(gs, BatterySettings(sag_s=0.0))
        watch.install()
        gs.add_state("battery", watch.state)
    if vehicle_routes:
        from groundstation.vehicle.routes import router

        async def on(cmd: Any) -> m.CommandResult:
            feeder.commands.append(cmd)
            feeder.seen.set()
            return m.CommandResult(True, "accepted", type(cmd).__name__)
        for topic in ("cmd/vehicle/kill", "cmd/vehicle/hold", "cmd/vehicle/arm", "cmd/vehicle/mode"):
            gs.bus.handle(topic, on)
        gs.add_router(router)
    gs.links.settle_s = settle_s  # the feeder's links are up at once: their grace ends quickly
    await gs.start()
    gs.supervisor.start("feeder", feeder.run)
    return gs, feeder


async def spoken(page: Any) -> list[str]:
    return list(await page.evaluate("window.__spoken"))


async def wait_spoken(page: Any, text: str, timeout_ms: int = 10000) -> None:
    await page.wait_for_function(f"window.__spoken.some((t) => t.includes({json.dumps(text)}))", timeout=timeout_ms)


# ------------------------------------------------------------------ top bar + battery alarm


async def test_top_bar_and_a_battery_alarm_from_a_simulated_low_battery(browser: Any) -> None:
    """Real MAVLink: the simulated aircraft with a pack that started at 25 %, the vehicle service,
    the dashboard. The top bar shows mode, ARMED, battery (amber, then red), GPS, EKF, radio and
    teleop; the battery alarm reaches the alarm chip."""
    from groundstation.sim.aircraft import AircraftEndpoint
    from tests.vehicle.test_vehicle import StandInModel

    class Pack(StandInModel):
        frac = 1.0

        def battery_fraction(self) -> float:
            return self.frac

    cfg = Config(http="127.0.0.1:0", mavlink="udpin:127.0.0.1:0",
                 sections={"battery": {"sag_s": 0.0}, "links": {"settle_s": 0.5}})
    gs = GroundStation(cfg, services=["groundstation.vehicle", "groundstation.dashboard"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 5)
    model = Pack()
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{svc.link.local_address[1]}", step_model=True,
                          battery_start=0.25)
    await ac.start()
    try:
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_function("document.getElementById('tb-gps').textContent.includes('3D')", timeout=20000)
        await page.wait_for_function("document.getElementById('tb-battery').className.includes('warn')", timeout=20000)
        await page.wait_for_function("document.getElementById('tb-radio').textContent.includes('%')", timeout=20000)
        # where each threshold came from (issue 28): the autopilot's BATT_* in the battery chip's tooltip
        await page.wait_for_function(
            "document.getElementById('tb-battery').title.includes('autopilot BATT_LOW_VOLT')", timeout=20000)
        batt_title = await page.get_attribute("#tb-battery", "title")
        bar = {k: await page.text_content(f"#tb-{k}") for k in ("mode", "armed", "battery", "gps", "ekf", "radio", "teleop")}
        chip = await page.text_content("#alarm-chip")
        chip_cls = await page.get_attribute("#alarm-chip", "class")
        await page.screenshot(path=artifact("battery-warning-1366x768.png"))
        model.frac = 0.85  # drains on: 10 % left
        await page.wait_for_function("document.getElementById('tb-battery').className.includes('bad')", timeout=20000)
        crit_chip = await page.text_content("#alarm-chip")
        crit_cls = await page.get_attribute("#alarm-chip", "class")
        await page.screenshot(path=artifact("battery-critical-1366x768.png"))
    finally:
        await ac.stop()
        await gs.stop()
    assert bar["mode"] == "POSHOLD" and bar["armed"] == "ARMED"
    assert (bar["battery"] or "").startswith("BAT 25 %")
    assert "6 cells (BATTERY_STATUS cell voltages)" in (batt_title or ""), batt_title
    assert "critical < 19.80 V (autopilot BATT_CRT_VOLT)" in (batt_title or ""), batt_title
    assert "14 sat" in (bar["gps"] or "") and bar["ekf"] == "EKF ok"
    assert (bar["teleop"] or "").startswith("teleop DISABLED")
    assert "battery low" in (chip or "") and "warning" in (chip_cls or "")
    assert "battery CRITICAL" in (crit_chip or "") and "critical" in (crit_cls or "")
    assert errors == []


# ------------------------------------------------------------------ speech


async def test_spoken_alerts_queued_and_the_switch_remembered(browser: Any) -> None:
    gs, feeder = await start_fed(battery=True)
    try:
        page = await browser.new_page(viewport={"width": 1600, "height": 1000})
        await page.add_init_script(SPEECH_STUB)
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 5", timeout=10000)
        await page.wait_for_selector("#link-licas.up", timeout=5000)
        # link lost and regained
        feeder.silent.add("licas")
        await wait_spoken(page, "LiCAS link lost")
        feeder.silent.discard("licas")
        await wait_spoken(page, "LiCAS link regained")
        # mode change, disarm
        feeder.mode = "ALT_HOLD"
        await wait_spoken(page, "mode alt hold")
        feeder.armed = False
        await wait_spoken(page, "disarmed")
        # battery warning (the ground station's [battery] thresholds)
        feeder.battery = (22.0, 18.0, 24.0)
        await wait_spoken(page, "battery low, 24 percent")
        # a transition that completes: "rigid"
        await page.click("#btn-rigid")
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "rigid")
        feeder.sigma = 0.9  # most of the way already: it completes in under a second
        await wait_spoken(page, "rigid")
        # teleop hold and the arms' e-stop
        gs.bus.publish("teleop/state", m.TeleopState(time.time(), "hold", "leader silent"))
        await wait_spoken(page, "teleop hold")
        await page.click("#estop")
        await wait_spoken(page, "arms stopped")
        said = await spoken(page)
        # off: nothing more is queued; the choice survives a reload
        await page.click("#speech-toggle")
        n = len(await spoken(page))
        feeder.mode = "LOITER"
        await page.wait_for_function("document.getElementById('tb-mode').textContent === 'LOITER'", timeout=8000)
        after_off = (await spoken(page))[n:]
        await page.reload()
        await page.wait_for_function("GS.metrics.frames > 2", timeout=10000)
        toggle = await page.text_content("#speech-toggle")
        stored = await page.evaluate("localStorage.getItem('groundstation.speech')")
    finally:
        await gs.stop()
    for words in ("LiCAS link lost", "LiCAS link regained", "mode alt hold", "disarmed", "battery low, 24 percent",
                  "rigid", "teleop hold", "arms stopped, e-stop"):
        assert words in said, (words, said)
    assert said.index("LiCAS link lost") < said.index("LiCAS link regained")
    assert after_off == []
    assert toggle == "voice off" and stored == "off"
    assert [e for e in errors if "status of" not in e] == []


# ------------------------------------------------------------------ gamepad / foot pedal


async def test_a_synthetic_gamepad_triggers_rigid_and_the_mapping_is_configurable(browser: Any) -> None:
    gs, feeder = await start_fed()
    try:
        page = await browser.new_page(viewport={"width": 1600, "height": 1000})
        await page.add_init_script(GAMEPAD_STUB)
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 3", timeout=10000)
        await page.wait_for_function("document.getElementById('pad-status').textContent === '1 pad'")
        keys_rigid = await page.text_content("#keys-rigid")
        # the default mapping: pedal 2 (button index 1) is RIGID; held down, it sends once
        await page.evaluate("window.__press(1, true)")
        cmd = await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "rigid")
        await page.wait_for_timeout(300)
        held = sum(isinstance(c, m.VslCommand) for c in feeder.commands)
        await page.evaluate("window.__press(1, false)")
        await page.wait_for_function("document.getElementById('sigma-target').textContent === '1.00'")
        # learn: RIGID on pedal 6 (button index 5); pedal 2 no longer does anything
        await page.click("#pad-card summary")
        await page.click("#pad-map tr[data-action=rigid] .pad-learn")
        await page.evaluate("window.__press(5, true)")
        await page.wait_for_function("document.getElementById('keys-rigid').textContent.includes('pad 6')")
        await page.evaluate("window.__press(5, false)")
        n = sum(isinstance(c, m.VslCommand) for c in feeder.commands)
        await page.evaluate("window.__press(1, true)")
        await page.wait_for_timeout(300)
        await page.evaluate("window.__press(1, false)")
        after_old = sum(isinstance(c, m.VslCommand) for c in feeder.commands)
        await page.locator("body").press("f")  # the keyboard stays
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "flexible")
        await page.evaluate("window.__press(5, true)")
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "rigid"
                              and feeder.commands.index(c) > n)
        await page.evaluate("window.__press(5, false)")
        # ARMS STOP on the third pedal (default)
        await page.evaluate("window.__press(2, true)")
        await feeder.wait_for(lambda c: isinstance(c, m.TeleopCommand) and c.action == "estop")
        await page.evaluate("window.__press(2, false)")
        await page.reload()
        await page.wait_for_function("GS.metrics.frames > 2", timeout=10000)
        remembered = await page.text_content("#keys-rigid")
    finally:
        await gs.stop()
    assert cmd.source == "api"
    assert "pad 2" in (keys_rigid or "")
    assert held == 1  # a held pedal is one command, not a stream
    assert after_old == n
    assert "pad 6" in (remembered or "")


# ------------------------------------------------------------------ hold-to-confirm


async def test_hold_to_confirm_a_short_click_does_nothing_a_hold_acts(browser: Any) -> None:
    gs, feeder = await start_fed(vehicle_routes=True)
    try:
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        dialogs: list[str] = []
        page.on("dialog", lambda d: dialogs.append(d.message))
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 3", timeout=10000)
        kill = page.locator("#btn-kill")
        box = await kill.bounding_box()
        assert box is not None
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        # a click, and a press of 0.3 s: nothing is sent, the page says to hold
        await kill.click()
        await page.mouse.move(cx, cy)
        await page.mouse.down()
        await page.wait_for_timeout(300)
        await page.mouse.up()
        await page.wait_for_selector(".hold-hint:not(.hidden)", timeout=3000)
        hint = await page.text_content(".hold-hint")
        await page.wait_for_timeout(1800)  # longer than the hold: a cancelled hold stays cancelled
        short = [c for c in feeder.commands if isinstance(c, m.KillCommand)]
        cancels = await page.evaluate("GS.metrics.holdCancels")
        # held for 1.5 s: the motor kill goes out
        await page.mouse.move(cx, cy)
        await page.mouse.down()
        kill_cmd = await feeder.wait_for(lambda c: isinstance(c, m.KillCommand), timeout_s=8.0)
        await page.mouse.up()
        await page.wait_for_function("document.getElementById('toast').textContent.includes('KILL motors')")
        # Arm is hold-to-confirm too; BRAKE is one click
        await page.locator("#btn-arm").click()
        await page.wait_for_timeout(1300)
        armed_by_click = [c for c in feeder.commands if isinstance(c, m.ArmCommand)]
        abox = await page.locator("#btn-arm").bounding_box()
        assert abox is not None
        await page.mouse.move(abox["x"] + 10, abox["y"] + 10)
        await page.mouse.down()
        arm = await feeder.wait_for(lambda c: isinstance(c, m.ArmCommand), timeout_s=8.0)
        await page.mouse.up()
        await page.click("#btn-hold")
        hold = await feeder.wait_for(lambda c: isinstance(c, m.HoldCommand), timeout_s=8.0)
    finally:
        await gs.stop()
    assert short == [] and cancels >= 2 and "hold 1.5 s" in (hint or "")
    assert kill_cmd.source == "api"
    assert armed_by_click == [] and arm.arm is True
    assert hold.source == "api"
    assert dialogs == []  # no confirm() anywhere
    assert errors == []


# ------------------------------------------------------------------ quiet start (the real demo)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _state(base: str) -> dict[str, Any] | None:
    try:
        with urllib.request.urlopen(base + "/api/state", timeout=2) as r:
            return json.loads(r.read())  # type: ignore[no-any-return]
    except OSError:
        return None


def _start_demo(cwd: Path, udp: dict[str, int], http: int, viser: int, mqtt: int) -> tuple[subprocess.Popen[bytes], Any]:
    log = open(cwd / "demo.log", "w")  # noqa: SIM115 (closed by the test)
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "demo", "--vehicle", "quiet",
         "--mavlink", f"udpin:127.0.0.1:{udp['mav']}", "--leader", f"127.0.0.1:{udp['leader']}",
         "--licas", f"127.0.0.1:{udp['licas']}", "--licas-feedback", f"127.0.0.1:{udp['fb']}",
         "--licas-keepalive", f"127.0.0.1:{udp['ka']}", "--mqtt", f"embedded://127.0.0.1:{mqtt}",
         "--http", f"127.0.0.1:{http}", "--viser", f"127.0.0.1:{viser}", "--duration", "120"],
        cwd=cwd, env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=log, stderr=subprocess.STDOUT)
    return proc, log


def _size(path: str) -> int:
    return os.path.getsize(path)


def _tail(path: Path) -> str:
    return path.read_text()[-3000:]


async def test_quiet_start_no_alarm_in_the_first_5_s_of_the_demo(browser: Any, tmp_path: Path) -> None:
    udp = {k: _free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    http, viser, mqtt = free_port(), free_port(), free_port()
    t_start = time.time()
    proc, log = _start_demo(tmp_path, udp, http, viser, mqtt)
    base = f"http://127.0.0.1:{http}"
    snapshots: list[tuple[float, dict[str, Any]]] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            s = await asyncio.to_thread(_state, base)
            if s is not None:
                snapshots.append((time.time() - t_start, s))
                if time.time() - t_start > 6.0:
                    break
            assert proc.poll() is None, _tail(tmp_path / "demo.log")
            await asyncio.sleep(0.1)
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        await page.goto(base + "/")
        await page.wait_for_function("GS.metrics.frames > 3", timeout=15000)
        page_alarms = await page.evaluate("GS.st.lastState.alarms")
        early = [(round(a["t"] - t_start, 1), a["text"]) for _, s in snapshots for a in s["alarms"]
                 if a["t"] - t_start < 5.0]
        connecting_seen = any(h.get("connecting") for _, s in snapshots for h in s["links"].values())
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()  # our own child, by its handle
            proc.wait()
        log.close()
    assert snapshots, "the demo's HTTP API never answered"
    assert early == [], early
    # what the operator's page shows afterwards: nothing left over from the start to acknowledge
    # (a loss after the start-up, e.g. a simulated OptiTrack dropout or a simulator stalled by a
    # loaded machine, is a real one and may be there)
    leftover = [(round(a["t"] - t_start, 1), a["text"]) for a in page_alarms if a["t"] - t_start < 5.0]
    assert leftover == [], leftover
    assert connecting_seen or snapshots[0][0] > 5.0  # links still starting showed "connecting"


# ------------------------------------------------------------------ layout


@pytest.mark.parametrize("size", [(1366, 768), (1920, 1080)])
async def test_layout_stops_stiffness_teleop_and_top_bar_visible_without_scrolling(
        browser: Any, size: tuple[int, int]) -> None:
    w, h = size
    gs, feeder = await start_fed(viser=True, battery=True)
    try:
        page = await browser.new_page(viewport={"width": w, "height": h})
        errors = console_errors(page, ignore_prefix=gs.urls["viser"])
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 5", timeout=10000)
        await page.wait_for_function("document.getElementById('tb-gps').textContent.includes('3D')")
        await page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=60000)
        # viser raises its software-WebGL notice once its renderer is up (seconds in software
        # WebGL): wait for that element (hidden by the scene's style rule, so "attached"), not a
        # fixed time; a browser that never raises it has nothing to hide
        from playwright.async_api import TimeoutError as PlaywrightTimeout

        notice = page.frame_locator("#viser").get_by_text("Software WebGL rendering detected")
        try:
            await notice.first.wait_for(state="attached", timeout=30000)
        except PlaywrightTimeout:
            pass
        boxes = {}
        for sel in ("#top", "#estop", "#btn-kill", "#btn-hold", "#btn-flexible", "#btn-rigid", "#tb-teleop",
                    "#tb-battery", "#tb-mode", "#tb-armed", "#alarm-chip", "#vsl-state"):
            boxes[sel] = await page.locator(sel).bounding_box()
        scroll = await page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
        # viser's "Software WebGL rendering detected" notice is kept out of the embedded view
        toast = page.frame_locator("#viser").get_by_text("Software WebGL rendering detected")
        toasts_visible = await toast.count() and await toast.first.is_visible()
        shot = artifact(f"dashboard-{w}x{h}.png")
        await page.screenshot(path=shot)
    finally:
        await gs.stop()
    for sel, b in boxes.items():
        assert b is not None, sel
        assert b["y"] >= 0 and b["y"] + b["height"] <= h, (sel, b)
        assert b["x"] >= 0 and b["x"] + b["width"] <= w, (sel, b)
    assert boxes["#top"]["height"] < 0.2 * h, boxes["#top"]  # the bar leaves room for the work
    assert scroll[0] <= scroll[1]  # no horizontal scrolling
    assert not toasts_visible
    assert _size(shot) > 20_000
    assert errors == []
