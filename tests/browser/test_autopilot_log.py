"""The dashboard's Autopilot log panel (issue 28): the autopilot's NOTICE and INFO texts are
listed there, newest first, and never in the alarm list; a WARNING is in both; DEBUG in neither."""

from __future__ import annotations

import os
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import StatusText
from groundstation.vehicle.statuslog import StatusLog
from tests.browser.test_browser import console_errors, url

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
]


async def test_info_texts_are_in_the_log_panel_not_in_the_alarm_list(browser: Any) -> None:
    gs = GroundStation(Config(http="127.0.0.1:0"), services=["groundstation.dashboard"])
    StatusLog(gs).install()
    await gs.start()
    try:
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(url(gs))
        await page.wait_for_function("document.getElementById('alarm-chip') !== null")
        for sev, text in ((6, "EKF3 IMU0 is using GPS"), (5, "GPS 1: detected u-blox"),
                          (7, "debug: scheduler 400 Hz"), (4, "Crash: Disarming")):
            gs.bus.publish("vehicle/statustext", StatusText(1000.0, sev, text))
        await page.wait_for_function("document.querySelectorAll('#aplog li').length === 3", timeout=15000)
        await page.wait_for_function(
            "document.getElementById('alarms').textContent.includes('Crash: Disarming')", timeout=15000)
        rows = await page.eval_on_selector_all(
            "#aplog li", "els => els.map(e => [e.querySelector('.lvl').textContent, e.querySelector('.txt').textContent])")
        alarms_text = await page.text_content("#alarms")
        count = await page.text_content("#aplog-count")
    finally:
        await gs.stop()
    assert rows == [["WARNING", "Crash: Disarming"], ["NOTICE", "GPS 1: detected u-blox"],
                    ["INFO", "EKF3 IMU0 is using GPS"]]
    assert "EKF3" not in (alarms_text or "") and "u-blox" not in (alarms_text or "")
    assert "debug" not in (alarms_text or "") and count == "3"
    assert errors == []
