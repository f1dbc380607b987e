"""The real ArduCopter SITL booting to armable beside the ground station: the alarm list shows
only what ArduCopter itself says is wrong (its pre-arm reasons, while it repeats them); its INFO
chatter ("ArduPilot Ready", "EKF3 IMU0 is using GPS", "GPS 1: detected u-blox") is in the
Autopilot log and never an alarm; no battery alarm on its full 3S pack."""

from __future__ import annotations

import asyncio
import time
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from tests.support.ports import free_udp_port
from tests.support.sitl import SITL_SKIP, sitl_process

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240), SITL_SKIP]


async def test_sitl_boot_lists_only_what_arducopter_says_is_wrong() -> None:
    port = free_udp_port()
    gs = GroundStation(Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0",
                              sections={"mavlink": {"link_timeout_s": 3.0}}),
                       services=["groundstation.vehicle"])
    await gs.start()
    proc = sitl_process(port, speedup=5).start()
    listed: dict[str, dict[str, Any]] = {}  # every alarm listed at any poll
    state: dict[str, Any] = {}
    armable_at: float | None = None
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            deadline = time.monotonic() + 150
            while time.monotonic() < deadline:
                assert proc.running(), proc.output()
                state = (await c.get("/api/state")).json()
                for a in state["alarms"]:
                    listed.setdefault(a["id"], a)
                v = state["vehicle"]
                if armable_at is None and v["ekf"] and v["ekf"]["healthy"] and v["gps"] \
                        and v["gps"]["fix_type"] >= 3:
                    armable_at = time.monotonic()
                if armable_at is not None and time.monotonic() - armable_at > 5.0:
                    break
                await asyncio.sleep(0.5)
    finally:
        proc.stop()
        await gs.stop()
    assert armable_at is not None, state["vehicle"]
    log = [e["text"] for e in state["autopilot_log"]["entries"]]
    info = [e["text"] for e in state["autopilot_log"]["entries"] if e["level"] in ("info", "notice")]
    assert "ArduPilot Ready" in log and any("is using GPS" in t for t in info), log
    # every alarm ever listed was ArduCopter's own (its warnings and pre-arm reasons) ...
    assert all(a["source"] == "autopilot" for a in listed.values()), [(a["id"], a["text"]) for a in listed.values()]
    # ... none of its INFO/NOTICE texts among them, and no false battery alarm on a full pack
    assert not set(info) & {a["text"] for a in listed.values()}, listed
    assert "battery.low" not in listed and state["battery"]["level"] == "ok"
    # what is listed at the end is what ArduCopter still says now: active, not leftovers
    assert all(a["active"] for a in state["alarms"] if a["id"].startswith("autopilot.prearm.")), state["alarms"]
