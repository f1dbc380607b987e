"""Floods against a real `groundstation run` (issue 14, docs/reliability.md): bounded in count
and time so the suite stays fast (the bench runs 10x more).

- UDP: 10^5 random and mutated datagrams per port (leader, LiCAS feedback, MAVLink) while
  tracking: no crash, nothing invalid reaches the arms (checked at the follower stub), every
  rejection counted by reason.
- A second leader source at 20 kHz: the lock holds and the real leader is unaffected.
- Load: 1000 HTTP requests/s and 50 WebSocket clients (10 stalled) while tracking at 1 kHz.
(MQTT payload fuzz: tests/e2e/test_mqtt_fuzz.py; the API fuzz: tests/api/test_schemathesis.py.)
"""

from __future__ import annotations

import json
import math
import random
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.devices.licas.codec import FEEDBACK, REFERENCE
from tests import ROOT
from tests.e2e.harness import (
    MAX_SPEED,
    Follower,
    GsProcess,
    Leader,
    Ports,
    all_finite,
    check_reference,
    enable_and_track,
    env,
    wait_until,
)

pytestmark = pytest.mark.slow

N_PER_PORT = 100_000
LEADER_REASONS = {"size", "mode", "unsupported_mode", "non_finite", "reordered", "stale"}  # (the order: its timeStamp)
FEEDBACK_REASONS = {"size", "non_finite", "out_of_range"}  # out_of_range: a pose no A1 can be in


def report(what: str, **vals: Any) -> None:
    print(f"\nRELIABILITY {what}: " + ", ".join(f"{k} {v}" for k, v in vals.items()), flush=True)


