"""A clean `groundstation demo` ends its first minute with no alarm to act on, and still raises
the true ones: the autopilot link lost (the simulator killed) and motion capture lost (its stream
stopped with it).

The simulator's OptiTrack has its realistic occlusions on (50-400 ms, about one per body every
20 s): the test asserts that each dropout the ground station counted was over within the
debounce (tests/mocap/test_mocap.py makes one deterministically).
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from tests.support.procs import DemoProcess, Ports
from tests.support.waiting import wait_for, wait_until

pytestmark = pytest.mark.slow

QUIET_AFTER_S = 60.0


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _sim_pid(demo_pid: int) -> int:
    for c in _children(demo_pid):
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"sim" in cmd and b"groundstation" in cmd:
            return c
    raise AssertionError("the demo's simulator process was not found")


def _ids(state: dict[str, Any]) -> list[str]:
    return [a["id"] for a in state["alarms"]]


def test_a_clean_demo_is_quiet_after_its_first_minute_and_a_real_loss_alarms(tmp_path: Path) -> None:
    demo = DemoProcess(Ports(), tmp_path)
    t0 = time.monotonic()
    demo.start()
    try:
        seen: dict[str, str] = {}  # every alarm listed at any time in the first minute
        while time.monotonic() - t0 < QUIET_AFTER_S:
            for a in demo.state()["alarms"]:
                seen.setdefault(a["id"], f"{a['severity']}: {a['text']}")
            time.sleep(1.0)
        s = demo.state()
        # /api/state lists the active alarms and the cleared-but-unacknowledged ones: none
        assert s["alarms"] == [], (s["alarms"], seen, s.get("loop"))
        bodies = s["mocap"]["bodies"]
        assert bodies["uav"]["tracking"] and bodies["tip"]["tracking"]
        # the simulated occlusions (about one per body every 20 s, 50-400 ms) that outlasted the
        # body timeout were counted, each one over within the debounce: none alarmed
        for b in ("uav", "tip"):
            assert bodies[b]["dropouts"] == bodies[b]["short_dropouts"], bodies
        assert s["battery"]["level"] == "ok", s["battery"]
        assert all(link["up"] for name, link in s["links"].items()
                   if name in ("mavlink", "mqtt", "mocap", "vsl", "licas")), s["links"]

        # the true ones: the simulator killed (the aircraft, its OptiTrack, its VSL node gone)
        os.kill(_sim_pid(demo.pid), signal.SIGKILL)
        t_kill = time.monotonic()
        wait_until(lambda: "mavlink.lost" in _ids(demo.state()), 10.0, "the autopilot link's alarm")
        t_mav = time.monotonic() - t_kill
        wait_until(lambda: {"mocap.lost", "mocap.uav.lost", "mocap.tip.lost"} <= set(_ids(demo.state())),
                   10.0, "motion capture's alarms")
        s = demo.state()
        mav = next(a for a in s["alarms"] if a["id"] == "mavlink.lost")
        assert mav["active"] and mav["severity"] == "critical"
        assert all(a["active"] for a in s["alarms"] if a["id"].startswith("mocap."))
        assert not s["links"]["mavlink"]["up"] and not s["links"]["mocap"]["up"]
        # a link that was up shows lost at once: within its timeout and the watch's period
        assert t_mav < 5.0, t_mav
        assert wait_for(lambda: demo.state()["battery"]["level"], 2.0, "battery level") != "critical"
    finally:
        demo.stop()
