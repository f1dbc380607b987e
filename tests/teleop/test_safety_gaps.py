"""Issue 25's safety paths, against the real relay process (`python -m groundstation.teleop.relay`
started by an in-process ground station) with the LiCAS simulator over loopback; what the arms
get is read at the simulator:

- e-stop from aligning and from hold: nothing is sent after it, also when the leader comes back;
- leader samples older than the newest (`reordered`) or late by more than `hold_timeout_s`
  (`stale`) never reach the arms, and are counted;
- aligning that does not converge (a follower stuck) holds after `align_timeout_s` with an alarm
  naming the joint that lags, and only a new enable retries;
- a relay alive but stalled (SIGSTOP) raises `teleop.relay_stalled`, cleared when it reports again;
- the command port's settings: `command_http = "off"`, `"HOST:PORT"`, the 503 before main's
  token arrives (a relay process started by hand), `ping`, and the token handed to a restarted relay.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from groundstation.devices.licas import codec as lc
from groundstation.devices.process import INIT, spawn_module
from groundstation.teleop import channel as ch
from groundstation.teleop.settings import TeleopSettings, settings_to_dict
from tests.support.ports import free_tcp_port
from tests.teleop.test_teleop import POSE_A, TOLERANT, Rig, close_rig, flat, make_rig, wait_until

D = math.pi / 180
FAR = ((60 * D, 60 * D, 0.0, 90 * D), (60 * D, -60 * D, 0.0, 90 * D))  # 3 s to align at 0.5 rad/s
EVIL = ((-50 * D, 50 * D, 40 * D, -100 * D), (-50 * D, -50 * D, -40 * D, -100 * D))
TOKEN = "safety-gaps-token-0123456789"


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await make_rig(teleop=TOLERANT)
    yield r
    await close_rig(r)


def dist(q: Any, pose: Any) -> float:
    return max(abs(a - b) for a, b in zip(q, flat(pose), strict=True))


async def _nothing_sent_after(rig: Rig, what: str) -> None:
    """No reference reaches the simulator any more (it runs on this loop: what was in flight is
    read first)."""
    sim = rig.sim
    assert sim is not None
    await asyncio.sleep(0.3)
    n = sim.refs_applied
    await asyncio.sleep(1.0)
    assert sim.refs_applied == n, f"references after {what}"


# ------------------------------------------------------------------ e-stop from aligning and hold


async def test_estop_from_aligning(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh(), 10.0, "feedback")
    async with rig.leader(FAR):
        assert (await rig.enable()).ok
        await rig.wait_state("aligning", 10.0)
        await wait_until(lambda: rig.tel.counts["aligning_refs"] > 5, 10.0, "aligning references")
        res = await rig.gs.bus.request("cmd/teleop", rig_cmd("estop"))
        assert res.ok and res.data["state"] == "estop", res
        await _nothing_sent_after(rig, "an e-stop while aligning")
        assert rig.tel.state == "estop"
        assert dist(sim.q, FAR) > 0.3  # it stopped part-way
        k = sim.keepalives
        await wait_until(lambda: sim.keepalives > k + 1, 10.0, "keep-alives through the e-stop")


async def test_estop_from_hold(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh(), 10.0, "feedback")
    # hold "waiting for the leader": enabled with no leader yet
    assert (await rig.enable()).ok
    await rig.wait_state("hold", 10.0)
    res = await rig.gs.bus.request("cmd/teleop", rig_cmd("estop"))
    assert res.ok and rig.tel.state == "estop"
    n = sim.refs_applied
    async with rig.leader(POSE_A):  # the leader arrives: nothing is sent, no aligning
        await wait_until(lambda: rig.tel.counts["leader_valid"] > 50, 10.0, "the leader at the relay")
        assert sim.refs_applied == n and rig.tel.state == "estop"
        # a hold after tracking (the leader falls silent), then an e-stop
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 20.0)
    await rig.wait_state("hold", 10.0)
    res = await rig.gs.bus.request("cmd/teleop", rig_cmd("estop"))
    assert res.ok
    async with rig.leader(POSE_A):
        await _nothing_sent_after(rig, "an e-stop in hold, the leader back")
        assert rig.tel.state == "estop"


def rig_cmd(action: str) -> Any:
    from groundstation.core.messages import TeleopCommand
    return TeleopCommand(action)  # type: ignore[arg-type]


# ------------------------------------------------------------------ stale and reordered leader samples


async def test_reordered_and_stale_leader_samples_never_reach_the_arms(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh(), 10.0, "feedback")
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    t0 = time.monotonic()
    stamp = 500.0  # the leader's own clock

    def now_ts() -> float:
        return stamp + time.monotonic() - t0

    def send(pose: Any, ts: float) -> None:
        tx.sendto(lc.pack_reference(1, 0.01, pose[0], pose[1], timestamp=ts), rig.leader_addr)

    streaming = True

    async def stream() -> None:
        while streaming:
            send(POSE_A, now_ts())
            await asyncio.sleep(0.005)

    task = asyncio.create_task(stream())
    try:
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 20.0)
        await asyncio.sleep(0.3)  # past the speed limiter's last steps out of aligning
        t_ok = time.monotonic()
        # a sample from the past (older than the newest) with another pose: reordered, dropped
        for _ in range(5):
            send(EVIL, now_ts() - 0.05)
            await asyncio.sleep(0.04)
        await wait_until(lambda: rig.tel.rejected.get("reordered", 0) >= 5, 10.0, "reordered counted")
        assert rig.tel.state == "tracking"
        # every reference meanwhile is the leader's pose: not one step towards the old sample's
        tracked = [q for t, _, q in sim.history if t >= t_ok]
        assert len(tracked) >= 5 and all(dist(q, POSE_A) < 1e-5 for q in tracked), \
            max(dist(q, POSE_A) for q in tracked)
        # the leader stalls; the first sample after it claims a time from before the stall
        streaming = False
        await task
        last = now_ts()
        await rig.wait_state("hold", 10.0)
        await asyncio.sleep(0.3)
        send(EVIL, last + 0.001)  # newer than the newest, but ~0.5 s late: stale
        await wait_until(lambda: rig.tel.rejected.get("stale", 0) >= 1, 10.0, "stale counted")
        await asyncio.sleep(0.2)
        assert rig.tel.state == "hold"  # a stale sample does not start aligning
        # positive control: fresh samples align and track again, at the leader's pose
        streaming = True
        task = asyncio.create_task(stream())
        await rig.wait_state("tracking", 20.0)
        await asyncio.sleep(0.2)
    finally:
        streaming = False
        await task
        tx.close()
    assert all(dist(q, EVIL) > 1.0 for _, _, q in sim.history), "an old sample reached the arms"
    assert dist(sim.history[-1][2], POSE_A) < 1e-5
    s = rig.gs.services["teleop"].stats()["leader_rejected"]
    assert s.get("reordered", 0) >= 5 and s.get("stale", 0) >= 1, s


# ------------------------------------------------------------------ aligning that does not converge


async def test_aligning_that_does_not_converge_holds_and_names_the_joint() -> None:
    rig = await make_rig(with_sim=False, teleop={**TOLERANT, "align_timeout_s": 0.5, "align_speed": 2.0})
    stuck = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stuck.bind(("127.0.0.1", 0))
    stop = False

    async def feedback() -> None:  # a follower whose left elbow never moves from 0
        while not stop:
            q = [*flat(POSE_A)]
            q[3] = 0.0
            stuck.sendto(lc.FEEDBACK.pack(1, *([0.0] * 6), *q, *([0.0] * 24)), rig.feedback_addr)
            await asyncio.sleep(0.01)

    fb = asyncio.create_task(feedback())
    try:
        await wait_until(lambda: rig.tel.feedback_fresh(), 10.0, "feedback")
        async with rig.leader(POSE_A):
            # enabled before the relay has the leader's stream, teleop holds "waiting for the
            # leader" first (a loaded machine): the hold this test is about is the aligning one's
            assert (await rig.enable()).ok
            await wait_until(lambda: rig.tel.state == "hold" and "align" in rig.tel.reason, 20.0,
                             "hold after aligning timed out")
            alarm = next(a for a in rig.gs.alarms.listed() if a.id == "teleop.align_timeout")
            assert alarm.active and "left q4" in alarm.text, alarm
            # the leader goes on streaming: no new aligning by itself
            n = rig.tel.counts["aligning_refs"]
            await asyncio.sleep(1.0)
            assert rig.tel.state == "hold" and rig.tel.counts["aligning_refs"] == n
            # the operator retries: aligning again
            assert (await rig.enable()).ok
            await wait_until(lambda: rig.tel.counts["aligning_refs"] > n, 10.0, "aligning again")
    finally:
        stop = True
        await fb
        stuck.close()
        await close_rig(rig)


# ------------------------------------------------------------------ a stalled relay


async def test_a_stalled_relay_raises_relay_stalled(rig: Rig) -> None:
    tel = rig.tel
    pid = tel.relay_pid
    assert pid is not None
    assert not rig.gs.alarms.is_active("teleop.relay_stalled")
    os.kill(pid, signal.SIGSTOP)
    t_stop = time.monotonic()
    try:
        await wait_until(lambda: rig.gs.alarms.is_active("teleop.relay_stalled"), 10.0, "the stall alarm")
        print(f"\nRELIABILITY teleop.relay_stalled {time.monotonic() - t_stop:.3f} s after SIGSTOP "
              f"(relay_stall_s {rig.tel.s.relay_stall_s:g})")
        st = tel.stats()["relay"]
        assert st["alive"] and st["status_age_s"] > 1.0 and st["stalls"] == 1, st
        async with httpx.AsyncClient(base_url=rig.http, timeout=5) as c:
            s = (await c.get("/api/state")).json()
        alarm = next(a for a in s["alarms"] if a["id"] == "teleop.relay_stalled")
        assert alarm["active"] and alarm["severity"] == "critical" and str(pid) in alarm["text"], alarm
    finally:
        os.kill(pid, signal.SIGCONT)
    await wait_until(lambda: not rig.gs.alarms.is_active("teleop.relay_stalled"), 10.0, "the alarm cleared")
    assert tel.relay_pid == pid and tel.relay_alive


# ------------------------------------------------------------------ the command port's settings


async def test_command_http_off_has_no_port() -> None:
    rig = await make_rig(teleop={**TOLERANT, "command_http": "off"})
    try:
        assert rig.tel.stats()["ports"]["command"] is None
        assert "teleop_commands" not in rig.gs.urls
        assert (await rig.gs.bus.request("cmd/teleop", rig_cmd("estop"))).ok  # the API still works
    finally:
        await close_rig(rig)


async def test_command_http_host_port_and_ping() -> None:
    port = free_tcp_port()
    rig = await make_rig(teleop={**TOLERANT, "command_http": f"127.0.0.1:{port}"})
    try:
        assert rig.tel.stats()["ports"]["command"] == port
        assert rig.gs.urls["teleop_commands"] == f"http://127.0.0.1:{port}/api/teleop/command"
        async with httpx.AsyncClient(timeout=5) as c:
            r = await c.post(f"http://127.0.0.1:{port}/api/teleop/command", json={"op": "ping"})
            assert r.status_code == 200 and r.json()["detail"] == "pong", r.text
            assert r.json()["state"] == "disabled"
        assert rig.tel.state == "disabled"  # a ping changes nothing
    finally:
        await close_rig(rig)


def test_the_relay_answers_503_until_mains_token_arrives() -> None:
    """A relay process started by hand, with a token required and none handed over yet."""
    mine, theirs = ch.socketpair()
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sp = f"127.0.0.1:{sink.getsockname()[1]}"
    init = {"settings": settings_to_dict(TeleopSettings()), "leader": "127.0.0.1:0",
            "licas_feedback": "127.0.0.1:0", "licas": sp, "licas_keepalive": sp, "parent": os.getpid(),
            "reason": "", "ports": None, "command": {"host": "127.0.0.1", "port": 0, "token_required": True}}
    proc = spawn_module("groundstation.teleop.relay", ["--fd", str(theirs.fileno())], pass_fds=(theirs.fileno(),))
    theirs.close()
    mine.send(ch.encode_json(INIT, init))  # the init goes on the channel (devices/process.py)
    try:
        mine.settimeout(20)
        info: dict[str, Any] = {}
        while not info:
            msg = mine.recv(ch.MAX_MESSAGE)
            assert msg, "the relay exited"
            if msg[:1] == ch.PORTS:
                info = ch.decode_json(msg)
        url = f"http://127.0.0.1:{info['command']}/api/teleop/command"
        auth = {"Authorization": f"Bearer {TOKEN}"}
        with httpx.Client(timeout=5) as c:
            for op in ("ping", "estop"):
                r = c.post(url, json={"op": op}, headers=auth)
                assert r.status_code == 503 and "token" in r.json()["detail"], r.text
            mine.send(ch.encode_json(ch.CMD, {"op": "auth", "id": 0, "token": TOKEN, "http_port": 1,
                                              "http_loopback": True}))
            deadline = time.monotonic() + 10
            while (r := c.post(url, json={"op": "ping"}, headers=auth)).status_code == 503:
                assert time.monotonic() < deadline
                time.sleep(0.05)
            assert r.status_code == 200, r.text
            assert c.post(url, json={"op": "ping"}).status_code == 401  # and now it wants it
    finally:
        mine.close()  # EOF: the relay exits
        try:
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
        sink.close()


async def test_a_restarted_relay_gets_the_token_again() -> None:
    rig = await make_rig(teleop=TOLERANT, token=TOKEN)
    tel = rig.tel
    try:
        await wait_until(lambda: tel._access_sent is not None, 10.0, "the token to the relay")
        pid = tel.relay_pid
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        await wait_until(lambda: tel.relay_alive and tel.relay_pid != pid, 30.0, "a new relay")
        await wait_until(lambda: tel._access_sent is not None, 10.0, "the token to the new relay")
        url = rig.gs.urls["teleop_commands"]
        async with httpx.AsyncClient(timeout=5) as c:
            r = await c.post(url, json={"op": "estop"})
            assert r.status_code == 401, r.text
            r = await c.post(url, json={"op": "estop"}, headers={"Authorization": f"Bearer {TOKEN}"})
            assert r.status_code == 200 and r.json()["state"] == "estop", r.text
        await rig.wait_state("estop", 10.0)
    finally:
        await close_rig(rig)
