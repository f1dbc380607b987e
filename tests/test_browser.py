"""The dashboard in headless Chromium: commands, e-stop, plots, the 3D view, reconnect, token.

The services that fill the bus in a real run (vehicle, stiffness, teleop, mocap) are replaced
by `Feeder`, which publishes their messages and answers `cmd/vsl` / `cmd/teleop` like they
would; the HTTP routes are the real ones (`groundstation.api.vsl`, `groundstation.api.teleop`).
"""

from __future__ import annotations

import asyncio
import math
import os
import sys
import time
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from groundstation import messages as m
from groundstation.app import GroundStation
from groundstation.config import Config
from groundstation.links import LinkMonitor

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
]
playwright_api = pytest.importorskip("playwright.async_api")

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "field-token-0123456789abcdef"


class Feeder:
    """Publishes what the vehicle, stiffness, teleop and mocap services would, at 50 Hz."""

    def __init__(self, gs: GroundStation) -> None:
        self.gs = gs
        self.sigma = 0.0
        self.target = 0.0
        self.start_sigma = 0.0
        self.silent: set[str] = set()
        self.commands: list[Any] = []
        self.seen = asyncio.Event()
        self.monitors = {n: gs.links.add(LinkMonitor(n, 1.0)) for n in
                         ("mavlink", "leader", "licas", "vsl", "mqtt", "mocap")}

    def install(self) -> None:
        gs = self.gs
        gs.bus.handle("cmd/vsl", self._on_vsl)
        gs.bus.handle("cmd/teleop", self._on_teleop)
        from groundstation.api.teleop import router as teleop_router
        from groundstation.api.vsl import router as vsl_router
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
                    bus.publish("vehicle/heartbeat", m.Heartbeat(t, "LOITER", 5, True, 4, 2, 3, 1, 1))
                    bus.publish("vehicle/battery", m.Battery(t, 24.1, 18.5, 76.0))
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


async def start(port: int = 0, viser: bool = False, token: str | None = None) -> tuple[GroundStation, Feeder]:
    services = ["groundstation.web"] + (["groundstation.view3d"] if viser else [])
    gs = GroundStation(Config(http=f"127.0.0.1:{port}", viser="127.0.0.1:0", token=token), services=services)
    feeder = Feeder(gs)
    feeder.install()
    await gs.start()
    gs.supervisor.start("feeder", feeder.run)
    return gs, feeder


@pytest.fixture
async def browser() -> AsyncIterator[Any]:
    async with playwright_api.async_playwright() as p:
        b = await p.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        yield b
        await b.close()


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
            view_clients = len(gs.view3d.server.get_clients())  # type: ignore[attr-defined]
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
from groundstation.config import Config

async def main():
    gs = GroundStation(Config(http=sys.argv[1]), services=["groundstation.web"])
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
