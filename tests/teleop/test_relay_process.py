"""The relay process's safety properties, with real processes and sockets (issue 11, issue 14 item 5).

- the relay killed: an alarm at once, and a new relay, `disabled`, on the same ports;
- LiCAS feedback lost while tracking: hold with an alarm, back only through aligning;
- the main process stalled (SIGSTOP) longer than the relay's watchdog: hold, and no tracking
  again until a new enable;
- the main process (`groundstation run`) killed alone while tracking: the references stop,
  the relay exits, and a new `groundstation run` starts on the same ports.

No timing assertions: every wait is on an event, with generous timeouts for a loaded machine.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from groundstation.sim.leader import LeaderSim
from groundstation.sim.licas import LicasSim
from tests.brokers import free_port
from tests.support.ports import free_udp_port
from tests.teleop.test_teleop import POSE_A, TOLERANT, Rig, close_rig, make_rig, wait_until

ROOT = Path(__file__).resolve().parents[2]


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (an exited child nobody has reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await make_rig(teleop=TOLERANT)
    yield r
    await close_rig(r)


# ------------------------------------------------------------------ in-process ground station


async def test_relay_killed_raises_an_alarm_and_comes_back_disabled(rig: Rig) -> None:
    tel = rig.tel
    await wait_until(lambda: tel.feedback_fresh(), what="feedback")
    async with rig.leader(POSE_A):
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 10.0)
        pid, port = tel.relay_pid, tel.leader_port
        assert pid is not None and alive(pid)
        os.kill(pid, signal.SIGKILL)
        await wait_until(lambda: rig.gs.alarms.is_active("teleop.relay_down"), 5.0, "the relay alarm")
        assert tel.state == "disabled" and "relay" in tel.reason
        res = await rig.enable()  # while it is down: a clear refusal, not a hang
        assert not res.ok or tel.relay_pid != pid
        await wait_until(lambda: tel.relay_alive and tel.relay_pid != pid, 15.0, "a new relay")
        await wait_until(lambda: not rig.gs.alarms.is_active("teleop.relay_down"), 5.0, "alarm cleared")
        assert tel.leader_port == port  # the same ports, bound again
        # it comes back disabled: the leader streams, nothing is forwarded until enabled
        n = rig.sim.refs_applied  # type: ignore[union-attr]
        # the new relay's own status (until its first one, main still shows the dead relay's
        # counters and "restarting"): its reason, and the leader counted by it
        await wait_until(lambda: "restarted" in tel.reason and tel.counts["leader_valid"] > 10, 5.0,
                         "the leader at the new relay")
        assert tel.state == "disabled"
        assert rig.sim.refs_applied == n  # type: ignore[union-attr]
        task = {t.name: t for t in rig.gs.supervisor.health()}["teleop.relay"]
        assert task.restarts >= 1 and "exited" in (task.last_error or "")
        async with httpx.AsyncClient() as c:
            snap = (await c.get(rig.http + "/api/state")).json()
        assert snap["teleop"]["state"] == "disabled" and "restarted" in snap["teleop"]["reason"]
        assert snap["teleop_stats"]["relay"]["starts"] == 2
        assert set(snap["teleop_stats"]["dropped_to_consumers"]) == {"leader", "reference", "feedback"}
        assert any(a["id"] == "teleop.relay_down" for a in snap["alarms"])  # until acknowledged
        # and it works: enable -> aligning -> tracking
        await wait_until(lambda: tel.feedback_fresh(), what="feedback at the new relay")
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 10.0)


async def test_feedback_lost_while_tracking_holds_and_rejoins_through_aligning() -> None:
    # a long leader hold timeout: on this shared machine, a stalled test process must not make
    # the leader look silent (this test is about the feedback)
    rig = await make_rig(teleop={**TOLERANT, "hold_timeout_s": 3.0})
    try:
        await _feedback_lost(rig)
    finally:
        await close_rig(rig)


async def _feedback_lost(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    tel = rig.tel
    await wait_until(lambda: tel.feedback_fresh(), what="feedback")
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # feedback goes here: nobody reads it
    sink.bind(("127.0.0.1", 0))
    try:
        async with rig.leader(POSE_A):
            assert (await rig.enable()).ok
            await rig.wait_state("tracking", 10.0)
            k = len(rig.states)
            sim.set_feedback_to(sink.getsockname())
            await rig.wait_state("hold", 10.0)
            assert "feedback" in tel.reason
            await wait_until(lambda: rig.gs.alarms.is_active("teleop.feedback_lost"), 5.0, "the alarm")
            await wait_until(lambda: not tel.feedback_fresh(), 5.0, "stale feedback")
            n = sim.refs_applied
            await wait_until(lambda: tel.counts["leader_valid"] > 20, 5.0)
            leader_valid = tel.counts["leader_valid"]
            await wait_until(lambda: tel.counts["leader_valid"] > leader_valid + 10, 5.0)
            assert tel.state == "hold"  # the leader streams, but it does not rejoin blind
            assert sim.refs_applied == n
            sim.set_feedback_to(rig.feedback_addr)
            await rig.wait_state("tracking", 10.0)
            await wait_until(lambda: not rig.gs.alarms.is_active("teleop.feedback_lost"), 5.0)
        states = [s for _, s in rig.states[k:]]
        assert states[0] == "hold"
        assert "aligning" in states and states.index("aligning") < states.index("tracking")
    finally:
        sink.close()


# ------------------------------------------------------------------ `groundstation run` processes


class Run:
    """A `groundstation run` process on fixed ports, with a LiCAS sim and a leader in this test."""

    def __init__(self, ports: dict[str, int], licas: LicasSim, config: Path) -> None:
        self.ports = ports
        self.licas = licas
        self.base = f"http://127.0.0.1:{ports['http']}"
        p = ports
        env = dict(os.environ, PYTHONUNBUFFERED="1",
                   PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "groundstation", "run",
             "--mavlink", f"udpin:127.0.0.1:{p['mav']}", "--leader", f"127.0.0.1:{p['leader']}",
             "--licas", f"127.0.0.1:{licas.ref_port}", "--licas-feedback", f"127.0.0.1:{p['fb']}",
             "--licas-keepalive", f"127.0.0.1:{licas.opcode_port}",
             "--mqtt", f"embedded://127.0.0.1:{p['mqtt']}", "--http", f"127.0.0.1:{p['http']}",
             "--viser", f"127.0.0.1:{p['viser']}", "--vehicle", "relay", "--config", str(config)],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    async def state(self) -> dict[str, Any]:
        async with httpx.AsyncClient(timeout=5.0) as c:
            return (await c.get(self.base + "/api/state")).json()  # type: ignore[no-any-return]

    async def post(self, path: str, body: dict[str, Any] | None = None) -> httpx.Response:
        async with httpx.AsyncClient(timeout=5.0) as c:
            return await c.post(self.base + path, json=body)

    async def wait(self, pred: Any, timeout_s: float, what: str) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        last: Any = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"groundstation run exited ({self.proc.returncode}) waiting for {what}")
            try:
                last = await self.state()
                if pred(last):
                    return last
            except (httpx.HTTPError, ValueError):
                pass
            await asyncio.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}; last teleop: {last and last.get('teleop')}")

    async def tracking(self) -> dict[str, Any]:
        await self.wait(lambda s: s["links"]["licas"]["up"] and s["links"]["leader"]["up"], 60, "the links")
        deadline = time.monotonic() + 60.0
        while True:  # as an operator would: enable again after a hold that needs it
            r = await self.post("/api/teleop/enable")
            assert r.status_code == 200, r.text
            try:
                return await self.wait(lambda s: s["teleop"]["state"] == "tracking", 10, "tracking")
            except AssertionError:
                if time.monotonic() > deadline:
                    raise

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


# the watchdog above this shared machine's own stalls of a few hundred ms (the stall below is 1 s)
CONFIG = """
[teleop]
main_watchdog_s = 0.6
hold_timeout_s = 0.5
feedback_max_age_s = 1.5
"""


@pytest.fixture
async def field(tmp_path: Path) -> AsyncIterator[tuple[dict[str, int], LicasSim, LeaderSim, Path]]:
    config = tmp_path / "gs.toml"
    config.write_text(CONFIG)
    ports = {k: free_udp_port() for k in ("mav", "leader", "fb")}
    ports.update(http=free_port(), viser=free_port(), mqtt=free_port())
    licas = LicasSim(ref_addr=("127.0.0.1", 0), opcode_addr=("127.0.0.1", 0),
                     feedback_to=("127.0.0.1", ports["fb"]), record=False)
    await licas.start()
    leader = LeaderSim(to=("127.0.0.1", ports["leader"]), rate_hz=200.0, pattern="fixed", pose=POSE_A)
    await leader.start()
    try:
        yield ports, licas, leader, config
    finally:
        await leader.stop()
        await licas.stop()


@pytest.mark.slow  # starts `groundstation run`
async def test_main_stalled_past_the_watchdog_holds_until_enabled(field: Any) -> None:
    ports, licas, _leader, config = field
    run = Run(ports, licas, config)
    try:
        s = await run.tracking()
        assert s["teleop_stats"]["relay"]["alive"]
        n0 = licas.refs_applied
        await wait_until(lambda: licas.refs_applied > n0 + 20, 10.0, "references while tracking")
        os.kill(run.proc.pid, signal.SIGSTOP)  # the main loop stalls: no heartbeat for 1 s
        try:
            await asyncio.sleep(1.0)
            n1 = licas.refs_applied
            await asyncio.sleep(0.3)
            stalled_refs = licas.refs_applied - n1
        finally:
            os.kill(run.proc.pid, signal.SIGCONT)
        assert stalled_refs == 0, "references went on while main was stalled past the watchdog"
        s = await run.wait(lambda s: s["teleop"]["state"] == "hold", 10, "hold, seen from main")
        assert "main process" in s["teleop"]["reason"]
        assert s["teleop_stats"]["main_lost"] >= 1
        # main is back and the leader streams: it never resumes tracking by itself
        v0 = s["teleop_stats"]["leader_valid"]
        s = await run.wait(lambda s: s["teleop_stats"]["leader_valid"] > v0 + 100, 10, "the leader streaming")
        assert s["teleop"]["state"] == "hold"
        assert any(a["id"] == "teleop.main_stalled" and a["active"] for a in s["alarms"])
        # a new enable: through aligning, back to tracking
        r = await run.post("/api/teleop/enable")
        assert r.status_code == 200 and r.json()["state"] in ("aligning", "tracking"), r.text
        await run.wait(lambda s: s["teleop"]["state"] == "tracking", 30, "tracking again")
    finally:
        run.stop()


@pytest.mark.slow  # starts `groundstation run`
async def test_main_killed_the_relay_holds_and_exits_and_a_new_run_starts(field: Any) -> None:
    ports, licas, _leader, config = field
    run = Run(ports, licas, config)
    try:
        s = await run.tracking()
        relay_pid = s["teleop_stats"]["relay"]["pid"]
        assert alive(relay_pid)
        n0 = licas.refs_applied
        await wait_until(lambda: licas.refs_applied > n0 + 20, 10.0, "references while tracking")
        os.kill(run.proc.pid, signal.SIGKILL)  # main alone, not its process group
        run.proc.wait(10)
        await wait_until(lambda: not alive(relay_pid), 10.0, "the relay to exit")
        # a datagram the relay sent just before it exited may still sit in LiCAS's socket
        # buffer: let the simulator's loop read it, then nothing more may arrive
        await asyncio.sleep(0.2)
        n1 = licas.refs_applied + licas.refs_ignored
        await wait_until(lambda: licas.status == "stopped", 10.0, "LiCAS's own keep-alive stop")
        assert licas.refs_applied + licas.refs_ignored == n1  # nothing after the relay left
        # its ports are free: a new ground station starts on the same ones
        again = Run(ports, licas, config)
        try:
            s = await again.wait(lambda s: s["teleop_stats"]["relay"]["alive"], 60, "the new run")
            assert s["teleop_stats"]["ports"]["leader"] == ports["leader"]
            assert s["teleop"]["state"] == "disabled"
            n2 = licas.refs_applied
            s = await again.wait(lambda s: s["teleop_stats"]["leader_valid"] > 50, 30, "the leader")
            assert licas.refs_applied == n2  # disabled: nothing sent until an operator enables
            await again.tracking()
        finally:
            again.stop()
    finally:
        run.stop()
