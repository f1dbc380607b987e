"""The fleet page in Debian chromium: one card per vehicle on the broker, live."""

from __future__ import annotations

import json
import os
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.devices.mqtt import make_client
from tests.brokers import BrokerHandle, free_port

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
]

FAST = {"mqtt": {"reconnect_min_s": 0.05, "reconnect_max_s": 0.3, "mirror_hz": 10.0}}


async def test_fleet_page_shows_two_vehicles(embedded_broker: BrokerHandle, browser: Any,
                                             tmp_path: Any) -> None:
    stations = []
    for v in ("uav1", "uav2"):
        gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}", mqtt=embedded_broker.url, vehicle=v,
                                  sections=dict(FAST)), services=["groundstation.mqtt"])
        await gs.start()
        stations.append(gs)
    fleet = GroundStation(Config(http=f"127.0.0.1:{free_port()}", mqtt=embedded_broker.url),
                          services=["groundstation.fleet"], commands=False)
    await fleet.start()
    try:
        async with make_client(embedded_broker.url, identifier="t-fleet-page") as c:
            await c.publish("vsl/uav2/state", json.dumps(
                {"t": 1.0, "sigma_target": 1.0, "sigma": 0.6, "encoder": 1, "motor_target": 2,
                 "load_n": 1.0, "moving": True, "fault": None, "last_cmd_id": "a"}), qos=1)
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        await page.goto(f"http://127.0.0.1:{fleet.http_port}/fleet")
        await page.wait_for_selector('section.vcard[data-vehicle="uav1"]', timeout=20000)
        await page.wait_for_selector('section.vcard[data-vehicle="uav2"]', timeout=20000)
        await page.wait_for_function(
            """() => document.querySelector('section.vcard[data-vehicle="uav2"] .vsl-text')
                     .textContent.startsWith('0.60')""", timeout=20000)
        uav1 = await page.text_content('section.vcard[data-vehicle="uav1"] .vsl-text')
        assert uav1 is not None and uav1.startswith("—")  # uav2's sigma is not uav1's
        status = await page.text_content('section.vcard[data-vehicle="uav1"] h2 .chip')
        assert status == "online"
        await page.screenshot(path=str(tmp_path / "fleet-1366x768.png"))
        await stations[0].stop()
        await page.wait_for_function(
            """() => document.querySelector('section.vcard[data-vehicle="uav1"]')
                     .classList.contains('offline')""", timeout=20000)
        assert errors == []
    finally:
        for gs in stations[1:] + [fleet]:
            await gs.stop()
