"""The dashboard in headless Chromium: commands, e-stop, plots, the 3D view, reconnect, token.

The services that fill the bus in a real run (vehicle, stiffness, teleop, mocap) are replaced
by `Feeder`, which publishes their messages and answers `cmd/vsl` / `cmd/teleop` like they
would; the HTTP routes are the real ones (`groundstation.vsl.routes`, `groundstation.teleop.routes`).
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.core.links import LinkMonitor

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
]
playwright_api = pytest.importorskip("playwright.async_api")


TOKEN = "field-token-0123456789abcdef"


class Feeder:
    """Publishes what the vehicle, stiffness, teleop and mocap services would, at 50 Hz."""

    def __init__(self, gs: GroundStation) -> None:
        self.gs = gs
        self.sigma = 0.0
        self.target = 0.0
        self.start_sigma = 0.0
        self.silent: set[str] = set()
        self.battery = (24.1, 18.5, 76.0)  # V, A, %
        self.mode, self.armed = "LOITER", True
        self.commands: list[Any] = []
        self.seen = asyncio.Event()
        self.monitors = {n: gs.links.add(LinkMonitor(n, 1.0)) for n in
                         ("mavlink", "leader", "licas", "vsl", "mqtt", "mocap")}

    def install(self) -> None:
        gs = self.gs
        gs.bus.handle("cmd/vsl", self._on_vsl)
        gs.bus.handle("cmd/teleop", self._on_teleop)
        from groundstation.teleop.routes import router as teleop_router
        from groundstation.vsl.routes import router as vsl_router
        gs.add_router(vsl_router)
        gs.add_router(teleop_router)

    async def _on_vsl(self, cmd: m.VslCommand) -> m.CommandResult:
        self.commands.append(cmd)
        self.seen.set()
        self.start_sigma = self.sigma
        self.target = {"rigid": 1.0, "flexible": 0.0}.get(cmd.mode or "", cmd.sigma or 0.0)
        return m.CommandResult(True, "accepted", "sent to the VSL node", id=cmd.id or "c42")

    async def _on_teleop(self, cmd: m.TeleopCommand) -> m.CommandResult:
        self.commands.append(cmd)
        self.seen.set()
        if cmd.action == "enable":
            return m.CommandResult(False, "refused", "no leader stream: start the AC1 leader first")
        self.gs.bus.publish("teleop/state", m.TeleopState(time.time(), "estop" if cmd.action == "estop"
                                                           else "disabled", "operator"))
        return m.CommandResult(True, "accepted", cmd.action)

    async def wait_for(self, pred: Any, timeout_s: float = 5.0) -> Any:
        """The first command matching `pred` (waits on the handlers' event)."""
        async def look() -> Any:
            while True:
                for c in self.commands:
                    if pred(c):
                        return c
                self.seen.clear()
                await self.seen.wait()
        return await asyncio.wait_for(look(), timeout_s)

    async def run(self) -> None:
        bus, hz, k, t0 = self.gs.bus, 50.0, 0, time.time()
        while True:
            t = time.time()
            s = t - t0
            if self.target != self.sigma:
                step = min(abs(self.target - self.sigma), 1 / 7.8 / hz)
                self.sigma += math.copysign(step, self.target - self.sigma)
            moving = abs(self.target - self.sigma) > 1e-9
            flex = 1.0 - self.sigma
            roll, pitch = 0.05 * math.sin(1.3 * s), 0.04 * math.sin(0.9 * s)
            ax, ay = roll + 0.15 * flex * math.sin(2.1 * s), pitch + 0.1 * flex * math.cos(1.7 * s)
            p = (0.2 * math.sin(0.3 * s), 0.1 * math.cos(0.25 * s), 1.5)
            if "mavlink" not in self.silent:
                bus.publish("vehicle/attitude", m.Attitude(t, roll, pitch, 0.3, 0, 0, 0))
                self.monitors["mavlink"].rx()
                if k % 50 == 0:
                    bus.publish("vehicle/heartbeat", m.Heartbeat(t, self.mode, 5, self.armed, 4, 2, 3, 1, 1))
                    bus.publish("vehicle/battery", m.Battery(t, *self.battery))
                    bus.publish("vehicle/gps", m.GpsRaw(t, 3, 14, 0.8, 55.7855, 12.5211))
                    bus.publish("vehicle/ekf", m.EkfStatus(t, 0x33F, 0.03, 0.02, 0.04, 0.05, True))
                    bus.publish("vehicle/sensors", m.SensorHealth(t, 0x20FF, 0x20FF, 0x20FF, ()))
                    bus.publish("vehicle/radio", m.RadioStatus(t, 190, 184, 45, 48, 0, 0, 100))
            if "mocap" not in self.silent:
                bus.publish("vehicle/pose", m.VehiclePose(t, p, "mocap"))
                bus.publish("tip/state", m.TipState(t, (p[0] - math.sin(ay), p[1] + math.sin(ax), 0.42), (ax, ay)))
                self.monitors["mocap"].rx()
            if k % 2 == 0 and "vsl" not in self.silent:
                span = abs(self.target - self.start_sigma)
                prog = 1.0 if span < 1e-9 else 1.0 - abs(self.target - self.sigma) / span
                bus.publish("vsl/state", m.VslState(t, self.target, self.sigma, 0, 0,
                                                    19.6 + 2 * flex * math.sin(2.1 * s), moving, None, "c42"))
                bus.publish("vsl/progress", m.VslProgress(t, self.target, self.sigma, moving, prog,
                                                          abs(self.target - self.sigma) * 7.8 if moving else None,
                                                          1 / 7.8 if moving else 0.0, True, "c42", None))
                self.monitors["vsl"].rx()
                self.monitors["mqtt"].rx()
            if k % 2 == 0 and "licas" not in self.silent:
                q = (0.3 * math.sin(0.5 * s), 0.4, 0.1, 0.8)
                bus.publish("teleop/leader", m.LeaderSample(t, "127.0.0.1:5000", 0.05, q, q, t))
                z = (0.0,) * 4
                bus.publish("licas/feedback", m.LicasFeedback(t, 1, (0, 0, 0), (0, 0, 0), q, q, z, z, z, z, z, z))
                self.monitors["licas"].rx()
                self.monitors["leader"].rx()
            k += 1
            await asyncio.sleep(1 / hz)


async def start(port: int = 0, viser: bool = False, token: str | None = None,
                public_state: bool = True) -> tuple[GroundStation, Feeder]:
    services = ["groundstation.dashboard"] + (["groundstation.view3d"] if viser else [])
    # public_state: the read-only observers below (with a token, GET /api/state needs it by default)
    gs = GroundStation(Config(http=f"127.0.0.1:{port}", viser="127.0.0.1:0", token=token,
                              sections={"web": {"public_state": public_state}}), services=services)
    feeder = Feeder(gs)
    feeder.install()
    gs.links.settle_s = 0.2  # the feeder's links are up at once: their start-up grace ends quickly
    await gs.start()
    gs.supervisor.start("feeder", feeder.run)
    return gs, feeder


def url(gs: GroundStation) -> str:
    return gs.urls["dashboard"]


async def frames(page: Any) -> int:
    return int(await page.evaluate("GS.metrics.frames"))


def console_errors(page: Any, ignore_prefix: str | None = None) -> list[str]:
    """Collect the page's console errors and uncaught exceptions (not those of `ignore_prefix`)."""
    errors: list[str] = []

    def on_console(msg: Any) -> None:
        where = (msg.location or {}).get("url", "")
        if msg.type == "error" and not (ignore_prefix and where.startswith(ignore_prefix)):
            errors.append(msg.text)
    page.on("console", on_console)
    page.on("pageerror", lambda e: errors.append(str(e)))
    return errors


async def test_page_commands_estop_plots_and_links(browser: Any) -> None:
    gs, feeder = await start()
    try:
        page = await browser.new_page(viewport={"width": 1600, "height": 1000})
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 5", timeout=10000)

        await page.click("#btn-rigid")
        rigid = await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "rigid")
        await page.wait_for_function("document.getElementById('toast').textContent.includes('202')")
        await page.locator("body").press("f")
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "flexible")
        await page.fill("#sigma-slider", "0.4")
        await page.click("#btn-sigma")
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.sigma == pytest.approx(0.4))
        # the target moved on the page (frames from the bus), and the transition bar shows an ETA
        await page.wait_for_function("document.getElementById('sigma-target').textContent === '0.40'")
        await page.wait_for_function("document.getElementById('vsl-progress-text').textContent.includes('ETA')")

        await page.click("#estop")
        await feeder.wait_for(lambda c: isinstance(c, m.TeleopCommand) and c.action == "estop")
        n_estop = sum(isinstance(c, m.TeleopCommand) and c.action == "estop" for c in feeder.commands)
        await page.locator("body").press("Space")
        await feeder.wait_for(lambda c: sum(isinstance(x, m.TeleopCommand) and x.action == "estop"
                                            for x in feeder.commands) > n_estop)
        await page.wait_for_function("document.getElementById('teleop-state').textContent === 'estop'")

        # a refusal reaches the operator with its reason
        await page.click("#btn-teleop-enable")
        await page.wait_for_function("document.getElementById('toast').textContent.includes('409')")
        toast = await page.text_content("#toast")

        # a link that goes silent turns red at once
        feeder.silent.add("licas")
        await page.wait_for_selector("#link-licas.down", timeout=4000)

        # plots: uPlot holds the series and redraws
        await page.wait_for_function("GS.plots.uplots.pos.data[0].length > 20 && GS.plots.uplots.att.data[0].length > 20")
        redraws = await page.evaluate("GS.metrics.plotRedraws")
        await page.wait_for_function(f"GS.metrics.plotRedraws > {redraws}")
        await page.screenshot(path="/tmp/dashboard.png")
    finally:
        await gs.stop()
    assert rigid.source == "api"
    assert "no leader stream" in (toast or "")
    # the only error the console may show is the 409 the test asked for
    assert [e for e in errors if "status of 409" not in e] == []


