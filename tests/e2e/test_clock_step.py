"""Fault 7: the wall clock steps by +-1 h (NTP, an operator fixing the date) in flight.

Every timeout and hold timer of the ground station (and of the simulated aircraft, which runs
on the same laptop in `groundstation demo`) runs on the monotonic clock; wall time is only a
timestamp. The test runs a ground station and the simulated aircraft in this process, steps
`time.time` by +1 h and then -1 h while tracking at 200 Hz, and checks that nothing fires (no
hold, no link lost, no alarm) and nothing freezes (references keep flowing, and a silent
leader still leads to hold, a dead link still shows lost).
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core import config
from groundstation.sim.world import SimSettings, SimWorld
from tests.e2e.harness import Follower, Leader, Ports

pytestmark = pytest.mark.slow

SERVICES = ["groundstation.vehicle", "groundstation.mqtt", "groundstation.vsl", "groundstation.teleop",
            "groundstation.mocap", "groundstation.recording", "groundstation.scheduler"]


async def until(pred: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


async def test_wall_clock_step_fires_nothing_and_freezes_nothing(monkeypatch: pytest.MonkeyPatch,
                                                                  tmp_path: Any) -> None:
    real_time = time.time
    offset = [0.0]
    monkeypatch.setattr(time, "time", lambda: real_time() + offset[0])
    p = Ports()
    fol = Follower(p)
    lead = Leader(p, rate_hz=200)
    cfg = config.load(env={}, overrides={
        "mavlink": f"udpin:127.0.0.1:{p.mav}", "leader": f"127.0.0.1:{p.leader}",
        "licas": f"127.0.0.1:{p.licas}", "licas_feedback": f"127.0.0.1:{p.fb}",
        "licas_keepalive": f"127.0.0.1:{p.ka}", "mqtt": f"embedded://127.0.0.1:{p.mqtt}",
        "http": "127.0.0.1:0", "record": str(tmp_path / "clock.mcap"), "vehicle": "clk",
        "sections": {"teleop": {"hold_timeout_s": 0.5, "feedback_max_age_s": 1.5}}})
    gs = GroundStation(cfg, services=SERVICES)
    await gs.start()
    world = SimWorld(SimSettings(vehicle="clk", mavlink=f"udpout:127.0.0.1:{p.mav}", leader="none",
                                 mqtt="none", mocap=False, licas_sim=False, physics_hz=200.0))
    states: list[str] = []
    lost: list[str] = []
    gs.bus.listen("teleop/state", lambda _t, m: states.append(m.state))
    gs.bus.listen("link/mavlink", lambda _t, h: None if h.up else lost.append("mavlink"))
    gs.bus.listen("link/leader", lambda _t, h: None if h.up else lost.append("leader"))
    hbs: list[float] = []
    gs.bus.listen("vehicle/heartbeat", lambda _t, m: hbs.append(time.monotonic()))
    tel = gs.services["teleop"]
    veh = gs.services["vehicle"]
    try:
        async with world:
            await until(lambda: veh.connected and gs.links.monitors["licas"].up(), 60, "vehicle and feedback")
            res = await gs.bus.request("cmd/teleop", _enable())
            assert res.ok, res
            await until(lambda: tel.state == "tracking", 30, "tracking")
            states.clear()
            lost.clear()
            alarms_before = {a.id for a in gs.alarms.listed() if a.active}
            for step in (3600.0, -3600.0, -3600.0, 3600.0):  # +1 h, back, -1 h, back
                offset[0] += step
                n_refs, n_hb = len(fol.refs), len(hbs)
                # a few seconds of streaming under the stepped clock: more than every timeout
                # (hold 0.5 s, leader link 0.5 s, MAVLink 3 s) would take to fire
                await until(lambda n=n_refs, h=n_hb: len(fol.refs) > n + 800 and len(hbs) > h + 4,
                            60, f"references and heartbeats under a {offset[0]:+.0f} s clock")
                assert tel.state == "tracking" and states == [], (offset[0], states, tel.reason)
                assert lost == [] and veh.connected
            assert {a.id for a in gs.alarms.listed() if a.active} <= alarms_before
            # nothing froze: a silent leader still holds, under a clock an hour behind
            offset[0] = -3600.0
            lead.sending = False
            await until(lambda: tel.state == "hold", 30, "hold after the leader fell silent")
            lead.sending = True
            res = await gs.bus.request("cmd/teleop", _enable())
            await until(lambda: tel.state == "tracking", 30, "tracking again")
            # and a dead aircraft is still shown lost
        await until(lambda: not veh.connected, 30, "the link lost once the aircraft stopped")
    finally:
        await gs.stop()
        lead.close()
        fol.close()


def _enable() -> Any:
    from groundstation.core.messages import TeleopCommand

    return TeleopCommand("enable", source="api")