class Autopilot:
    """A minimal MAVLink autopilot stub: HEARTBEAT at 1 Hz and ATTITUDE at 50 Hz."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def frame(self, msg: Any) -> bytes:
        return bytes(msg.pack(self.mav))

    def _run(self) -> None:
        n = 0
        while not self._stop.is_set():
            if n % 50 == 0:
                hb = self.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 16,
                                               mavlink.MAV_STATE_ACTIVE)
                self._send(self.frame(hb))
            att = self.mav.attitude_encode(n * 20 & 0xFFFFFFFF, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0)
            self._send(self.frame(att))
            n += 1
            time.sleep(0.02)

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, ("127.0.0.1", self.port))
        except OSError:
            pass

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.sock.close()


def mutate(rng: random.Random, base: bytes) -> bytes:
    """A random datagram, or `base` with a few bytes changed, cut, extended or spliced."""
    k = rng.random()
    if k < 0.25:
        return rng.randbytes(rng.randrange(0, 300))
    if k < 0.4:
        return rng.randbytes(len(base))
    b = bytearray(base)
    if k < 0.8:
        for _ in range(rng.randrange(1, 5)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    if k < 0.9:
        return bytes(b[: rng.randrange(len(b))])
    return bytes(b) + rng.randbytes(rng.randrange(1, 40))


def float_field_mutation(rng: random.Random, base: bytes, first: int, count: int) -> bytes:
    """`base` with one float field set to NaN, inf, a huge or a subnormal value."""
    b = bytearray(base)
    i = first + 4 * rng.randrange(count)
    b[i:i + 4] = struct.pack("<f", rng.choice([math.nan, math.inf, -math.inf, 3e38, -3e38, 1e-42, 50.0, -50.0]))
    return bytes(b)


def flood(sock: socket.socket, addr: tuple[str, int], datagrams: list[bytes]) -> None:
    for d in datagrams:
        try:
            sock.sendto(d, addr)
        except OSError:
            pass  # ENOBUFS on a full loopback queue: the datagram is lost, as on a radio


def speed_ok(refs: list[tuple[float, bytes]]) -> str | None:
    """Between two references the arms are asked to move at most 6 rad/s (arrival times,
    plus 0.1 s of this shared machine's scheduling jitter)."""
    prev: tuple[float, tuple[float, ...]] | None = None
    for t, d in refs:
        if check_reference(d) is not None:
            continue
        q = REFERENCE.unpack(d)[8:16]
        if prev is not None:
            step = max(abs(a - b) for a, b in zip(q, prev[1], strict=True))
            if step > MAX_SPEED * (t - prev[0] + 0.1):
                return f"a step of {step:.3f} rad in {t - prev[0]:.3f} s"
        prev = (t, q)
    return None


@pytest.fixture
def tracking(tmp_path: Path):
    p = Ports()
    fol = Follower(p)
    lead = Leader(p, rate_hz=200)
    ap = Autopilot(p.mav)
    gs = GsProcess(p, tmp_path, vehicle="fld", config="[web]\nmax_clients = 64\nmax_clients_per_origin = 64\n").start()
    try:
        wait_until(lambda: (s := gs.state())["vehicle"]["connected"] and s["links"]["licas"]["up"], 60,
                   "vehicle and feedback")
        enable_and_track(gs)
        yield gs, fol, lead, ap, p
    finally:
        gs.stop()
        ap.close()
        lead.close()
        fol.close()


def test_udp_floods_on_every_port_while_tracking(tracking: Any) -> None:
    gs, fol, lead, ap, p = tracking
    rng = random.Random(14)
    t0 = time.monotonic()
    # the leader port, from the locked leader's own socket (a foreign one is simply ignored)
    base = lead.datagram()
    leader_dg = [float_field_mutation(rng, base, 1, 15) if rng.random() < 0.3 else mutate(rng, base)
                 for _ in range(N_PER_PORT)]
    fb_base = FEEDBACK.pack(1, *([0.0] * 38))
    fb_dg = [float_field_mutation(rng, fb_base, 1, 38) if rng.random() < 0.3 else mutate(rng, fb_base)
             for _ in range(N_PER_PORT)]
    good_att = ap.frame(ap.mav.attitude_encode(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    bad_att = [ap.frame(ap.mav.attitude_encode(1, x, -x, x, 0.0, 0.0, 0.0)) for x in (math.nan, math.inf, 1e30)]
    mav_dg = [rng.choice(bad_att) if rng.random() < 0.1 else mutate(rng, good_att) for _ in range(N_PER_PORT)]
    fb_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s0 = gs.state()
        t_flood = time.monotonic()
        threads = [threading.Thread(target=flood, args=(lead.sock, ("127.0.0.1", p.leader), leader_dg)),
                   threading.Thread(target=flood, args=(fb_sock, ("127.0.0.1", p.fb), fb_dg)),
                   threading.Thread(target=flood, args=(mav_sock, ("127.0.0.1", p.mav), mav_dg))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        t_sent = time.monotonic() - t_flood
        assert gs.alive()
        # after the flood the real leader is tracked again (the flood came from its socket)
        try:
            wait_until(lambda: gs.state()["teleop"]["state"] == "tracking", 30, "tracking after the flood")
        finally:
            bad_refs = [why for _, d in list(fol.refs) if (why := check_reference(d)) is not None]
            print("\nteleop after the flood:", gs.state()["teleop"], "invalid refs:", len(bad_refs), bad_refs[:3])
        t_after = time.monotonic()
        wait_until(lambda: len(fol.refs_since(t_after)) > 100, 30, "the relay forwarding after the flood")
        s = gs.state()
        assert all_finite(s)
        ts = s["teleop_stats"]
        lr, fr = ts["leader_rejected"], ts["feedback_rejected"]
        # (the kernel drops what the station cannot take at full speed: counted are those read)
        assert set(lr) <= LEADER_REASONS and sum(lr.values()) > 1000, lr
        assert set(fr) <= FEEDBACK_REASONS and sum(fr.values()) > 1000, fr
        mstats = s["mavlink"]["stats"]
        assert s["links"]["mavlink"]["rejected"] > s0["links"]["mavlink"]["rejected"], s["links"]["mavlink"]
        # the autopilot's 1 Hz heartbeats shared the MAVLink port's buffer with the flood: the kernel
        # may have dropped them and the link was rightly shown lost; the next heartbeat brings it back
        s = wait_until(lambda: (st := gs.state())["vehicle"]["connected"] and st, 5,
                       "the autopilot's link back after the flood")
        assert len(mstats["by_type"]) < 20, mstats["by_type"]  # bounded, whatever ids the noise carries
        att = s["vehicle"]["attitude"]
        assert att is not None and all(math.isfinite(att[k]) and abs(att[k]) < 10 for k in ("roll", "pitch", "yaw"))
        # nothing invalid reached the arms, before, during or after
        refs = [(t, d) for t, d in list(fol.refs) if t >= t0]
        bad = [why for _, d in refs if (why := check_reference(d)) is not None]
        assert bad == [], bad[:5]
        assert speed_ok(refs) is None, speed_ok(refs)
        report("UDP flood", per_port=N_PER_PORT, seconds_to_send=round(t_sent, 2),
               leader_rejected=lr, feedback_rejected=fr, mavlink_stats=mstats,
               forwarded=ts["forwarded"], clamped=ts["clamped"], speed_limited=ts["speed_limited"],
               refs_at_follower=len(refs))
    finally:
        fb_sock.close()
        mav_sock.close()


def test_second_leader_at_20_khz_the_lock_holds(tracking: Any) -> None:
    gs, fol, lead, ap, p = tracking
    locked = gs.state()["teleop_stats"]["locked"]
    assert locked == f"127.0.0.1:{lead.addr[1]}"
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rogue_dg = REFERENCE.pack(1, 0.001, *([0.0] * 6), 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, 0.0)
    stop = threading.Event()
    sent = [0]

    def run() -> None:  # 20 per millisecond: 20 kHz
        next_t = time.monotonic()
        while not stop.is_set():
            for _ in range(20):
                try:
                    rogue.sendto(rogue_dg, ("127.0.0.1", p.leader))
                    sent[0] += 1
                except OSError:
                    pass
            next_t += 0.001
            d = next_t - time.monotonic()
            if d > 0:
                time.sleep(d)

    th = threading.Thread(target=run, daemon=True)
    try:
        t0 = time.monotonic()
        n_lead = lead.sent
        th.start()
        wait_until(lambda: sent[0] > 40_000 and lead.sent > n_lead + 400, 120, "2 s of rogue flood")
        stop.set()
        th.join(5)
        dt = time.monotonic() - t0
        s = gs.state()
        assert s["teleop"]["state"] == "tracking"
        assert s["teleop_stats"]["locked"] == locked
        assert s["teleop_stats"]["leader_rejected"].get("foreign_source", 0) > 1000
        assert any(a["id"] == "teleop.leader_foreign" for a in s["alarms"])
        # every reference the arms got during the flood is the real leader's pose
        refs = fol.refs_since(t0)
        assert len(refs) > 200
        for d in refs:
            q = REFERENCE.unpack(d)[8:16]
            assert max(abs(a - b) for a, b in zip(q, lead.q, strict=True)) < 1e-4, q
        report("second leader flood", rogue_sent=sent[0], rate_khz=round(sent[0] / dt / 1000, 1),
               rejected_foreign=s["teleop_stats"]["leader_rejected"].get("foreign_source"),
               real_refs_during=len(refs))
    finally:
        stop.set()
        rogue.close()


def test_http_and_websocket_load_while_tracking_at_1_khz(tracking: Any) -> None:
    gs, fol, lead, ap, p = tracking
    lead.close()
    lead1k = Leader(p, rate_hz=1000)  # the 1 kHz stream, from a new socket: disable, release the lock, enable
    gs.post("/api/teleop/disable")
    code, body = gs.post("/api/teleop/leader/release")
    assert code == 200, body
    enable_and_track(gs)
    ws_url = gs.base.replace("http://", "ws://") + "/ws"
    ts0 = gs.state()["teleop_stats"]
    cmd = [sys.executable, "-m", "tests.e2e.load_clients"]
    ws_proc = subprocess.Popen([*cmd, "ws", ws_url, "8", "40", "10"], stdout=subprocess.PIPE, text=True,
                               cwd=ROOT, env=env())
    try:
        wait_until(lambda: len(gs.get("/api/web/clients")[1]["clients"]) >= 50, 60, "50 WebSocket clients")
        http_proc = subprocess.run([*cmd, "http", gs.base, "3", "1000"], capture_output=True, text=True,
                                   cwd=ROOT, env=env(), timeout=120)
        assert http_proc.returncode == 0, http_proc.stderr
        result = json.loads(http_proc.stdout.strip().splitlines()[-1])
        out, _ = ws_proc.communicate(timeout=120)
        ws = json.loads(out.strip().splitlines()[-1])
    finally:
        if ws_proc.poll() is None:
            ws_proc.kill()
    s = gs.state()
    ts1 = s["teleop_stats"]
    lead1k.close()
    # every reference the station accepted in tracking was sent to the arms: forwarded 1:1
    wait_until(lambda: gs.state()["teleop"]["state"] == "hold", 30, "hold after the leader stopped")
    ts2 = gs.state()["teleop_stats"]
    assert ts2["forwarded"] - ts0["forwarded"] > 2000
    assert ts2["send_errors"] == ts0["send_errors"]
    # the last datagrams' way through loopback to the stub's thread: wait until as many arrived as
    # were sent (however long a loaded machine takes), then none more than that
    sent = ts2["forwarded"] + ts2["aligning_refs"]
    try:
        wait_until(lambda: len(fol.refs) >= sent, 15, f"the {sent} references the relay sent")
    finally:
        print("references received", len(fol.refs), "sent", sent)
    assert len(fol.refs) == sent, (len(fol.refs), ts2)
    assert s["teleop"]["state"] == "tracking", s["teleop"]
    assert result["errors"] == [] and set(result["codes"]) == {"200"}, result
    assert ws["errors"] == [], ws  # no fast client was dropped ...
    assert min(ws["frames"]) > 5, ws  # ... and each kept getting frames, the stalled ones notwithstanding
    report("HTTP+WS load", requests=result["requests"], req_per_s=round(result["rate"]),
           codes=result["codes"], ws_frames_min_max=(min(ws["frames"]), max(ws["frames"])),
           leader_valid=ts1["leader_valid"] - ts0["leader_valid"],
           forwarded=ts2["forwarded"] - ts0["forwarded"], holds=ts2["holds"] - ts0["holds"])
