"""Issue 22, the parameters panel: in Debian Chromium on `groundstation run` with `groundstation
sim` flying, the panel downloads the emulated ArduPilot's list, filters it, and writes
WPNAV_ACCEL only after a hold: a click or a short press sends nothing, an out-of-range value is
refused with the reason and changes nothing, a 1 s hold sets it, and the autopilot reads it back.
"""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

import pytest

from tests.browser.test_browser import console_errors
from tests.e2e.harness import GsProcess, Ports, Process, sim_args, wait_until

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
    pytest.mark.timeout(300),
]
pytest.importorskip("playwright.async_api")


async def test_parameters_panel_lists_filters_and_sets_with_a_hold(tmp_path: Path, browser: Any) -> None:
    p = Ports()
    v = "prm"
    gs = GsProcess(p, tmp_path, vehicle=v).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none"]), tmp_path / "sim.log").start()

    def accel() -> float:
        code, body = gs.get("/api/vehicle/params/WPNAV_ACCEL?refresh=true")
        assert code == 200, body
        return float(body["value"])
    try:
        await asyncio.to_thread(wait_until, lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle")
        before = await asyncio.to_thread(accel)
        page = await browser.new_page(viewport={"width": 1366, "height": 900})
        errors = console_errors(page)
        await page.goto(gs.base + "/")
        await page.click("#params-card summary")
        await page.wait_for_function(
            "document.getElementById('params-status').className.includes('ok')", timeout=60_000)
        status = await page.text_content("#params-status")
        received, total = (int(x) for x in (status or "").split(" / "))
        assert received == total > 10
        rows_all = await page.locator("#params-table tr[data-name]").count()
        await page.fill("#params-filter", "wpnav_acc")
        await page.wait_for_function(
            "document.querySelectorAll('#params-table tr[data-name]').length === 1", timeout=5000)
        assert rows_all == total
        await page.click("#params-table tr[data-name='WPNAV_ACCEL']")
        assert await page.input_value("#param-value") == f"{before:g}"
        assert "50..500" in (await page.text_content("#param-sel-info") or "")
        btn = page.locator("#btn-param-set")
        box = await btn.bounding_box()
        assert box is not None
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2

        async def hold(ms: int) -> None:
            await page.mouse.move(cx, cy)
            await page.mouse.down()
            await page.wait_for_timeout(ms)
            await page.mouse.up()

        # a click and a short press: nothing is written
        await page.fill("#param-value", "120")
        await btn.click()
        await hold(300)
        await page.wait_for_selector(".hold-hint:not(.hidden)", timeout=3000)
        await page.wait_for_timeout(1200)
        assert await asyncio.to_thread(accel) == before
        # out of the metadata's range: refused with the reason, nothing changes
        await page.fill("#param-value", "5000")
        await hold(1400)
        await page.wait_for_function(
            "document.getElementById('toast').textContent.includes('422')", timeout=10_000)
        assert "50..500" in (await page.text_content("#toast") or "")
        assert await asyncio.to_thread(accel) == before
        # held 1 s with a good value: set, confirmed, and read back from the autopilot
        await page.fill("#param-value", "120")
        await hold(1400)
        await page.wait_for_function(
            "document.getElementById('toast').textContent.includes('WPNAV_ACCEL = 120')"
            " && document.getElementById('toast').className.includes('ok')", timeout=10_000)
        assert await asyncio.to_thread(accel) == 120.0
        cell = await page.text_content("#params-table tr[data-name='WPNAV_ACCEL'] td")
        assert cell == "120"
        # the browser logs the refused PUT's 422 itself; nothing else may fail on the page
        assert [e for e in errors if "status of 422" not in e] == []
    finally:
        sim.stop()
        gs.stop()
