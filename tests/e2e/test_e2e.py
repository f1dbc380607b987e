"""`groundstation run` + `groundstation sim` as two processes, over real UDP and a real broker,
on ephemeral ports: what a newcomer does with two terminals."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator

import pytest

from tests import TRANSITION_MAX_S, TRANSITION_MIN_S
from tests.brokers import free_port

pytestmark = pytest.mark.slow


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=3) as r:
        return json.loads(r.read())


def post(url: str, body: dict) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def wait_until(fn, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        try:
            last = fn()
            if last:
                return last
        except OSError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}; last: {last!r}")


@pytest.fixture
def pair() -> Iterator[dict]:
    p = {k: free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    p["http"], p["viser"], p["mqtt"] = free_port(), free_port(), free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    gs = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "run",
         "--mavlink", f"udpin:127.0.0.1:{p['mav']}", "--leader", f"127.0.0.1:{p['leader']}",
         "--licas", f"127.0.0.1:{p['licas']}", "--licas-feedback", f"127.0.0.1:{p['fb']}",
         "--licas-keepalive", f"127.0.0.1:{p['ka']}", "--mqtt", f"embedded://127.0.0.1:{p['mqtt']}",
         "--http", f"127.0.0.1:{p['http']}", "--viser", f"127.0.0.1:{p['viser']}", "--vehicle", "e2e"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{p['http']}"
    wait_until(lambda: get(base + "/api/state"), 30, "the ground station's API")
    sim = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "sim", "--vehicle", "e2e",
         "--mavlink", f"udpout:127.0.0.1:{p['mav']}", "--leader", f"127.0.0.1:{p['leader']}",
         "--licas", f"127.0.0.1:{p['licas']}", "--licas-feedback", f"127.0.0.1:{p['fb']}",
         "--licas-keepalive", f"127.0.0.1:{p['ka']}", "--mqtt", f"mqtt://127.0.0.1:{p['mqtt']}",
         "--no-mocap-noise", "--no-mocap-dropouts"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        yield {"base": base, "gs": gs, "sim": sim}
    finally:
        for proc in (sim, gs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (sim, gs):
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_run_and_sim_find_each_other_and_fly(pair):
    base = pair["base"]

    def linked():
        s = get(base + "/api/state")
        ok = (s["vehicle"]["connected"] and s["links"]["vsl"]["up"] and s["links"]["licas"]["up"]
              and s["links"]["leader"]["up"] and s["links"]["mocap"]["up"]
              and s["vsl"]["tip"]["alpha"] is not None
              and s["links"]["mavlink"]["rate_hz"] > 40)  # ATTITUDE 50 Hz + LOCAL_POSITION 20 Hz asked
        return s if ok else None

    s = wait_until(linked, 40, "every link up")
    assert s["vehicle"]["mode"] == "POSHOLD" and s["vehicle"]["armed"] is True
    assert abs(s["vehicle"]["position"][2] - 2.0) < 0.2 and s["vehicle"]["position_source"] == "mocap"
    assert abs(s["vsl"]["tip"]["position"][2] - 1.0) < 0.2  # the 1 m link hangs below the UAV
    assert s["vsl"]["sigma"] is not None and s["vsl"]["sigma"] < 0.05
    assert s["teleop"]["follower"] is not None

    code, body = post(base + "/api/vsl/stiffness", {"mode": "rigid"})
    t0 = time.monotonic()
    assert code == 202 and body["id"]
    s = wait_until(lambda: (lambda s: s if s["vsl"]["sigma_target"] == 1.0 and s["vsl"]["moving"]
                            and s["vsl"]["progress"]["sigma_target"] == 1.0
                            and s["vsl"]["progress"]["eta_s"] is not None else None)(
        get(base + "/api/state")), 5, "the VSL moving to rigid, with an ETA")
    assert 0 < s["vsl"]["progress"]["eta_s"] < 15
    code, body = post(base + "/api/vsl/stiffness", {"sigma": 1.5})
    assert code == 422
    wait_until(lambda: (get(base + "/api/state")["vsl"]["sigma"] or 0) >= 0.95, 15, "sigma 0.95")
    elapsed = time.monotonic() - t0
    # the paper's ~7.8 s (2 kg at the tip), within what the product accepts without vsl.timeout
    assert TRANSITION_MIN_S < elapsed < TRANSITION_MAX_S, elapsed

    code, body = post(base + "/api/vehicle/mode", {"mode": "GUIDED"})
    assert code == 200, body
    wait_until(lambda: get(base + "/api/state")["vehicle"]["mode"] == "GUIDED", 5, "GUIDED in the heartbeat")
    code, body = post(base + "/api/vehicle/mode", {"mode": "WARP"})
    assert code == 422


def test_sigterm_stops_the_ground_station_within_2_s(pair):
    base = pair["base"]
    wait_until(lambda: get(base + "/api/state")["vehicle"]["connected"], 40, "the vehicle")
    gs = pair["gs"]
    t0 = time.monotonic()
    gs.send_signal(signal.SIGTERM)
    gs.wait(10)
    assert time.monotonic() - t0 < 2.0
    assert gs.returncode == 0
