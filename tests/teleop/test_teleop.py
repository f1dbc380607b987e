"""The teleop service against the simulated LiCAS and AC1 leader, over real loopback UDP and HTTP."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from groundstation.app import GroundStation
from groundstation.core import config as config
from groundstation.core.messages import OpcodeCommand, TeleopCommand
from groundstation.devices.licas import codec as lc
from groundstation.sim.leader import LeaderSim
from groundstation.sim.licas import Q_MAX, Q_MIN, LicasSim
from groundstation.teleop.relay.relay import FEEDBACK_MARGIN

D = math.pi / 180


class Rig:
    """A ground station with only the teleop service, a LiCAS sim, and helpers."""

    def __init__(self, gs: GroundStation, sim: LicasSim | None) -> None:
        self.gs = gs
        self.sim = sim
        self.tel: Any = gs.services["teleop"]
        self.leader_addr = ("127.0.0.1", self.tel.leader_port)
        self.feedback_addr = ("127.0.0.1", self.tel.feedback_port)
        self.http = f"http://127.0.0.1:{gs.http_port}"
        self.states: list[tuple[float, str]] = []
        gs.bus.listen("teleop/state", lambda _t, m: self.states.append((time.monotonic(), m.state)))

    async def wait_state(self, state: str, timeout_s: float = 5.0) -> float:
        """Wait until the teleop state is `state`; returns the monotonic time it was entered."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.tel.state == state:
                for t, s in reversed(self.states):
                    if s == state:
                        return t
                return time.monotonic()
            await asyncio.sleep(0.002)
        raise AssertionError(f"state {self.tel.state!r} ({self.tel.reason}), wanted {state!r}")

    def leader(self, pose: Any, rate_hz: float = 100.0) -> LeaderSim:
        return LeaderSim(to=self.leader_addr, rate_hz=rate_hz, pattern="fixed", pose=pose)

    async def enable(self, source: str = "api") -> Any:
        return await self.gs.bus.request("cmd/teleop", TeleopCommand("enable", source=source))


async def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what or pred}")
        await asyncio.sleep(0.002)


async def make_rig(with_sim: bool = True, teleop: dict[str, Any] | None = None,
                   token: str | None = None, services: list[str] | None = None) -> Rig:
    sim = None
    if with_sim:
        sim = LicasSim(ref_addr=("127.0.0.1", 0), opcode_addr=("127.0.0.1", 0), feedback_to=None,
                       record=True)
        await sim.start()
        licas, keep = f"127.0.0.1:{sim.ref_port}", f"127.0.0.1:{sim.opcode_port}"
    else:  # a port nobody listens on: bind one, keep it open, never read it
        licas = keep = "127.0.0.1:9"
    cfg = config.load(env={}, overrides={
        "leader": "127.0.0.1:0", "licas_feedback": "127.0.0.1:0", "licas": licas,
        "licas_keepalive": keep, "http": "127.0.0.1:0", "sections": {"teleop": teleop or {}}})
    cfg.token = token
    gs = GroundStation(cfg, services=["groundstation.teleop", *(services or [])])
    await gs.start()
    rig = Rig(gs, sim)
    if sim is not None:
        sim.set_feedback_to(rig.feedback_addr)
    return rig


async def close_rig(rig: Rig) -> None:
    await rig.gs.stop()
    if rig.sim is not None:
        await rig.sim.stop()


# this machine is shared by many: stalls of 100+ ms happen, so tests that are not about the
# watchdog itself give it more room (the watchdog test runs with the 100 ms default)
# (and the relay's watchdog on this test process's loop, which also runs the simulators)
TOLERANT = {"hold_timeout_s": 0.5, "feedback_max_age_s": 1.5, "main_watchdog_s": 2.0}


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await make_rig(teleop=TOLERANT)
    yield r
    await close_rig(r)


POSE_A = ((20 * D, 10 * D, 0.0, 30 * D), (20 * D, -10 * D, 0.0, 30 * D))
POSE_B = ((35 * D, 10 * D, 5 * D, 45 * D), (35 * D, -10 * D, -5 * D, 45 * D))