async def test_embedded_3d_view_connects(browser: Any) -> None:
    gs, _ = await start(viser=True)
    try:
        page = await browser.new_page(viewport={"width": 1600, "height": 1000})
        # the embedded viser frame logs WebGL software-rendering notices: not ours
        errors = console_errors(page, ignore_prefix=gs.urls["viser"])
        await page.goto(url(gs))
        assert await page.get_attribute("#viser", "src") in (gs.urls["viser"], "about:blank")
        await page.frame_locator("#viser").locator("canvas").first.wait_for(timeout=45000)
        view_clients = 0
        for _ in range(100):
            view_clients = len(gs.services["view3d"].server.get_clients())
            if view_clients:
                break
            await asyncio.sleep(0.1)
        src = await page.get_attribute("#viser", "src")
        await page.wait_for_function("GS.metrics.frames > 5", timeout=10000)
        await page.screenshot(path="/tmp/dashboard-3d.png")
    finally:
        await gs.stop()
    assert src == gs.urls["viser"]
    assert view_clients >= 1
    assert errors == []


# Each ground station of the restart test is its own process, as in the field (and because a
# second uvicorn on the same port in one process is not served: see the report of issue 5).
SERVER = """
import asyncio, sys
from groundstation.app import GroundStation
from groundstation.core.config import Config

async def main():
    gs = GroundStation(Config(http=sys.argv[1]), services=["groundstation.dashboard"])
    await gs.start()
    print(gs.http_port, flush=True)
    await asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)  # until stdin closes
    await gs.stop()

asyncio.run(main())
"""


