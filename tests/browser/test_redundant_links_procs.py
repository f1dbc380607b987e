"""Issue 22, redundant links through the real processes: `groundstation run --mavlink A --mavlink
B` and `groundstation sim --mavlink A' --mavlink B'`, each link through a UDP relay this test can
cut. In Debian Chromium the top bar shows one chip per link; cutting the active one turns its
chip red and raises the warning `mavlink.link_lost`, not `mavlink.lost`; the vehicle stays
connected with its telemetry fresh, and the next command goes out once, on the other link.
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation.devices.mavlink.link import mavlink, mode_number
from tests.browser.test_browser import console_errors
from tests.e2e.harness import GsProcess, Ports, Process, free_udp_port, sim_args, wait_until
from tests.vehicle.test_redundant_links import Relay

pytestmark = [
    pytest.mark.browser,
    pytest.mark.slow,
    pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium"),
    pytest.mark.timeout(300),
]
pytest.importorskip("playwright.async_api")


async def test_two_links_chips_cut_one_and_fly_on_the_other(tmp_path: Path, browser: Any) -> None:
    p = Ports()
    second = free_udp_port()
    a = await Relay(p.mav).start()
    b = await Relay(second).start()
    v = "red"
    gs = GsProcess(p, tmp_path, vehicle=v, extra=["--mavlink", f"udpin:127.0.0.1:{second}"]).start()
    args = sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none"])
    args[args.index(f"udpout:127.0.0.1:{p.mav}")] = f"udpout:127.0.0.1:{a.port}"
    args += ["--mavlink", f"udpout:127.0.0.1:{b.port}"]
    sim = Process(args, tmp_path / "sim.log").start()

    def state() -> dict[str, Any]:
        return gs.state()

    def alarm_ids(s: dict[str, Any]) -> set[str]:
        return {x["id"] for x in s["alarms"] if x.get("active", True)}
    try:
        await asyncio.to_thread(wait_until, lambda: (s := state())["vehicle"]["connected"]
                                and s["mavlink"]["links"] is not None
                                and all(x["live"] for x in s["mavlink"]["links"]), 90, "both links up")
        page = await browser.new_page(viewport={"width": 1366, "height": 768})
        errors = console_errors(page)
        await page.goto(gs.base + "/")
        try:
            await page.wait_for_function(
                "['tb-mavlink-0', 'tb-mavlink-1'].every(id => { const e = document.getElementById(id);"
                " return e && e.textContent.includes('Hz') && e.className.includes('ok'); })", timeout=30_000)
        except Exception:
            html = await page.evaluate("document.getElementById('tb-mavlinks').outerHTML")
            raise AssertionError(f"{html} {errors} {(await asyncio.to_thread(state))['mavlink']['links']}") from None
        assert "\u25cf" in (await page.text_content("#tb-mavlink-0") or "")  # the active one
        s = await asyncio.to_thread(state)
        assert s["mavlink"]["links"][1]["duplicates"] > 0  # the sim's frames arrive twice, kept once
        # cut the active link
        a.cut = True
        t_cut = time.monotonic()
        ages: list[float] = []

        def warned() -> bool:
            s = state()
            ages.append(s["links"]["mavlink"]["age_s"] or 0.0)
            return "mavlink.link_lost" in alarm_ids(s)
        await asyncio.to_thread(wait_until, warned, 30, "the mavlink.link_lost warning")
        await page.wait_for_function(
            "document.getElementById('tb-mavlink-0').className.includes('bad')"
            " && document.getElementById('tb-mavlink-0').textContent.includes('LOST')", timeout=15_000)
        s = await asyncio.to_thread(state)
        assert s["vehicle"]["connected"] and "mavlink.lost" not in alarm_ids(s)
        assert max(ages) < 1.0, ages  # the vehicle's messages never stopped coming
        assert s["mavlink"]["links"][1]["active"] and time.monotonic() - t_cut < 60
        # the next command goes out once, on the link that holds
        code, res = await asyncio.to_thread(gs.post, "/api/vehicle/mode", {"mode": "LOITER"})
        assert code == 200, res
        loiter = float(mode_number("LOITER") or 0)
        assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter),
                b.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter)) == (0, 1)
        # the link is back: the warning clears
        a.cut = False
        await asyncio.to_thread(wait_until, lambda: "mavlink.link_lost" not in alarm_ids(state()), 30,
                                "the warning cleared")
        assert errors == []
    finally:
        sim.stop()
        gs.stop()
        a.close()
        b.close()