def flat(pose: Any) -> list[float]:
    return list(pose[0]) + list(pose[1])


def align_ok(hist: list[tuple[float, float, tuple[float, ...]]], speed: float, rate_hz: float = 100.0) -> None:
    """Aligning references: each step within speed x 2 ticks (the task's dt cap) plus, should a
    stall of this shared machine have sent it through hold and a new alignment, the servo's lag
    behind its reference (the new alignment starts from the measured pose): far below the
    6 rad/s x 10 ms a jump would show. And the average joint speed over the whole move within
    `speed` (+10 % for the arrival jitter)."""
    for (_, _, q0), (_, _, q1) in zip(hist, hist[1:], strict=False):
        step = max(abs(a - b) for a, b in zip(q0, q1, strict=True))
        assert step <= speed * 2 / rate_hz + 0.03, step
    dist = max(abs(a - b) for a, b in zip(hist[0][2], hist[-1][2], strict=True))
    assert dist / (hist[-1][0] - hist[0][0] + 1e-3) <= speed * 1.1


# ------------------------------------------------------------------ enable, align, track


async def test_enable_refused_without_feedback() -> None:
    r = await make_rig(with_sim=False)
    try:
        res = await r.enable()
        assert not res.ok and res.status == "refused"
        assert "feedback" in res.detail and "align" in res.detail
        assert r.tel.state == "disabled"
    finally:
        await close_rig(r)


async def test_align_then_track_forwards_one_to_one() -> None:
    # lock_release_s short and the host allow-listed: once the leader sim stops (hold), a new
    # sender on the list takes the lock (without a list only the operator's release frees it)
    rig = await make_rig(teleop={**TOLERANT, "lock_release_s": 0.3, "leader_allow": ["127.0.0.1"]})
    try:
        await _align_then_track(rig)
    finally:
        await close_rig(rig)


async def _align_then_track(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh(), what="feedback")
    async with rig.leader(POSE_A):
        res = await rig.enable()
        assert res.ok, res.detail
        await rig.wait_state("aligning", 1.0)
        t_track = await rig.wait_state("tracking", 5.0)
        # aligning moved the arms from 0 at <= 0.5 rad/s: 30 deg takes >= 1 s
        hist = [h for h in sim.history if h[0] <= t_track]
        assert hist, "aligning sent no references"
        align_ok(hist, 0.5)
        assert max(abs(x) for x in hist[0][2]) < 0.02  # started from the measured pose (rest)
        assert hist[-1][0] - hist[0][0] >= 30 * D / 0.5 * 0.9
    # tracking: every leader packet -> exactly one reference, at the leader's pose
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.bind(("127.0.0.1", 0))
        # the leader sim stopped: hold, the lock is released after lock_release_s, tx takes it
        # and goes through aligning back to tracking
        deadline = time.monotonic() + 30.0
        while rig.tel.state != "tracking" or rig.tel.locked != tx.getsockname():
            assert time.monotonic() < deadline, (rig.tel.state, rig.tel.reason, rig.tel.locked)
            tx.sendto(lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1], timestamp=-1.0), rig.leader_addr)
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.03)
        n0_fwd, n0_sim, k = rig.tel.counts["forwarded"], sim.refs_applied, len(rig.states)
        for i in range(50):
            tx.sendto(lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1], timestamp=float(i)), rig.leader_addr)
            await asyncio.sleep(0.005)
        await wait_until(lambda: sim.refs_applied - n0_sim >= 50, 10.0, "50 references at the sim")
    finally:
        tx.close()
    assert rig.states[k:] == [], "left tracking (a >100 ms stall of this shared machine?)"
    # (the relay's counters reach this process with its next status)
    await wait_until(lambda: rig.tel.counts["forwarded"] - n0_fwd >= 50, 10.0, "the relay's count")
    assert rig.tel.counts["forwarded"] - n0_fwd == 50
    assert sim.refs_applied - n0_sim == 50
    last = sim.history[-1]
    assert last[2] == pytest.approx(flat(POSE_A), abs=1e-6)
    assert 0.004 < last[1] < 0.02  # playTime: the measured leader period
    await wait_until(lambda: bool(max(abs(a - b) for a, b in zip(sim.q, flat(POSE_A), strict=True)) < 0.01),
                     2.0, "the follower at the leader's pose")