class ServerProcess:
    def __init__(self, proc: asyncio.subprocess.Process, port: int) -> None:
        self.proc, self.port = proc, port

    @classmethod
    async def start(cls, port: int = 0) -> ServerProcess:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-c", SERVER, f"127.0.0.1:{port}",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE)
        assert proc.stdout is not None
        line = await asyncio.wait_for(proc.stdout.readline(), 20.0)
        return cls(proc, int(line))

    async def stop(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        try:
            await asyncio.wait_for(self.proc.wait(), 10.0)
        except TimeoutError:
            self.proc.kill()  # our own child, by its handle
            await self.proc.wait()


async def test_page_recovers_after_a_server_restart(browser: Any) -> None:
    first = await ServerProcess.start()
    page = await browser.new_page()
    try:
        await page.goto(f"http://127.0.0.1:{first.port}/")
        await page.wait_for_function("GS.metrics.frames > 5", timeout=10000)
    finally:
        await first.stop()
    await page.wait_for_selector("#banner:not(.hidden)", timeout=8000)
    before = await frames(page)
    second = await ServerProcess.start(first.port)
    try:
        await page.wait_for_function(f"GS.metrics.frames > {before + 10}", timeout=15000)
        await page.wait_for_selector("#banner.hidden", state="attached", timeout=3000)
        opened = await page.evaluate("GS.metrics.opened")
        async with httpx.AsyncClient() as c:
            clients = (await c.get(f"http://127.0.0.1:{second.port}/api/web/clients")).json()["clients"]
    finally:
        await second.stop()
    assert len(clients) == 1  # one socket, no orphan from the attempts during the outage
    assert opened < 15  # backoff, not a storm


async def test_token_prompt_then_access(browser: Any) -> None:
    gs, feeder = await start(token=TOKEN)
    try:
        page = await browser.new_page()
        await page.goto(url(gs))
        await page.wait_for_selector("#token-dialog:not(.hidden)", timeout=8000)
        assert await frames(page) == 0
        await page.fill("#token-input", "wrong-token")
        await page.click("#token-ok")
        await page.wait_for_function("document.getElementById('token-error').textContent.includes('refused')",
                                     timeout=8000)
        assert await frames(page) == 0
        await page.fill("#token-input", TOKEN)
        await page.click("#token-ok")
        await page.wait_for_function("GS.metrics.frames > 3", timeout=10000)
        assert await page.evaluate("sessionStorage.getItem('groundstation.token')") == TOKEN
        await page.click("#btn-rigid")
        cmd = await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.mode == "rigid")
        # an observer without the token: sees the read-only snapshot, cannot command
        observer = await browser.new_page()
        await observer.goto(url(gs))
        await observer.click("#token-readonly")
        await observer.wait_for_function("document.getElementById('mode').textContent === 'LOITER'", timeout=8000)
        n = len(feeder.commands)
        await observer.click("#btn-flexible")
        await observer.wait_for_function("document.getElementById('toast').textContent.includes('401')")
    finally:
        await gs.stop()
    assert cmd.mode == "rigid"
    assert len(feeder.commands) == n  # the refused command had no effect


