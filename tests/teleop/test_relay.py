"""The relay's own logic in-process (no main, no child process): the stream to main counts
every sample it does not pass on, and a lost main blocks any rejoin until a new enable."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator

import pytest

from groundstation.devices.licas import codec as lc
from groundstation.teleop import channel as ch
from groundstation.teleop.relay.relay import Relay
from groundstation.teleop.settings import TeleopSettings

POSE = (0.1, 0.2, 0.0, 0.3, 0.1, -0.2, 0.0, 0.3)
LEADER = ("127.0.0.1", 5)


MakeRelay = Callable[..., tuple[Relay, socket.socket]]


@pytest.fixture
def make_relay() -> Iterator[MakeRelay]:
    """make_relay(**settings) -> (a relay, main's end of its channel), its LiCAS a bound socket
    nobody reads (the references are not the point here)."""
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(sink.getsockname())
    out.setblocking(False)
    opened = [sink, out]

    def make(**kw: float) -> tuple[Relay, socket.socket]:
        main, relay_end = ch.socketpair()
        relay_end.setblocking(False)
        opened.extend((main, relay_end))
        s = TeleopSettings(**{"feedback_max_age_s": 60.0, "hold_timeout_s": 60.0, **kw})  # type: ignore[arg-type]
        return Relay(s, out, out, relay_end), main

    yield make
    for s in opened:
        s.close()


def tracking(relay: Relay, main: socket.socket) -> None:
    fb = lc.FEEDBACK.pack(1, *([0.0] * 6), *POSE, *([0.0] * 24))
    relay.on_feedback_datagram(fb, ("127.0.0.1", 1))
    relay.on_leader_datagram(lc.pack_reference(1, 0.01, POSE[:4], POSE[4:]), LEADER)
    relay.on_main_message(ch.encode_json(ch.CMD, {"op": "enable", "id": 1}), time.monotonic())
    deadline = time.monotonic() + 10.0
    while relay.state != "tracking":
        assert time.monotonic() < deadline, relay.state
        relay.timers(time.monotonic())
        time.sleep(0.001)


def drain(main: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(main.recv(ch.MAX_MESSAGE))
        except BlockingIOError:
            return out


def test_every_sample_not_passed_to_main_is_counted(make_relay: MakeRelay) -> None:
    relay, main2 = make_relay(bus_rate_hz=100.0)
    tracking(relay, main2)
    drain(main2)
    d0 = dict(relay.dropped)
    n = 2000
    pkt = lc.pack_reference(1, 0.001, POSE[:4], POSE[4:])
    got = {"L": 0, "R": 0}
    for i in range(n):  # far faster than 100 Hz
        relay.on_leader_datagram(pkt, LEADER)
        if i % 100 == 0:
            for m in drain(main2):
                if m[:1] in (ch.LEADER_TAG, ch.REF_TAG):
                    got[m[:1].decode()] += 1
    for m in drain(main2):
        if m[:1] in (ch.LEADER_TAG, ch.REF_TAG):
            got[m[:1].decode()] += 1
    pending = {k: relay._pending[k] is not None for k in ("leader", "reference")}
    for kind, tag in (("leader", "L"), ("reference", "R")):
        dropped = relay.dropped[kind] - d0[kind]
        assert got[tag] + dropped + pending[kind] == n, (kind, got[tag], dropped)
        assert dropped > 0 and got[tag] > 0
    assert relay.counts["forwarded"] >= n  # the arms got every one


def test_a_lost_main_holds_and_only_a_new_enable_resumes(make_relay: MakeRelay) -> None:
    relay, main = make_relay(main_watchdog_s=0.05, heartbeat_hz=100.0)  # a valid table: beats inside the watchdog
    tracking(relay, main)
    relay.main_rx = time.monotonic() - 1.0  # main silent for a second
    relay.timers(time.monotonic())
    assert relay.state == "hold" and "main process" in relay.reason
    assert "teleop.main_stalled" in relay.alarms and relay.counts["main_lost"] == 1
    relay.on_main_message(ch.HEARTBEAT, time.monotonic())  # main is back ...
    pkt = lc.pack_reference(1, 0.01, POSE[:4], POSE[4:])
    n = relay.counts["forwarded"]
    for _ in range(20):  # ... and the leader streams: it stays in hold
        relay.on_leader_datagram(pkt, LEADER)
        relay.timers(time.monotonic())
    assert relay.state == "hold" and relay.counts["forwarded"] == n
    relay.on_main_message(ch.encode_json(ch.CMD, {"op": "enable", "id": 2}), time.monotonic())
    assert relay.state == "aligning"
    assert "teleop.main_stalled" not in relay.alarms


def test_main_gone_holds_and_exits(make_relay: MakeRelay) -> None:
    relay, main = make_relay()
    tracking(relay, main)
    relay.main_gone()
    assert relay.state == "hold" and relay.exit


def test_feedback_no_arm_can_report_is_rejected_and_aligning_starts_inside_the_limits(
        make_relay: MakeRelay) -> None:
    relay, main = make_relay()
    lo, hi = relay._lo, relay._hi
    # a forged or corrupted pose (the flood bench found one): counted, never the follower's pose
    wild = list(POSE)
    wild[1] = 1.4e33
    relay.on_feedback_datagram(lc.FEEDBACK.pack(1, *([0.0] * 6), *wild, *([0.0] * 24)), ("127.0.0.1", 1))
    assert relay.follower_q is None and relay.feedback_rejected == {"out_of_range": 1}
    # a real overshoot just past a limit is kept, and aligning starts from the limit, not past it
    over = list(POSE)
    over[0] = hi[0] + 0.2
    relay.on_feedback_datagram(lc.FEEDBACK.pack(1, *([0.0] * 6), *over, *([0.0] * 24)), ("127.0.0.1", 1))
    assert relay.follower_q is not None and relay.follower_q[0] == pytest.approx(hi[0] + 0.2)
    relay.on_leader_datagram(lc.pack_reference(1, 0.01, POSE[:4], POSE[4:]), LEADER)
    relay.on_main_message(ch.encode_json(ch.CMD, {"op": "enable", "id": 1}), time.monotonic())
    assert relay.state == "aligning"
    assert all(a <= x <= b for x, a, b in zip(relay._align_ref, lo, hi, strict=True))


def _deg_packet(q_deg: tuple[float, ...]) -> bytes:
    return lc.pack_reference(1, 0.01, q_deg[:4], q_deg[4:])


def test_a_leader_in_degrees_is_converted_once_at_the_input(make_relay: MakeRelay) -> None:
    relay, _ = make_relay(leader_unit="deg")
    deg = (45.0, 30.0, -60.0, 0.0, 10.0, -20.0, 90.0, 120.0)
    relay.on_leader_datagram(_deg_packet(deg), LEADER)
    assert relay._target == pytest.approx([math.radians(x) for x in deg])
    assert relay.counts["clamped"] == 0 and "teleop.leader_units" not in relay.alarms


def test_degrees_read_as_radians_raise_an_alarm_not_a_silent_clamp(make_relay: MakeRelay) -> None:
    from groundstation.teleop.relay.relay import UNITS_STEADY

    relay, _ = make_relay()  # leader_unit "rad", the default
    deg = (45.0, 30.0, -60.0, 0.0, 10.0, -20.0, 90.0, 120.0)
    for _ in range(UNITS_STEADY - 1):
        relay.on_leader_datagram(_deg_packet(deg), LEADER)
    assert "teleop.leader_units" not in relay.alarms  # one burst is no proof
    relay.on_leader_datagram(_deg_packet(deg), LEADER)
    assert "teleop.leader_units" in relay.alarms and "degrees" in relay.alarms["teleop.leader_units"][1]
    # and the references it would send stay inside the limits: clamped, never 45 rad
    assert all(a <= x <= b for x, a, b in zip(relay._target, relay._lo, relay._hi, strict=True))


def test_unset_tcp_fields_from_the_authors_client_do_not_stop_teleop(make_relay: MakeRelay) -> None:
    relay, _ = make_relay()
    nan_tcp = bytes.fromhex("01" "0ad7233c" + "0000c07f" * 3 + "0000807f" * 3) + lc.REFERENCE.pack(
        1, 0.01, 0, 0, 0, 0, 0, 0, *POSE, 5.0)[29:]
    relay.on_leader_datagram(nan_tcp, LEADER)
    assert relay.counts["leader_valid"] == 1 and relay.rejected == {}
    assert relay.status().counts["tcp_non_finite"] == 1
    assert relay._target == pytest.approx(list(POSE))


# ------------------------------------------------------------------ issue 21 / 25: sources, stale, aligning


def _leader(relay: Relay, ts: float, addr: tuple[str, int] = LEADER) -> None:
    relay.on_leader_datagram(lc.pack_reference(1, 0.01, POSE[:4], POSE[4:], timestamp=ts), addr)


def test_reordered_leader_samples_are_dropped_and_counted(make_relay: MakeRelay) -> None:
    relay, _main = make_relay()
    tracking(relay, _main)
    _leader(relay, 100.0)
    _leader(relay, 100.01)
    n = relay.counts["forwarded"]
    _leader(relay, 100.005)  # older than the newest: arrived out of order
    assert relay.rejected.get("reordered") == 1
    assert relay.counts["forwarded"] == n
    _leader(relay, 100.01)  # the same timeStamp again (a leader that does not stamp): taken
    _leader(relay, 100.02)
    assert relay.counts["forwarded"] == n + 2
    # a leader whose clock restarted while the arms do not follow: followed, after one drop
    assert relay.command("disable", "test", time.monotonic())[0]
    _leader(relay, 0.5)
    assert relay.rejected["reordered"] == 2
    v = relay.counts["leader_valid"]
    _leader(relay, 0.51)
    assert relay.counts["leader_valid"] == v + 1


def test_stale_leader_samples_are_dropped_and_counted(make_relay: MakeRelay) -> None:
    relay, _main = make_relay(hold_timeout_s=0.1)
    tracking(relay, _main)
    t0 = time.monotonic()
    for _ in range(20):  # a leader stamping its samples with its own clock (offset 1000 s)
        _leader(relay, 1000.0 + time.monotonic() - t0)
        time.sleep(0.002)
    n, last = relay.counts["forwarded"], 1000.0 + time.monotonic() - t0
    time.sleep(0.3)
    _leader(relay, last + 0.002)  # newer than the newest, but 0.3 s late: stale
    assert relay.rejected.get("stale") == 1
    assert relay.counts["forwarded"] == n
    _leader(relay, 1000.0 + time.monotonic() - t0)  # a fresh one
    assert relay.rejected["stale"] == 1 and relay.counts["forwarded"] == n + 1
    # a leader clock that runs slow (200 ppm) is followed: nothing stale over 2 s of samples
    t1, k0 = time.monotonic(), relay.rejected["stale"]
    while time.monotonic() - t1 < 2.0:
        _leader(relay, 2000.0 + (time.monotonic() - t1) * (1 - 2e-4))
        time.sleep(0.002)
    assert relay.rejected["stale"] == k0


def test_aligning_that_does_not_converge_holds_naming_the_joint(make_relay: MakeRelay) -> None:
    relay, _main = make_relay(align_timeout_s=0.2, align_speed=2.0)
    stuck = lc.FEEDBACK.pack(1, *([0.0] * 6), *([0.0] * 8), *([0.0] * 24))  # a follower that never moves
    relay.on_feedback_datagram(stuck, ("127.0.0.1", 1))
    _leader(relay, 0.0)
    assert relay.command("enable", "test", time.monotonic())[0]
    assert relay.state == "aligning"
    deadline = time.monotonic() + 10.0
    while relay.state == "aligning":
        assert time.monotonic() < deadline
        relay.on_feedback_datagram(stuck, ("127.0.0.1", 1))
        relay.timers(time.monotonic())
        time.sleep(0.002)
    assert relay.state == "hold", relay.reason
    text = relay.alarms["teleop.align_timeout"][1]
    assert "left q4" in text and "0.300" in text, text  # q4 is 0.3 rad out, the farthest
    _leader(relay, 0.01)  # the leader goes on: no new aligning by itself
    relay.timers(time.monotonic())
    assert relay.state == "hold"
    assert relay.command("enable", "test", time.monotonic())[0]  # the operator retries
    assert relay.state == "aligning" and "teleop.align_timeout" not in relay.alarms


def test_feedback_only_from_the_licas_host() -> None:
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(("127.0.0.1", 9))
    try:
        s = TeleopSettings(feedback_max_age_s=60.0)
        relay = Relay(s, out, out, None, feedback_from=frozenset({"127.0.0.1"}))
        fb = lc.FEEDBACK.pack(1, *([0.0] * 6), *POSE, *([0.0] * 24))
        relay.on_feedback_datagram(fb, ("127.0.0.2", 24003))
        assert relay.feedback_rejected == {"foreign_source": 1}
        assert relay.follower_q is None and not relay.feedback_fresh()
        assert "teleop.feedback_foreign" in relay.alarms
        relay.on_feedback_datagram(fb, ("127.0.0.1", 24003))
        assert relay.feedback_fresh() and relay.follower_q == pytest.approx(POSE, abs=1e-6)
    finally:
        out.close()


def test_the_lock_survives_disable_and_only_a_release_frees_it(make_relay: MakeRelay) -> None:
    relay, _main = make_relay()
    tracking(relay, _main)
    stranger = ("127.0.0.1", 6)
    now = time.monotonic()
    assert relay.command("release", "test", now)[:2] == (False, "refused")  # not while tracking
    relay.command("disable", "test", now)
    _leader(relay, 0.0, stranger)
    relay.command("enable", "test", now)
    assert relay.locked == LEADER and relay.rejected["foreign_source"] == 1
    relay.command("estop", "test", now)
    assert relay.command("release", "test", now)[0]
    assert relay.locked is None
    _leader(relay, 0.0, stranger)
    assert relay.locked == stranger


def test_the_licas_host_is_where_feedback_may_come_from() -> None:
    from groundstation.teleop.relay.loop import licas_hosts

    assert licas_hosts("127.0.0.1:23000") == {"127.0.0.1"}
    assert "127.0.0.1" in licas_hosts("localhost:23000")
    assert {"127.0.0.1", "::1"} <= licas_hosts("0.0.0.0:23000")
    assert licas_hosts("192.0.2.7:23000") == {"192.0.2.7"}