async def test_joint_limits_clamped_with_alarm() -> None:
    rig = await make_rig(teleop={**TOLERANT, "align_speed": 4.0})
    try:
        await _limits(rig)
    finally:
        await close_rig(rig)


async def _limits(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    # left q2 -40 deg (limit -20), right q2 +40 deg (mirrored limit +20), left q4 200 deg (150)
    beyond = ((0.0, -40 * D, 0.0, 200 * D), (0.0, 40 * D, 0.0, 0.0))
    async with rig.leader(beyond):
        assert (await rig.enable()).ok
        await wait_until(lambda: rig.gs.alarms.is_active("teleop.joint_limit"), 2.0, "limit alarm")
        await rig.wait_state("tracking", 5.0)
        n = rig.tel.counts["forwarded"]
        await wait_until(lambda: rig.tel.counts["forwarded"] > n + 2)
        ref = rig.gs.bus.latest("teleop/reference")
        assert ref.clamped
    for _, _, q in sim.history:
        for x, lo, hi in zip(q, Q_MIN, Q_MAX, strict=True):
            assert lo - 1e-6 <= x <= hi + 1e-6
    last = sim.history[-1][2]
    assert last[1] == pytest.approx(-20 * D, abs=1e-6)
    assert last[3] == pytest.approx(150 * D, abs=1e-5)
    assert last[5] == pytest.approx(20 * D, abs=1e-6)


async def test_speed_limit_on_a_leader_jump(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    leader = rig.leader(POSE_A)
    async with leader:
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 5.0)
        # (the relay's own clock reading for this reference, q1 left): the listener runs inside
        # the relay's publish, right after the send
        sent: list[tuple[float, float]] = []
        rig.gs.bus.listen("teleop/reference", lambda _t, m: sent.append((rig.tel.last_sent_t, m.q_left[0])))
        leader.pose = ((POSE_A[0][0] + 1.0, *POSE_A[0][1:]), POSE_A[1])  # +1 rad in one sample
        await wait_until(lambda: bool(sent) and sent[-1][1] == pytest.approx(POSE_A[0][0] + 1.0, abs=1e-6),
                         3.0, "the follower reference at the new pose")
    # never the 1 rad jump: each step within 6 rad/s x the time since the previous reference
    for (t0, q0), (t1, q1) in zip(sent, sent[1:], strict=False):
        assert abs(q1 - q0) <= 6.0 * (t1 - t0) + 1e-6, (q1 - q0, t1 - t0)
    assert max(abs(b[1] - a[1]) for a, b in zip(sent, sent[1:], strict=False)) < 0.5
    assert rig.tel.counts["speed_limited"] > 0
    assert sim.history[-1][2][0] == pytest.approx(POSE_A[0][0] + 1.0, abs=1e-6)  # the wire agrees


async def test_leader_to_follower_map() -> None:
    rig = await make_rig(teleop={**TOLERANT, "align_speed": 4.0, "left_sign": [-1, 1, 1, 1],
                                 "left_scale": [1, 1, 1, 0.5], "right_offset": [0, 0, 0.1, 0]})
    try:
        sim = rig.sim
        assert sim is not None
        await wait_until(lambda: rig.tel.feedback_fresh())
        async with rig.leader(POSE_A):
            assert (await rig.enable()).ok
            await rig.wait_state("tracking", 5.0)
            n = rig.tel.counts["forwarded"]
            await wait_until(lambda: rig.tel.counts["forwarded"] > n + 2)
        (l1, l2, l3, l4), (r1, r2, r3, r4) = POSE_A
        await wait_until(lambda: sim.history[-1][2] == pytest.approx(
            [-l1, l2, l3, 0.5 * l4, r1, r2, r3 + 0.1, r4], abs=1e-6), 1.0)
        assert rig.gs.bus.latest("teleop/leader").q_left == pytest.approx(POSE_A[0], abs=1e-6)  # as sent
    finally:
        await close_rig(rig)


# ------------------------------------------------------------------ watchdog, rejoin, estop


async def test_silent_leader_holds_within_the_timeout_and_rejoins_smoothly() -> None:
    # the 100 ms default hold timeout (the relay's own watchdog on this loop given room)
    rig = await make_rig(teleop={"feedback_max_age_s": 1.5, "main_watchdog_s": 2.0})
    try:
        await _hold_and_rejoin(rig)
    finally:
        await close_rig(rig)


async def _hold_and_rejoin(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    leader = rig.leader(POSE_A)
    async with leader:
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 5.0)
        leader.pause()
        t_hold = await rig.wait_state("hold", 5.0)
        delay = t_hold - rig.tel.last_rx
        print(f"\nsilent leader -> hold after {delay * 1000:.1f} ms (timeout 100 ms)")
        # never before the 100 ms timeout; after it, as soon as the relay's loop runs and its
        # state reaches this process (a shared, loaded machine: up to hundreds of ms)
        assert 0.1 <= delay < 0.6, delay
        await asyncio.sleep(0.03)
        n_hold = sim.refs_applied
        await asyncio.sleep(0.2)
        assert sim.refs_applied == n_hold, "references sent while in hold"
        # the leader comes back elsewhere: through aligning, never a jump
        leader.pose = POSE_B
        n0 = len(sim.history)
        leader.resume()
        await rig.wait_state("aligning", 1.0)
        await rig.wait_state("tracking", 5.0)
    rejoin = sim.history[n0:]
    assert len(rejoin) > 10
    align_ok(rejoin, 0.5)
    first = rejoin[0][2]
    assert max(abs(a - b) for a, b in zip(first, flat(POSE_A), strict=True)) < 0.03


async def test_estop_sends_nothing_until_reenabled(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    async with rig.leader(POSE_A):
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 5.0)
        res = await rig.gs.bus.request("cmd/teleop", TeleopCommand("estop"))
        assert res.ok and rig.tel.state == "estop"
        await asyncio.sleep(0.03)  # what was already on the wire lands
        n = sim.refs_applied
        await asyncio.sleep(0.3)  # the leader keeps streaming
        assert sim.refs_applied == n
        assert rig.tel.counts["leader_valid"] > 0
        k = len(rig.states)
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 5.0)
        assert [s for _, s in rig.states[k:]][:2] == ["aligning", "tracking"]  # never straight back
        await wait_until(lambda: sim.refs_applied > n + 5, 1.0, "references again")