async def test_scheduler_card_override_and_quick_markers(browser: Any, tmp_path: Any) -> None:
    """The scheduler's state, its automatic switch with the reason, an operator override, and
    the recording card's quick markers, all from the page."""
    services = ["groundstation.dashboard", "groundstation.scheduler", "groundstation.recording"]
    gs = GroundStation(Config(http="127.0.0.1:0", sections={
        "scheduler": {"policy": "disturbance", "override_s": 30.0, "min_dwell_s": 1.0},
        "record": {"directory": str(tmp_path)}}), services=services)
    feeder = Feeder(gs)
    feeder.install()
    await gs.start()
    gs.supervisor.start("feeder", feeder.run)
    try:
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 3", timeout=10000)
        await page.wait_for_selector("#sched-card:not(.hidden)", timeout=5000)
        assert (await page.text_content("#sched-state") or "").startswith("OFF")
        assert await page.input_value("#sched-policy") == "disturbance"
        # on: undisturbed, the disturbance policy wants the link rigid, and says so
        await page.click("#btn-sched-toggle")
        auto = await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.source == "scheduler")
        await page.wait_for_function("document.getElementById('sched-last').textContent.includes('RIGID')")
        last = await page.text_content("#sched-last")
        assert (await page.text_content("#sched-state") or "").startswith("AUTO")
        # an operator command overrides it, visibly, for override_s
        await page.click("#btn-flexible")
        await feeder.wait_for(lambda c: isinstance(c, m.VslCommand) and c.source == "api" and c.mode == "flexible")
        await page.wait_for_selector("#sched-override:not(.hidden)", timeout=5000)
        override = await page.text_content("#sched-override")
        assert await page.text_content("#sched-state") == "OVERRIDDEN"
        assert await page.text_content("#btn-sched-toggle") == "Resume auto"
        # resuming hands control back at once
        await page.click("#btn-sched-toggle")
        await page.wait_for_selector("#sched-override.hidden", state="attached", timeout=5000)
        resumed = await page.text_content("#sched-state")
        # the policy select posts the change
        await page.select_option("#sched-policy", "combined")
        await page.wait_for_function("document.getElementById('toast').textContent.includes('policy combined')")
        # quick markers reach the recorder (recording first)
        await page.click("#btn-rec-start")
        await page.wait_for_function("document.getElementById('rec-state').textContent.startsWith('REC')", timeout=5000)
        await page.click("#btn-marker-pickup")
        await page.wait_for_function("document.getElementById('rec-last-marker').textContent.includes('pick-up')")
        await page.click("#btn-marker-release")
        await page.wait_for_function("document.getElementById('rec-last-marker').textContent.includes('release')")
        await page.click("#btn-rec-stop")
        await page.wait_for_function("!document.getElementById('rec-state').textContent.startsWith('REC')", timeout=5000)
    finally:
        await gs.stop()
    assert auto.mode == "rigid" and auto.reason
    assert auto.reason in (last or "")
    assert "Operator command overrides" in (override or "")
    assert (resumed or "").startswith("AUTO")
    assert gs.services["scheduler"].policy.config.policy == "combined"
    # both markers are in the file
    from groundstation.replay.service import LoadedLog
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    log = LoadedLog(str(files[0]))
    texts = [str(getattr(log.decode(i), "text", "")) for i in range(len(log)) if "marker" in log.topics[i]]
    assert "pick-up" in texts and "release" in texts
    assert errors == []


