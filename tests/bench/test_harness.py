"""The bench harness's own parts (bench/harness.py): statistics, the reference check, the flood
generator, and the load generator driving the baseline relay as a real process."""

from __future__ import annotations

import math
import socket
import struct

from bench.harness import (
    POSE,
    LoadGen,
    Procs,
    flood_datagrams,
    hist_summary,
    http,
    reference_problem,
    spawn_baseline,
    summary,
    udp_drops,
)
from groundstation.devices.licas.codec import FEEDBACK_SIZE, REFERENCE, REFERENCE_SIZE


def ref(q: list[float], mode: int = 1, play: float = 0.001) -> tuple[float, ...]:
    return REFERENCE.unpack(REFERENCE.pack(mode, play, 0, 0, 0, 0, 0, 0, *q, 5.0))


def test_summary_and_histogram_agree() -> None:
    lat_us = [float(i) for i in range(1, 1001)]
    s = summary([x / 1e6 for x in lat_us])
    h = hist_summary({int(x): 1 for x in lat_us})
    assert s["n"] == h["n"] == 1000
    for k, want in (("p50", 500), ("p99", 990), ("p99.9", 999), ("max", 1000)):
        assert round(s[k]) == want
        assert h[k] == want
    assert math.isnan(summary([])["p99"])


def test_reference_problem_names_what_is_wrong() -> None:
    assert reference_problem(ref(list(POSE))) is None
    assert reference_problem(ref(list(POSE), mode=2)) == "mode"
    assert reference_problem(ref([math.nan, *POSE[1:]])) == "non_finite"
    assert reference_problem(ref(list(POSE), play=0.0)) == "play_time"
    assert reference_problem(ref([0.0, -0.5, 0, 0, 0, 0, 0, 0])) == "limit_q1"  # left q2 min is -20 deg
    assert reference_problem(ref([0, 0, 0, 0, 0, 0.5, 0, 0])) == "limit_q5"  # right q2 max is +20 deg


def test_flood_mixes_random_and_mutated_datagrams() -> None:
    leader = list(flood_datagrams("leader", 2000, seed=3))
    assert len(leader) == 2000
    sizes = {len(d) for d in leader}
    assert REFERENCE_SIZE in sizes and len(sizes) > 50
    valid_size = [d for d in leader[1::2] if len(d) == REFERENCE_SIZE]
    assert any(not math.isfinite(v) for d in valid_size for v in struct.unpack("<16f", d[1:]))
    assert any(len(d) == FEEDBACK_SIZE for d in flood_datagrams("feedback", 200, seed=3))
    mav = list(flood_datagrams("mavlink", 200, seed=3))
    assert sum(d[:1] == b"\xfd" for d in mav[1::2]) > 10  # mutated MAVLink 2 frames keep their magic
    assert list(flood_datagrams("leader", 50, seed=9)) == list(flood_datagrams("leader", 50, seed=9))


def test_udp_drops_reads_the_kernel_counter() -> None:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    assert udp_drops(port) == 0
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for _ in range(500):  # nobody reads: the small buffer overflows
        tx.sendto(b"x" * 1000, ("127.0.0.1", port))
    assert udp_drops(port) > 0
    s.close()
    tx.close()


def test_load_generator_measures_the_baseline_relay() -> None:
    procs = Procs()
    try:
        gen = LoadGen(procs, targets=["baseline"])
        ports = spawn_baseline(procs, "relay", gen.addr("baseline_follower"))
        gen.call("targets", {"baseline": ports["port"]})
        gen.call("rate", 200)
        gen.call("count_from")
        gen.call("window")
        import time

        time.sleep(1.0)
        res = gen.call("end", 0.5)["baseline"]
        assert res["sent"] >= 100
        assert res["dropped"] == 0, res["missing_first"]
        assert len(res["lat"]) == res["sent"]
        assert res["invalid"] == 0
        c = gen.call("counters")["baseline"]
        assert c["matched"] >= res["sent"] and sum(c["hist"].values()) == c["matched"]
        # the commands' baseline: its own HTTP stop and start (bench_commands.py)
        assert http(ports["http"], "POST", "/stop", {}) == (200, {"ok": True})
        gen.call("window")
        time.sleep(0.5)
        stopped = gen.call("end", 0.2)["baseline"]
        assert stopped["sent"] >= 50 and len(stopped["lat"]) == 0, "forwarded after /stop"
        assert http(ports["http"], "POST", "/start", {}) == (200, {"ok": True})
        assert http(ports["http"], "POST", "/nothing", {})[0] == 404
        gen.call("window")
        time.sleep(0.5)
        again = gen.call("end", 0.5)["baseline"]
        assert again["sent"] >= 50 and len(again["lat"]) == again["sent"]
    finally:
        procs.cleanup()
    assert all(p.poll() is not None for _, p in procs.procs)