async def test_disable(rig: Rig) -> None:
    await wait_until(lambda: rig.tel.feedback_fresh())
    async with rig.leader(POSE_A):
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 5.0)
        assert (await rig.gs.bus.request("cmd/teleop", TeleopCommand("disable"))).ok
        await asyncio.sleep(0.03)
        n = rig.sim.refs_applied  # type: ignore[union-attr]
        await asyncio.sleep(0.2)
        assert rig.sim.refs_applied == n  # type: ignore[union-attr]
        assert rig.tel.state == "disabled"


# ------------------------------------------------------------------ sources


async def test_first_sender_locked_second_ignored_with_alarm(rig: Rig) -> None:
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        pkt = lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1])
        a.sendto(pkt, rig.leader_addr)
        await wait_until(lambda: rig.tel.counts["leader_valid"] == 1)
        for _ in range(5):
            b.sendto(pkt, rig.leader_addr)
        await wait_until(lambda: rig.tel.rejected.get("foreign_source", 0) == 5)
        assert rig.tel.counts["leader_valid"] == 1
        assert rig.tel.locked == a.getsockname()
        assert rig.gs.alarms.is_active("teleop.leader_foreign")
        a.sendto(pkt, rig.leader_addr)
        await wait_until(lambda: rig.tel.counts["leader_valid"] == 2)
    finally:
        a.close()
        b.close()


