"""Teleop safety paths against a real `groundstation run`, observed only on its ports (the leader
and follower stubs of tests/e2e/harness.py, HTTP): so they hold whether the relay runs inside
the station or in a process of its own.

- the virtual leader falls silent -> hold; the leader falls silent while aligning -> hold;
- feedback lost while aligning -> hold; enable refused with stale feedback;
- `lock_release_s`: a silent locked leader is replaced by another on the allow-list only after it;
- the keep-alive goes on through an e-stop (long past LiCAS's own 1.5 s stop), references do not;
- joint limits: all 16 bounds, and the 6 rad/s limit on every joint.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from groundstation.devices.licas.codec import REFERENCE
from tests.e2e.harness import (
    HI,
    LO,
    MAX_SPEED,
    Follower,
    GsProcess,
    Leader,
    Ports,
    check_reference,
    enable_and_track,
    wait_until,
)

pytestmark = pytest.mark.slow  # every test starts `groundstation run`

# generous timeouts: this machine is shared; the default 0.1 s hold would fire on its stalls
CONFIG = """
[teleop]
hold_timeout_s = 0.3
virtual_hold_timeout_s = 0.5
feedback_max_age_s = 0.5
align_speed = 0.5
lock_release_s = 2.0
leader_allow = ["127.0.0.1"]
"""


class Rig:
    def __init__(self, tmp: Path) -> None:
        self.p = Ports()
        self.fol = Follower(self.p)
        self.lead = Leader(self.p, rate_hz=200)
        self.gs = GsProcess(self.p, tmp, vehicle="tel", config=CONFIG).start()
        wait_until(lambda: (s := self.gs.state())["links"]["licas"]["up"] and s["links"]["leader"]["up"], 30,
                   "leader and feedback links")

    def teleop(self) -> dict[str, Any]:
        return self.gs.state()["teleop"]  # type: ignore[no-any-return]

    def stats(self) -> dict[str, Any]:
        return self.gs.state()["teleop_stats"]  # type: ignore[no-any-return]

    def wait_state(self, state: str, timeout_s: float = 30.0) -> dict[str, Any]:
        return wait_until(lambda: (t := self.teleop())["state"] == state and t, timeout_s,  # type: ignore[no-any-return]
                          f"teleop {state}")

    def close(self) -> None:
        self.gs.stop()
        self.lead.close()
        self.fol.close()


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


FAR = [1.2, 1.2, 1.2, 1.2, 1.2, -1.2, 1.2, 1.2]  # 1.2 rad from the follower's zeros: 2.4 s to align


def test_virtual_leader_falls_silent_then_hold(rig: Rig) -> None:
    rig.lead.sending = False
    code, res = rig.gs.post("/api/teleop/enable", {"source": "virtual"})
    assert code == 200, res

    def sample() -> bool:
        code, res = rig.gs.post("/api/teleop/virtual_leader", {"q_left": [0.0] * 4, "q_right": [0.0] * 4})
        assert code == 200, res
        return rig.teleop()["state"] == "tracking"

    wait_until(sample, 30, "tracking the virtual leader", period_s=0.05)
    t = rig.wait_state("hold")  # the dashboard stopped sending
    assert "silent" in t["reason"], t


def test_leader_falls_silent_while_aligning_then_hold(rig: Rig) -> None:
    rig.lead.q = list(FAR)
    code, res = rig.gs.post("/api/teleop/enable")
    assert code == 200 and res["state"] == "aligning", res
    rig.lead.sending = False
    t = rig.wait_state("hold")
    assert "silent" in t["reason"], t
    t_hold = time.monotonic()
    n = rig.stats()["aligning_refs"]
    wait_until(lambda: not rig.gs.state()["links"]["leader"]["up"], 30, "the leader link shown down")
    assert rig.stats()["aligning_refs"] == n  # the alignment stopped with the hold
    # nothing reaches the follower after the hold (its receive thread, on this loaded machine,
    # may stamp a reference sent before the hold up to a few hundred ms late)
    assert len(rig.fol.refs_since(t_hold + 0.5)) == 0
    q = REFERENCE.unpack(rig.fol.refs[-1][1])[8:16]
    assert max(abs(a) for a in q) < 1.19  # it stopped part-way, never jumped to the leader


def test_feedback_lost_while_aligning_then_hold(rig: Rig) -> None:
    rig.lead.q = list(FAR)
    code, res = rig.gs.post("/api/teleop/enable")
    assert code == 200 and res["state"] == "aligning", res
    rig.fol.feedback = False
    t = rig.wait_state("hold")
    assert "feedback" in t["reason"], t


def test_enable_refused_with_stale_feedback(rig: Rig) -> None:
    rig.fol.feedback = False
    wait_until(lambda: (rig.stats()["feedback_age_s"] or 0) > 0.5, 30, "the feedback older than 0.5 s")
    code, res = rig.gs.post("/api/teleop/enable")
    assert code == 409 and res["outcome"] == "refused" and "feedback" in res["detail"], res
    assert rig.teleop()["state"] == "disabled"
    rig.fol.feedback = True  # and with feedback back it is accepted
    wait_until(lambda: (rig.stats()["feedback_age_s"] or 1) < 0.5, 30, "fresh feedback")
    enable_and_track(rig.gs)


def test_lock_release_after_lock_release_s(rig: Rig) -> None:
    a = f"127.0.0.1:{rig.lead.addr[1]}"
    wait_until(lambda: rig.stats()["locked"] == a, 30, "the first leader locked")
    rig.lead.sending = False
    other = Leader(rig.p, rate_hz=200, q=[0.05] * 8)
    try:
        b = f"127.0.0.1:{other.addr[1]}"
        wait_until(lambda: rig.stats()["leader_rejected"].get("foreign_source", 0) > 20, 30,
                   "the second leader ignored")
        t_first = time.monotonic()
        assert rig.stats()["locked"] == a  # within lock_release_s (2 s) of the first one's silence
        wait_until(lambda: rig.stats()["locked"] == b, 30, "the lock released to the second leader")
        print(f"\nRELIABILITY teleop lock_release_s 2.0: released {time.monotonic() - t_first:.2f} s after "
              "the second leader was first refused")
        enable_and_track(rig.gs)
        t0 = time.monotonic()
        wait_until(lambda: len(rig.fol.refs_since(t0)) > 20, 30, "the second leader tracked")
        q = REFERENCE.unpack(rig.fol.refs_since(t0)[-1])[8:16]
        assert all(abs(x - 0.05) < 1e-4 for x in q), q
    finally:
        other.close()


def test_keepalive_goes_on_through_estop_and_references_stop(rig: Rig) -> None:
    enable_and_track(rig.gs)
    code, res = rig.gs.post("/api/estop")
    assert code == 200, res
    t_estop = time.monotonic()
    # LiCAS stops by itself 1.5 s after its last keep-alive: the station must keep it alive
    # (the arms hold still under control) well past that
    wait_until(lambda: any(t > t_estop + 2.0 and c == 0 for t, c in list(rig.fol.opcodes)), 30,
               "keep-alives 2 s after the e-stop")
    gaps = [t for t, c in rig.fol.opcodes if c == 0 and t > t_estop - 0.5]
    assert max(b - a for a, b in zip(gaps, gaps[1:], strict=False)) < 1.5, gaps
    assert rig.fol.refs_since(t_estop + 0.5) == []  # (the receive thread may stamp late, not 0.5 s)
    assert rig.teleop()["state"] == "estop"


def test_joint_limits_all_16_bounds_and_6_rad_s_per_joint(rig: Rig) -> None:
    enable_and_track(rig.gs)
    for name, bound, beyond in (("max", HI, 0.5), ("min", LO, -0.5)):
        t0 = time.monotonic()
        rig.lead.q = [b + beyond for b in bound]  # every joint 0.5 rad past its limit
        wait_until(lambda b=bound, t=t0: (r := rig.fol.refs_since(t))
                   and all(abs(x - y) < 1e-5 for x, y in zip(REFERENCE.unpack(r[-1])[8:16], b, strict=True)),
                   30, f"every joint at its {name} bound")
        refs = [(t, d) for t, d in list(rig.fol.refs) if t >= t0]
        assert all(check_reference(d) is None for _, d in refs)  # never past a bound
        qs = [(t, REFERENCE.unpack(d)[8:16]) for t, d in refs]
        for j in range(8):
            start = qs[0][1][j]
            travel = abs(bound[j] - start)
            # 6 rad/s on this joint: reaching the bound takes at least travel / 6 on the relay's
            # clock; the follower's arrival stamps may shift the first one by up to 0.2 s on this
            # loaded machine, so the joints travelling 2 rad or more (>= 0.33 s) are timed
            reach = next(t for t, q in qs if abs(q[j] - bound[j]) < 1e-5)
            if travel >= 2.0:
                assert reach - qs[0][0] >= travel / MAX_SPEED - 0.2, (name, j, travel, reach - qs[0][0])
            for (ta, qa), (tb, qb) in zip(qs, qs[1:], strict=False):
                assert abs(qb[j] - qa[j]) <= MAX_SPEED * (tb - ta + 0.1), (name, j, qa[j], qb[j], tb - ta)
        s = rig.gs.state()
        assert any(a["id"] == "teleop.joint_limit" and a["active"] for a in s["alarms"])
        assert s["teleop_stats"]["speed_limited"] > 0
    assert math.isclose(HI[1], math.radians(90)) and math.isclose(LO[5], math.radians(-90))


def test_alignment_never_starts_outside_the_joint_limits(rig: Rig) -> None:
    """Feedback that is finite but beyond the A1's joints (a corrupt packet, a misconfigured
    arm): aligning from it must not send the arms there."""
    import socket
    import threading

    from groundstation.devices.licas.codec import FEEDBACK
    from groundstation.sim.licas import Q_MAX

    enable_and_track(rig.gs)
    rig.lead.sending = False
    rig.wait_state("hold")
    rig.fol.feedback = False
    stop = threading.Event()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def corrupt_feedback() -> None:
        while not stop.is_set():
            # 0.3 rad past every joint's limit: an overshoot an arm can report (further out than
            # FEEDBACK_MARGIN, the relay refuses the packet: tests/teleop/test_relay.py)
            sock.sendto(FEEDBACK.pack(7, *([0.0] * 6 + [hi + 0.3 for hi in Q_MAX] + [0.0] * 24)),
                        ("127.0.0.1", rig.p.fb))
            time.sleep(0.01)

    th = threading.Thread(target=corrupt_feedback, daemon=True)
    th.start()
    try:
        t0 = time.monotonic()
        rig.lead.sending = True
        rig.wait_state("aligning")
        wait_until(lambda: len(rig.fol.refs_since(t0)) > 50, 30, "aligning references")
        bad = [why for d in rig.fol.refs_since(t0) if (why := check_reference(d)) is not None]
        assert bad == [], bad[:3]
    finally:
        stop.set()
        th.join(2)
        sock.close()


# ------------------------------------------------------------------ the relay's promises (branch `relay`)


def test_feedback_lost_while_tracking_then_hold_and_rejoin_through_aligning(rig: Rig) -> None:
    enable_and_track(rig.gs)
    rig.fol.feedback = False
    t = rig.wait_state("hold", timeout_s=10)
    assert "feedback" in t["reason"], t
    assert any(a["id"].startswith("teleop") and a["active"] for a in rig.gs.state()["alarms"])
    n_align = rig.stats()["aligning_refs"]
    rig.fol.feedback = True
    rig.wait_state("tracking")
    assert rig.stats()["aligning_refs"] > n_align  # back through aligning, never straight to tracking


def test_ground_station_killed_9_the_arms_get_nothing_and_licas_stops_itself(rig: Rig) -> None:
    """Kill -9 of `groundstation run` alone (not its process group): whatever runs the relay
    must stop forwarding and stop the keep-alive, so LiCAS stops itself after its 1.5 s. (It
    holds today, the relay dying with the station; it must hold with a relay process too.)"""
    import psutil

    enable_and_track(rig.gs)
    children = psutil.Process(rig.gs.pid).children(recursive=True)
    rig.gs.kill9()
    t_kill = time.monotonic()
    try:
        # the leader streams on; watch the follower's ports for 3 s
        wait_until(lambda: time.monotonic() > t_kill + 3.0, 10, "3 s after the kill", period_s=0.1)
        late_refs = rig.fol.refs_since(t_kill + 0.5)
        late_keepalives = [t for t, c in list(rig.fol.opcodes) if c == 0 and t > t_kill + 1.0]
        assert late_refs == [], f"{len(late_refs)} references after the kill"
        assert late_keepalives == [], "the keep-alive went on: LiCAS would never stop by itself"
    finally:
        for c in children:  # an orphaned relay process, by its pid
            try:
                c.kill()
            except psutil.NoSuchProcess:
                pass