def _write_flight(path: Any, t0: float, seconds: float = 20.0) -> None:
    """A short flight: flexible for the first half, rigid after; attitude, pose, tip, VSL."""
    from groundstation.recording.recorder import LogWriter
    with LogWriter(path) as w:
        for k in range(int(seconds * 20) + 1):
            t = t0 + k / 20
            ns = int(round(t * 1e9))
            sigma = 0.0 if t - t0 < seconds / 2 else 1.0
            w.write("vehicle/attitude", m.Attitude(t, 0.05 * math.sin(t), 0.0, 0.0, 0, 0, 0), ns)
            w.write("vehicle/pose", m.VehiclePose(t, (0.1 * math.sin(t), 0.0, 2.0), "mocap"), ns)
            w.write("tip/state", m.TipState(t, (0.0, 0.0, 1.0), (0.1 * math.sin(2 * t), 0.0)), ns)
            w.write("vsl/state", m.VslState(t, sigma, sigma, 0, 0, 19.6, False, None, "c1"), ns)


async def test_replay_controls_and_plots_from_the_log(browser: Any, tmp_path: Any) -> None:
    """A replay shows its bar (play/pause, seek, speed) and plots the log's own times; a live
    station shows no replay bar."""
    from groundstation.replay import attach
    from groundstation.replay.service import LoadedLog, ReplaySettings
    path = tmp_path / "flight.mcap"
    t0 = time.time() - 3600.0  # an hour ago: the plots must follow the log's clock, not ours
    _write_flight(path, t0)
    gs = GroundStation(Config(http="127.0.0.1:0"), services=["groundstation.dashboard"])
    rep = attach(gs, ReplaySettings(file=str(path), paused=True), LoadedLog(str(path)))
    await gs.start()
    gs.supervisor.start("replay", rep.run, restart=False)
    try:
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_selector("#replay-bar:not(.hidden)", timeout=8000)
        assert await page.text_content("#btn-replay-toggle") == "Play"
        assert "flight.mcap" in (await page.text_content("#replay-file") or "")
        # seek to 12 s (into the rigid half), 5x, play
        await page.evaluate("""() => { const s = document.getElementById('replay-seek');
            s.value = '12'; s.dispatchEvent(new Event('input')); s.dispatchEvent(new Event('change')); }""")
        await page.wait_for_function("document.getElementById('replay-time').textContent.startsWith('12.')")
        await page.select_option("#replay-speed", "5")
        await page.click("#btn-replay-toggle")
        await page.wait_for_function("document.getElementById('btn-replay-toggle').textContent === 'Pause'")
        await page.wait_for_function("GS.plots.uplots.att.data[0].length > 10", timeout=8000)
        span = await page.evaluate("[GS.plots.uplots.att.data[0][0], GS.plots.clockNow()]")
        await page.wait_for_function("document.getElementById('vsl-state').textContent === 'RIGID'")
        await page.click("#btn-replay-toggle")
        await page.wait_for_function("document.getElementById('btn-replay-toggle').textContent === 'Play'")
        status = rep.status()
    finally:
        await gs.stop()
    assert rep.speed == 5.0
    assert status["state"] == "paused" and status["t_s"] > 12.0
    assert abs(span[0] - (t0 + 12.0)) < 3.0  # the plotted rows carry the log's times
    assert abs(span[1] - status["t_unix"]) < 3.0
    assert errors == []