async def test_allow_list() -> None:
    a, b, c = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3))
    for x in (a, b, c):
        x.bind(("127.0.0.1", 0))
    allow = [f"127.0.0.1:{b.getsockname()[1]}", f"127.0.0.1:{c.getsockname()[1]}"]
    r = await make_rig(teleop={**TOLERANT, "leader_allow": allow})
    try:
        pkt = lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1])
        for _ in range(3):
            a.sendto(pkt, r.leader_addr)  # first, but not allowed
        await wait_until(lambda: r.tel.rejected.get("foreign_source", 0) == 3)
        assert r.tel.locked is None
        b.sendto(pkt, r.leader_addr)
        await wait_until(lambda: r.tel.counts["leader_valid"] == 1)
        assert r.tel.locked == b.getsockname()
        c.sendto(pkt, r.leader_addr)  # allowed too, but b holds the lock: no fighting
        await wait_until(lambda: r.tel.rejected.get("foreign_source", 0) == 4)
        assert r.tel.counts["leader_valid"] == 1
        # a disable hands the lock to nobody: c is still refused
        assert (await r.gs.bus.request("cmd/teleop", TeleopCommand("disable"))).ok
        c.sendto(pkt, r.leader_addr)
        await wait_until(lambda: r.tel.rejected.get("foreign_source", 0) == 5)
        assert r.tel.counts["leader_valid"] == 1 and r.tel.locked == b.getsockname()
        # the operator's release does
        res = await r.gs.bus.request("cmd/teleop", TeleopCommand("release"))
        assert res.ok, res.detail
        await wait_until(lambda: r.tel.locked is None, 5.0, "the lock released")
        c.sendto(pkt, r.leader_addr)
        await wait_until(lambda: r.tel.counts["leader_valid"] == 2)
        assert r.tel.locked == c.getsockname()
    finally:
        for x in (a, b, c):
            x.close()
        await close_rig(r)


def test_bad_teleop_config_is_a_clear_error() -> None:
    for table, word in (({"max_speeed": 1}, "max_speeed"), ({"left_min_deg": [1, 2]}, "left_min_deg"),
                        ({"leader_allow": ["h:x"]}, "leader_allow"), ({"hold_timeout_s": 0}, "hold")):
        cfg = config.load(env={}, overrides={"sections": {"teleop": table}})
        with pytest.raises(config.ConfigError, match=word):
            from groundstation.teleop.service import TeleopSettings

            cfg.section("teleop", TeleopSettings)


# ------------------------------------------------------------------ bad packets


async def test_every_bad_leader_packet_kind_counted_never_forwarded(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    good = lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1])
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        async def stream(n: int) -> None:
            for _ in range(n):
                tx.sendto(good, rig.leader_addr)
                await asyncio.sleep(0.005)
        await stream(3)
        assert (await rig.enable()).ok
        while rig.tel.state != "tracking":
            await stream(5)
        n_sim = sim.refs_applied
        nan = struct.pack("<f", math.nan)
        bad = {
            "size": [b"", good[:64], good + b"\x00", bytes(153)],
            "mode": [bytes([7]) + good[1:], bytes([0]) + good[1:]],
            "unsupported_mode": [bytes([m]) + good[1:] for m in (2, 3, 101, 102, 103)],
            # refLJ[0] and timeStamp: fields mode 1 uses (its TCP fields are ignored, see below)
            "non_finite": [good[:29] + nan + good[33:], good[:61] + struct.pack("<f", math.inf)],
        }
        for kind in bad.values():
            for d in kind:
                tx.sendto(d, rig.leader_addr)
        total = sum(len(v) for v in bad.values())
        await wait_until(lambda: sum(rig.tel.rejected.values()) == total, 2.0)
        assert rig.tel.rejected == {k: len(v) for k, v in bad.items()}
        await asyncio.sleep(0.03)
        assert sim.refs_applied == n_sim
        assert sim.rejected == {}
        assert rig.tel.leader_link.rejected == total
    finally:
        tx.close()
    # shown in /api/state
    async with httpx.AsyncClient() as c:
        snap = (await c.get(rig.http + "/api/state")).json()
    assert snap["teleop_stats"]["leader_rejected"]["unsupported_mode"] == 5
    assert snap["teleop"]["state"] in ("tracking", "hold")
    assert snap["links"]["leader"]["rejected"] == total


