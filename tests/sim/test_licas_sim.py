"""The simulated LiCAS control program and AC1 leader, on their own, over real loopback UDP."""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from groundstation.devices.licas import codec as lc
from groundstation.devices.udp import open_receiver
from groundstation.sim.leader import LeaderSim, load_csv, poses_within
from groundstation.sim.licas import KEEPALIVE_TIMEOUT_S, Q_MAX, Q_MIN, LicasSim, forward_kinematics

D = math.pi / 180
L = 0.04 + 0.143 + 0.132


async def wait_until(pred: Callable[[], bool], timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("timed out")
        await asyncio.sleep(0.002)


# ------------------------------------------------------------------ kinematics, CoM


@pytest.mark.parametrize("q,p", [
    ((0, 0, 0, 0), (0, 0, -L)),                                  # hanging straight down
    ((90 * D, 0, 0, 0), (L, 0, 0)),                              # shoulder pitch forward
    ((0, 90 * D, 0, 0), (0, 0.275, -0.04)),                      # shoulder roll towards +y
    ((0, 0, 0, 90 * D), (0.132, 0, -0.183)),                     # elbow forward
    ((0, 0, 90 * D, 90 * D), (0, 0.132, -0.183)),                # upper-arm yaw turns the elbow plane
])
def test_forward_kinematics(q: tuple[float, ...], p: tuple[float, ...]) -> None:
    assert forward_kinematics(q) == pytest.approx(p, abs=1e-9)


def test_com_offset() -> None:
    sim = LicasSim(feedback_to=None)
    assert sim.com_offset() == pytest.approx((0.0, 0.0), abs=1e-12)
    sim.q = np.array([60, 0, 0, 30, 60, 0, 0, 30], dtype=float) * D  # both arms reach forward
    dx, dy = sim.com_offset()
    assert dx > 0.02 and dy == pytest.approx(0.0, abs=1e-12)
    sim.q = np.array([0, 80, 0, 0, 0, 0, 0, 0], dtype=float) * D  # left arm out to the left
    dx, dy = sim.com_offset()
    assert dy > 0.01 and dx == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------ dynamics (stepped)


def test_play_time_interpolation_servo_and_limits() -> None:
    t0 = 1000.0
    sim = LicasSim(feedback_to=None, wn=60.0, clock=lambda: t0)  # a stepped clock
    sim._t = t0
    sim.status = "running"
    sim.last_keepalive = t0 + 100  # no keep-alive watchdog in this stepped test
    ref = lc.pack_reference(1, 1.0, (0.5, 0, 0, 0), (0, -2.0, 0, 3.0))  # right q2, q4 beyond limits
    sim._on_reference(ref, ("127.0.0.1", 1))
    sim.step_to(t0 + 0.5)
    assert 0.2 < sim.q[0] < 0.26  # halfway along a 1 s playTime (minus the servo lag)
    sim.step_to(t0 + 2.0)
    assert sim.q[0] == pytest.approx(0.5, abs=1e-3)
    assert sim.q[5] == pytest.approx(Q_MIN[5], abs=1e-6)  # right q2 clamped to -90 deg
    assert sim.q[7] == pytest.approx(Q_MAX[7], abs=1e-6)  # right q4 clamped to 150 deg
    assert all(abs(x) <= 6.0 + 1e-9 for x in sim.dq)


def test_speed_limit() -> None:
    sim = LicasSim(feedback_to=None, wn=200.0)
    sim._t = 0.0
    sim.status = "running"
    sim.last_keepalive = 1e9
    sim._seg_to = np.array([1.5, 0, 0, 0, 0, 0, 0, 0])  # a step, playTime 0
    top = 0.0
    for k in range(1, 100):
        sim.step_to(k * 0.002)
        top = max(top, float(np.max(np.abs(sim.dq))))
    assert top == pytest.approx(6.0, abs=1e-9)


# ------------------------------------------------------------------ over UDP


async def test_feedback_stream_keepalive_watchdog_and_terminate() -> None:
    got: list[tuple[float, bytes]] = []
    t_fb, _ = await open_receiver(("127.0.0.1", 0), lambda d, a: got.append((time.monotonic(), d)))
    fb_port = t_fb.get_extra_info("sockname")[1]
    sim = LicasSim(ref_addr=("127.0.0.1", 0), opcode_addr=("127.0.0.1", 0),
                   feedback_to=("127.0.0.1", fb_port))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        await sim.start()
        ref_addr, op_addr = ("127.0.0.1", sim.ref_port), ("127.0.0.1", sim.opcode_port)
        await wait_until(lambda: len(got) >= 30)
        rate = (len(got) - 1) / (got[-1][0] - got[0][0])
        assert 85 < rate < 115, rate
        fb = lc.decode_feedback(got[-1][1])
        assert fb.p_left == pytest.approx((0, 0, -L), abs=1e-6)
        # a reference is applied
        tx.sendto(lc.encode_opcode(0), op_addr)
        tx.sendto(lc.pack_reference(1, 0.05, (0.3, 0, 0, 0), (0, 0, 0, 0)), ref_addr)
        await wait_until(lambda: abs(sim.q[0] - 0.3) < 0.01)
        fb = lc.decode_feedback(got[-1][1])
        assert fb.q_left[0] == pytest.approx(sim.q[0], abs=0.02)
        assert fb.p_left == pytest.approx(forward_kinematics(fb.q_left), abs=1e-5)
        # bad references are counted, not applied
        tx.sendto(b"\x01" * 10, ref_addr)
        tx.sendto(lc.pack_reference(2, 0.05, (1, 0, 0, 0), (0, 0, 0, 0)), ref_addr)
        await wait_until(lambda: sum(sim.rejected.values()) == 2)
        assert sim.rejected == {"size": 1, "unsupported_mode": 1}
        # keep-alive missing for 1.5 s: stopped, says so, ignores references
        t_last = time.monotonic()
        tx.sendto(lc.encode_opcode(0), op_addr)
        await wait_until(lambda: sim.status == "stopped", 3.0)
        assert sim.stopped
        # never before LiCAS's 1.5 s (the promise); how much after depends on this machine's load
        assert KEEPALIVE_TIMEOUT_S <= time.monotonic() - t_last < KEEPALIVE_TIMEOUT_S + 1.0
        q_stop = sim.q[0]
        tx.sendto(lc.pack_reference(1, 0.05, (-0.3, 0, 0, 0), (0, 0, 0, 0)), ref_addr)
        await wait_until(lambda: sim.refs_ignored == 1)
        await asyncio.sleep(0.1)
        assert sim.q[0] == pytest.approx(q_stop, abs=1e-3)
        # the keep-alive returns: running again
        tx.sendto(lc.encode_opcode(0), op_addr)
        await wait_until(lambda: sim.status == "running")
        tx.sendto(lc.pack_reference(1, 0.05, (-0.3, 0, 0, 0), (0, 0, 0, 0)), ref_addr)
        await wait_until(lambda: abs(sim.q[0] + 0.3) < 0.01)
        # task op-codes are recorded; terminate stops everything, feedback included
        tx.sendto(lc.encode_opcode(4), op_addr)
        await wait_until(lambda: 4 in sim.opcodes)
        tx.sendto(lc.encode_opcode(-1), op_addr)
        await wait_until(lambda: sim.status == "terminated")
        await asyncio.sleep(0.05)
        n = len(got)
        await asyncio.sleep(0.1)
        assert len(got) == n
    finally:
        tx.close()
        await sim.stop()
        t_fb.close()


# ------------------------------------------------------------------ leader


@pytest.mark.parametrize("pattern", ["cycle", "sines"])
def test_leader_patterns_smooth_and_within_limits(pattern: str) -> None:
    leader = LeaderSim(pattern=pattern)
    prev = None
    top = 0.0
    for k in range(0, 3000):  # 30 s at 100 Hz
        pose = leader.pose_at(k * 0.01)
        assert poses_within(pose, Q_MIN, Q_MAX)
        q = np.array(pose[0] + pose[1])
        if prev is not None:
            top = max(top, float(np.max(np.abs(q - prev))) / 0.01)
        prev = q
    assert 0.05 < top < 1.5  # it moves, slowly (rad/s)


async def test_leader_stream_rate_and_packets() -> None:
    got: list[tuple[float, bytes, tuple[str, int]]] = []
    t, _ = await open_receiver(("127.0.0.1", 0), lambda d, a: got.append((time.monotonic(), d, a)))
    port = t.get_extra_info("sockname")[1]
    leader = LeaderSim(to=("127.0.0.1", port), rate_hz=200, pattern="cycle")
    try:
        await leader.start()
        await wait_until(lambda: len(got) >= 100)
        rate = (len(got) - 1) / (got[-1][0] - got[0][0])
        assert 170 < rate < 230, rate
        ref = lc.decode_reference(got[-1][1], frozenset({1}))
        assert ref.play_time == pytest.approx(1 / 200, rel=1e-6)
        assert got[-1][2][1] == leader.local_port
        leader.pause()
        await asyncio.sleep(0.03)
        n = len(got)
        await asyncio.sleep(0.05)
        assert len(got) == n
    finally:
        await leader.stop()
        t.close()


def test_csv_replay(tmp_path: Path) -> None:
    p = tmp_path / "leader.csv"
    p.write_text("t,qL1,qL2,qL3,qL4,qR1,qR2,qR3,qR4\n0,0,0,0,0,0,0,0,0\n1,1,0,0,0,0,-1,0,0\n2,0,0,0,0,0,0,0,0\n")
    leader = LeaderSim(csv=p)
    ql, qr = leader.pose_at(0.5)
    assert ql[0] == pytest.approx(0.5) and qr[1] == pytest.approx(-0.5)
    assert leader.pose_at(1.5)[0][0] == pytest.approx(0.5)
    assert leader.pose_at(2.25)[0][0] == pytest.approx(0.25)  # looped
    bad = tmp_path / "bad.csv"
    bad.write_text("t,a\n0,1,2\n")
    with pytest.raises(ValueError, match="bad.csv:2"):
        load_csv(bad)
    bad.write_text("0,0,0,0,0,0,0,0,0\n0,0,0,0,0,0,0,0,0\n")
    with pytest.raises(ValueError, match="increase"):
        load_csv(bad)
    bad.write_text("0,0,0,0,0,0,0,0,0\n1,nan,0,0,0,0,0,0,0\n")
    with pytest.raises(ValueError, match="finite"):
        load_csv(bad)
