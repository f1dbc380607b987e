"""Fault 7: the wall clock steps by +-1 h (NTP, an operator fixing the date) in flight.

Every timeout and hold timer of the ground station (and of the simulated aircraft, which runs
on the same laptop in `groundstation demo`) runs on the monotonic clock; wall time is only a
timestamp. The test runs a ground station and the simulated aircraft in this process, steps
the wall clock by +1 h and then -1 h while tracking at 200 Hz, and checks that nothing fires (no
hold, no link lost, no alarm) and nothing freezes (references keep flowing, and a silent
leader still leads to hold, a dead link still shows lost).

The clock is stepped for the ground-station laptop: `time.time` in this process (the ground
station, the simulated aircraft) and, through libfaketime (`LD_PRELOAD`, its offset read
from a file at every call), in the teleop relay's own process; the relay's stamps on the
references it sends show that it saw each step. The AC1 leader is a computer of its own: its
stub stamps its samples with the real clock (a step of the leader's own clock is the relay's
"reordered" case, docs/teleop.md). Without libfaketime (`apt-get install
libfaketime`) the test skips with that reason.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core import config
from groundstation.devices import process as helper_process
from groundstation.devices.licas.codec import pack_reference
from groundstation.sim.world import SimSettings, SimWorld
from tests.e2e.harness import Follower, Leader, Ports
from tests.support.waiting import wait_until_async

LIBFAKETIME = "/usr/lib/x86_64-linux-gnu/faketime/libfaketime.so.1"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not os.path.exists(LIBFAKETIME),
                                 reason="needs libfaketime for the relay process's clock (apt-get install libfaketime)")]

SERVICES = ["groundstation.vehicle", "groundstation.mqtt", "groundstation.vsl", "groundstation.teleop",
            "groundstation.mocap", "groundstation.recording", "groundstation.scheduler"]


async def until(pred: Any, timeout_s: float, what: str) -> None:
    await wait_until_async(pred, timeout_s, what, period_s=0.01)


def step_the_relays_clock(monkeypatch: pytest.MonkeyPatch, offset_file: Path) -> None:
    """The relay process (only it: libfaketime's time.sleep is broken with a real monotonic
    clock, and the relay never sleeps, it selects) starts with libfaketime reading its wall
    clock offset from `offset_file` at every call; the monotonic clock stays real."""
    offset_file.write_text("+0\n")
    real_spawn = helper_process.spawn_module

    def spawn(module: str, args: list[str], pass_fds: tuple[int, ...] = (), stdout: int | None = None) -> Any:
        if module != "groundstation.teleop.relay":
            return real_spawn(module, args, pass_fds, stdout)
        saved = dict(os.environ)
        os.environ.update({"LD_PRELOAD": LIBFAKETIME, "FAKETIME_TIMESTAMP_FILE": str(offset_file),
                           "FAKETIME_NO_CACHE": "1", "DONT_FAKE_MONOTONIC": "1"})
        try:
            return real_spawn(module, args, pass_fds, stdout)
        finally:
            os.environ.clear()
            os.environ.update(saved)

    monkeypatch.setattr(helper_process, "spawn_module", spawn)


class OwnClockLeader(Leader):
    """The leader stub on a clock of its own (the AC1 leader's computer), not the stepped one."""

    def __init__(self, p: Ports, rate_hz: float, clock: Any) -> None:
        self.clock = clock
        super().__init__(p, rate_hz=rate_hz)

    def datagram(self) -> bytes:
        q = self.q
        return pack_reference(1, 0.005, tuple(q[:4]), tuple(q[4:]), self.clock())


def set_offset(offset_file: Path, seconds: float) -> None:
    tmp = offset_file.with_suffix(".new")
    tmp.write_text(f"{seconds:+.0f}\n")
    tmp.replace(offset_file)  # whole, never half-written, for the relay's next read


async def test_wall_clock_step_fires_nothing_and_freezes_nothing(monkeypatch: pytest.MonkeyPatch,
                                                                  tmp_path: Any) -> None:
    real_time = time.time
    offset = [0.0]
    monkeypatch.setattr(time, "time", lambda: real_time() + offset[0])
    offset_file = tmp_path / "faketime"
    step_the_relays_clock(monkeypatch, offset_file)
    p = Ports()
    fol = Follower(p)
    lead = OwnClockLeader(p, 200, real_time)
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
    relay_stamps: list[tuple[float, float]] = []  # (the relay's wall clock, the real one)
    gs.bus.listen("teleop/reference", lambda _t, r: relay_stamps.append((r.t, real_time())))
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
            # before any step the relay's clock is the real one
            assert relay_stamps and abs(relay_stamps[-1][0] - relay_stamps[-1][1]) < 1.0, relay_stamps[-1:]
            for step in (3600.0, -3600.0, -3600.0, 3600.0):  # +1 h, back, -1 h, back
                offset[0] += step
                set_offset(offset_file, offset[0])
                n_refs, n_hb = len(fol.refs), len(hbs)
                # the relay saw the step: the references it sends carry the stepped clock
                await until(lambda o=offset[0]: bool(relay_stamps) and abs(
                    relay_stamps[-1][0] - relay_stamps[-1][1] - o) < 1.0, 10,
                            f"the relay's clock at {offset[0]:+.0f} s")
                # a few seconds of streaming under the stepped clock: more than every timeout
                # (hold 0.5 s, leader link 0.5 s, MAVLink 3 s) would take to fire
                await until(lambda n=n_refs, h=n_hb: len(fol.refs) > n + 800 and len(hbs) > h + 4,
                            60, f"references and heartbeats under a {offset[0]:+.0f} s clock")
                assert tel.state == "tracking" and states == [], (offset[0], states, tel.reason)
                assert lost == [] and veh.connected
            assert {a.id for a in gs.alarms.listed() if a.active} <= alarms_before
            # nothing froze: a silent leader still holds, under a clock an hour behind
            offset[0] = -3600.0
            set_offset(offset_file, offset[0])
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