def _float32_bytes() -> st.SearchStrategy[bytes]:
    return st.floats(width=32, allow_nan=True, allow_infinity=True).map(lambda f: struct.pack("<f", f))


def _ref_like() -> st.SearchStrategy[bytes]:
    mode = st.sampled_from([0, 1, 1, 1, 2, 3, 101, 102, 103, 4, 255]).map(lambda m: bytes([m]))
    return st.tuples(mode, st.lists(_float32_bytes(), min_size=16, max_size=16)).map(
        lambda t: t[0] + b"".join(t[1]))


DATAGRAMS = st.one_of(st.binary(max_size=200), st.binary(min_size=65, max_size=65), _ref_like(),
                      st.binary(min_size=153, max_size=153))


def expected_leader_reason(d: bytes) -> str | None:
    if len(d) != 65:
        return "size"
    if d[0] not in (1, 2, 3, 101, 102, 103):
        return "mode"
    if d[0] != 1:
        return "unsupported_mode"
    vals = struct.unpack("<16f", d[1:])
    used = (vals[0], *vals[7:16])  # playTime, the 8 joints, timeStamp: mode 1 ignores its TCP fields
    return None if all(math.isfinite(v) for v in used) else "non_finite"


def expected_feedback_reason(d: bytes) -> str | None:
    if len(d) != 153:
        return "size"
    vals = struct.unpack("<38f", d[1:])
    if not all(math.isfinite(v) for v in vals):
        return "non_finite"
    q = struct.unpack("<B38f", d)[lc.FB_Q]  # a pose no A1 can be in is refused too
    if any(x < lo - FEEDBACK_MARGIN or x > hi + FEEDBACK_MARGIN for x, lo, hi in zip(q, Q_MIN, Q_MAX, strict=True)):
        return "out_of_range"
    return None


async def test_random_leader_datagrams(rig: Rig) -> None:
    """Nothing crashes, nothing invalid reaches the follower, every counter is exact."""
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    tel = rig.tel
    expected: dict[str, int] = {}
    valid = [0]
    good = lc.pack_reference(1, 0.01, POSE_A[0], POSE_A[1])
    tx.sendto(good, rig.leader_addr)
    valid[0] += 1
    await wait_until(lambda: tel.counts["leader_valid"] == 1)
    assert (await rig.enable()).ok

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(DATAGRAMS, min_size=1, max_size=25))
    def check(batch: list[bytes]) -> None:
        for d in batch:
            tx.sendto(d, rig.leader_addr)
            why = expected_leader_reason(d)
            if why is None:
                valid[0] += 1
            else:
                expected[why] = expected.get(why, 0) + 1
        # a valid datagram is taken, or dropped for its timeStamp (older than the newest, or
        # late against the leader clock's offset: docs/teleop.md "Stale and reordered samples")
        def taken() -> int:
            r = tel.rejected
            return int(tel.counts["leader_valid"] + r.get("reordered", 0) + r.get("stale", 0))

        def others() -> dict[str, int]:
            return {k: v for k, v in tel.rejected.items() if k not in ("reordered", "stale")}

        deadline = time.monotonic() + 10.0
        while (taken() != valid[0] or others() != expected) and time.monotonic() < deadline:
            time.sleep(0.001)
        assert taken() == valid[0]
        assert others() == expected

    try:
        # hypothesis drives blocking sockets from a worker thread while the loop serves the rig
        await asyncio.to_thread(check)
    finally:
        tx.close()
    await asyncio.sleep(0.05)
    assert sim.rejected == {}, "the follower received an invalid reference"
    for _, play, q in sim.history:
        assert math.isfinite(play) and 0 < play <= 0.2
        for x, lo, hi in zip(q, Q_MIN, Q_MAX, strict=True):
            assert lo - 1e-6 <= x <= hi + 1e-6
    assert all(t.state == "running" for t in rig.gs.supervisor.health())