async def test_read_only_observer_sees_plots_and_no_replay_bar(browser: Any) -> None:
    gs, _ = await start(token=TOKEN)
    try:
        page = await browser.new_page()
        await page.goto(url(gs))
        await page.wait_for_selector("#token-dialog:not(.hidden)", timeout=8000)
        await page.click("#token-readonly")
        await page.wait_for_function("GS.plots.uplots.pos.data[0].length >= 4 && GS.plots.uplots.sigma.data[0].length >= 4",
                                     timeout=8000)
        redraws = await page.evaluate("GS.metrics.plotRedraws")
        await page.wait_for_function(f"GS.metrics.plotRedraws > {redraws + 3}")
        tip_z = await page.evaluate("GS.plots.uplots.pos.data[6].filter((v) => v !== null)")
        await page.screenshot(path="/tmp/dashboard-readonly.png")
        hidden = await page.get_attribute("#replay-bar", "class")
        rendered = int(await page.evaluate("GS.st.frames"))
        ws_frames = await frames(page)
    finally:
        await gs.stop()
    assert tip_z and all(abs(z - 0.42) < 1e-6 for z in tip_z)  # the feeder's tip height, from /api/state
    assert "hidden" in (hidden or "")
    assert rendered >= 4 and ws_frames == 0  # renders from the 2 Hz poll, no socket


async def test_viser_url_and_a_lagging_stream_in_the_plots(browser: Any) -> None:
    """Page helpers: the embedded 3D view's URL, and a stream whose rows arrive late (a stalled
    simulator, a slow link) lands at its own times instead of being dropped."""
    gs = GroundStation(Config(http="127.0.0.1:0"), services=["groundstation.dashboard"])  # no data at all
    await gs.start()
    try:
        page = await browser.new_page()
        await page.goto(url(gs))
        await page.wait_for_function("GS.metrics.frames > 1", timeout=10000)
        f = "([u, info, host]) => GS.viserUrlFor(u, info, host)"
        wildcard = {"loopback_only": False, "port": 8123, "bind_host": "0.0.0.0"}
        remote = await page.evaluate(f, ["http://127.0.0.1:8123/", wildcard, "192.168.7.20"])
        named = await page.evaluate(f, ["http://127.0.0.1:8123/", wildcard, "gs-laptop.local"])
        local = await page.evaluate(f, ["http://127.0.0.1:8123/", wildcard, "127.0.0.1"])
        loop_only = await page.evaluate(f, ["http://127.0.0.1:8123/", {"loopback_only": True, "port": 8123},
                                            "192.168.7.20"])
        # attitude keeps coming for 5 s, the tip's rows of the same 5 s arrive afterwards
        att = await page.evaluate("""() => {
            const t0 = GS.plots.clockNow() - 10;
            const att = [], tip = [];
            for (let k = 0; k < 50; k++) att.push([t0 + k * 0.1, 0.01, 0.02, 0.0]);
            for (let k = 0; k < 25; k++) tip.push([t0 + 0.05 + k * 0.2, 0, 0, 1, 0.1, -0.1]);
            GS.plots.push({ att }, null);
            GS.plots.push({ tip }, null);
            GS.plots.push({ att: [[t0 + 2.0, 0.03, 0.0, 0.0]] }, null);  // the same t as a row already there
            const d = GS.plots.data.att;
            return { t: d[0], roll: d[1], ax: d[4], t0 };
        }""")
    finally:
        await gs.stop()
    assert remote == {"href": "http://192.168.7.20:8123/", "loopbackOnly": False}
    assert named["href"] == "http://gs-laptop.local:8123/"
    assert local["href"] == "http://127.0.0.1:8123/"
    assert loop_only == {"href": "http://127.0.0.1:8123/", "loopbackOnly": True}
    ts = att["t"]
    assert ts == sorted(ts) and len(ts) == 75  # every row kept, in time order, no duplicate t
    alpha = [(t, a) for t, a in zip(ts, att["ax"], strict=True) if a is not None]
    assert len(alpha) == 25 and all(abs(a - math.degrees(0.1)) < 1e-9 for _, a in alpha)
    assert all(abs((t - att["t0"] - 0.05) / 0.2 - round((t - att["t0"] - 0.05) / 0.2)) < 1e-6 for t, _ in alpha)
    i = min(range(len(ts)), key=lambda k: abs(ts[k] - (att["t0"] + 2.0)))
    assert abs(att["roll"][i] - math.degrees(0.03)) < 1e-9