async def test_random_feedback_datagrams() -> None:
    r = await make_rig(with_sim=False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tel = r.tel
    expected: dict[str, int] = {}
    valid = [0]

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(DATAGRAMS, min_size=1, max_size=25))
    def check(batch: list[bytes]) -> None:
        for d in batch:
            tx.sendto(d, r.feedback_addr)
            why = expected_feedback_reason(d)
            if why is None:
                valid[0] += 1
            else:
                expected[why] = expected.get(why, 0) + 1
        deadline = time.monotonic() + 3.0
        while (tel.counts["feedback"] != valid[0] or tel.feedback_rejected != expected) and \
                time.monotonic() < deadline:
            time.sleep(0.001)
        assert tel.counts["feedback"] == valid[0]
        assert tel.feedback_rejected == expected

    try:
        await asyncio.to_thread(check)
        assert tel.licas_link.rejected == sum(expected.values())
        assert all(t.state == "running" for t in r.gs.supervisor.health())
    finally:
        tx.close()
        await close_rig(r)


# ------------------------------------------------------------------ op-codes, keep-alive, API


async def test_keepalive_is_2hz(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    stamps: list[float] = []
    orig = sim._on_opcode

    def tap(data: bytes, addr: tuple[str, int]) -> None:
        if data == lc.KEEPALIVE_DATAGRAM:
            stamps.append(time.monotonic())
        orig(data, addr)

    sim._transports[1].get_protocol().on_datagram = tap
    await wait_until(lambda: len(stamps) >= 9, 20.0, "9 keep-alives")
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    rate = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    print(f"\nkeep-alive: {rate:.3f} Hz, gaps {[round(g, 3) for g in gaps]}")
    # the schedule is absolute (next_t += 0.5 s): over 4 s a delayed packet shifts the mean
    # rate little, and the median gap stays 0.5 s; no gap reaches LiCAS's own 1.5 s stop
    assert 0.4 < sorted(gaps)[len(gaps) // 2] < 0.6, gaps
    assert 1.7 < rate < 2.3, rate
    assert max(gaps) < 1.5, gaps
    assert sim.status == "running"


async def test_opcodes_and_terminate_needs_confirm(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    async with httpx.AsyncClient(base_url=rig.http) as c:
        r = await c.post("/api/licas/opcode", json={"code": -1})
        assert r.status_code == 409 and "confirm" in r.json()["detail"]
        assert -1 not in sim.opcodes
        r = await c.post("/api/licas/opcode", json={"code": 7})
        assert r.status_code == 200
        await wait_until(lambda: 7 in sim.opcodes)
        assert (await c.post("/api/licas/opcode", json={"code": -2})).status_code == 422
        assert (await c.post("/api/licas/opcode", json={"code": 2**31})).status_code == 422
        assert (await c.post("/api/licas/opcode", json={"code": "1"})).status_code == 422
        stamps: list[float] = []
        orig = sim._on_opcode

        def tap(data: bytes, addr: tuple[str, int]) -> None:
            if data == lc.encode_opcode(-1):
                stamps.append(time.monotonic())
            orig(data, addr)

        sim._transports[1].get_protocol().on_datagram = tap
        t0 = time.monotonic()
        r = await c.post("/api/licas/opcode", json={"code": -1, "confirm": True})
        assert r.status_code == 200 and r.json()["sent"] == 3
    await wait_until(lambda: len(stamps) == 3, 10.0, "3 terminates")
    gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    # 100 ms apart on the relay's clock: spread out (never a burst of 3), and the last one
    # no sooner than 0.2 s after the first less the first one's own delay on this loaded machine
    assert all(0.04 < g < 0.6 for g in gaps), gaps
    assert stamps[2] - stamps[0] > 0.15, stamps
    assert stamps[0] - t0 < 2.0
    assert sim.status == "terminated"
    assert rig.tel.state == "disabled"


async def test_opcode_request_validation(rig: Rig) -> None:
    res = await rig.gs.bus.request("cmd/licas/opcode", OpcodeCommand(-1))
    assert res.status == "refused"
    res = await rig.gs.bus.request("cmd/licas/opcode", OpcodeCommand("x"))  # type: ignore[arg-type]
    assert res.status == "invalid"


async def test_http_routes_and_virtual_leader(rig: Rig) -> None:
    sim = rig.sim
    assert sim is not None
    await wait_until(lambda: rig.tel.feedback_fresh())
    body = {"q_left": [0.2, 0.1, 0.0, 0.3], "q_right": [0.2, -0.1, 0.0, 0.3]}
    async with httpx.AsyncClient(base_url=rig.http) as c:
        # not selected: refused, nothing sent
        r = await c.post("/api/teleop/virtual_leader", json=body)
        assert r.status_code == 409 and "virtual" in r.json()["detail"]
        bad = '{"q_left": [NaN, 0, 0, 0], "q_right": [0, 0, 0, 0]}'
        r = await c.post("/api/teleop/virtual_leader", content=bad,
                         headers={"content-type": "application/json"})
        assert r.status_code == 422
        r = await c.post("/api/teleop/virtual_leader", json={"q_left": [0, 0, 0], "q_right": [0, 0, 0, 0]})
        assert r.status_code == 422
        r = await c.post("/api/teleop/enable", json={"source": "virtual"})
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "hold"  # waiting for the (virtual) leader

        async def panel() -> None:
            while True:
                await c.post("/api/teleop/virtual_leader", json=body)
                await asyncio.sleep(0.02)

        task = asyncio.get_running_loop().create_task(panel())
        try:
            await rig.wait_state("aligning", 2.0)
            await rig.wait_state("tracking", 5.0)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        assert rig.gs.bus.latest("teleop/leader").source == "virtual"
        assert 0.015 < rig.tel.play_time() < 0.5  # the panel's own period, not the network leader's
        for _ in range(3):  # tracking: each sample goes straight through (speed-limited)
            assert (await c.post("/api/teleop/virtual_leader", json=body)).status_code == 200
        await wait_until(lambda: sim.history[-1][2] == pytest.approx(body["q_left"] + body["q_right"],
                                                                      abs=1e-6), 1.0)
        snap = (await c.get("/api/state")).json()
        assert snap["teleop"]["state"] == "tracking"
        assert snap["teleop"]["leader_source"] == "virtual"
        assert snap["teleop_stats"]["virtual"] > 0
        r = await c.post("/api/estop")
        assert r.status_code == 200 and rig.tel.state == "estop"
        r = await c.post("/api/teleop/disable")
        assert r.status_code == 200 and rig.tel.state == "disabled"


async def test_command_routes_need_the_token() -> None:
    r = await make_rig(with_sim=False, token="t" * 20)
    try:
        async with httpx.AsyncClient(base_url=r.http) as c:
            for path, body in (("/api/teleop/enable", None), ("/api/teleop/disable", None),
                               ("/api/estop", None), ("/api/licas/opcode", {"code": 5}),
                               ("/api/teleop/virtual_leader", {"q_left": [0] * 4, "q_right": [0] * 4})):
                resp = await c.post(path, json=body)
                assert resp.status_code == 401, path
            assert r.tel.counts["opcodes"] == 0
            resp = await c.post("/api/estop", headers={"Authorization": "Bearer " + "t" * 20})
            assert resp.status_code == 200
            assert r.tel.state == "estop"
    finally:
        await close_rig(r)
