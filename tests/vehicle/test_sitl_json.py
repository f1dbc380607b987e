"""The paper's physics flown by the real ArduCopter: `groundstation sim --autopilot sitl` (SITL with
`--model JSON`, our FullModel behind sim/sitl_backend.py, the VSL node, LiCAS, mocap) and
`groundstation run` as two processes. It takes off from the ground as the example missions do
(`hover_ready` in examples/_metrics.py, run by `groundstation mission run`), holds its
position in POSHOLD while the VSL goes flexible -> rigid -> flexible, and lands; ArduCopter
disarms.

Skips without the SITL binary (see tests/vehicle/test_sitl.py). SITL instance 3, sped up.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests import ROOT
from tests.brokers import free_port
from tests.e2e.test_e2e import free_udp_port, get, wait_until
from tests.support.sitl import BINARY, free_sitl_instance

pytestmark = [pytest.mark.slow, pytest.mark.skipif(BINARY is None, reason="no ArduCopter SITL binary (set GROUNDSTATION_SITL)")]

EXAMPLES = ROOT / "examples"
SPEEDUP = 3  # SITL runs lock-step with our physics: as fast as both get the CPU, up to this
INSTANCE = free_sitl_instance()  # SITL instance: its own ports, held for this test process


@pytest.fixture
def sitl_pair(tmp_path: Any) -> Iterator[dict[str, Any]]:
    p = {k: free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    p["http"], p["viser"], p["mqtt"] = free_port(), free_port(), free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # SITL's heartbeat is 1 Hz of ITS time, which runs as fast as the loaded machine lets the
    # physics answer: wall-clock link and mode timeouts get room for a slow CPU
    cfg = tmp_path / "gs.toml"
    cfg.write_text("[mavlink]\nlink_timeout_s = 20.0\nack_timeout_s = 3.0\nmode_confirm_s = 20.0\n")
    common = ["--leader", f"127.0.0.1:{p['leader']}", "--licas", f"127.0.0.1:{p['licas']}",
              "--licas-feedback", f"127.0.0.1:{p['fb']}", "--licas-keepalive", f"127.0.0.1:{p['ka']}",
              "--vehicle", "sitl"]
    gs = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "run", "--config", str(cfg), "--mavlink", f"udpin:127.0.0.1:{p['mav']}",
         "--mqtt", f"embedded://127.0.0.1:{p['mqtt']}", "--http", f"127.0.0.1:{p['http']}",
         "--viser", f"127.0.0.1:{p['viser']}", *common],
        env=env, stdout=open(tmp_path / "run.log", "w"), stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{p['http']}"
    sim = None
    try:
        wait_until(lambda: get(base + "/api/state"), 30, "the ground station's API")
        sim = subprocess.Popen(
            [sys.executable, "-m", "groundstation", "sim", "--mavlink", f"udpout:127.0.0.1:{p['mav']}",
             "--mqtt", f"mqtt://127.0.0.1:{p['mqtt']}", "--autopilot", "sitl", "--sitl", str(BINARY),
             "--sitl-instance", str(INSTANCE), "--sitl-speedup", str(SPEEDUP), "--leader", "none",
             *common[2:]],
            env=env, stdout=open(tmp_path / "sim.log", "w"), stderr=subprocess.STDOUT)
        yield {"base": base, "gs": gs, "sim": sim}
    finally:
        for proc in (sim, gs):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in (sim, gs):
            if proc is None:
                continue
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()


def post(url: str, body: dict[str, Any], timeout_s: float = 150.0) -> tuple[int, dict[str, Any]]:
    """POST JSON; a takeoff answers only once the altitude is reached."""
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout_s) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def state(base: str) -> dict[str, Any]:
    return get(base + "/api/state")


@pytest.mark.timeout(1500)
def test_takeoff_hover_with_the_vsl_flexible_rigid_flexible_and_land(sitl_pair: dict[str, Any],
                                                                     tmp_path: Path) -> None:
    base = sitl_pair["base"]
    t_start = time.monotonic()

    def linked() -> dict[str, Any] | None:
        s = state(base)
        return s if s["vehicle"]["connected"] and s["links"]["vsl"]["up"] and s["vsl"]["sigma"] is not None \
            else None

    s = wait_until(linked, 60, "SITL's heartbeat and the VSL node")
    assert s["vehicle"]["armed"] is False and abs(s["vehicle"]["position"][2]) < 0.3  # on the ground

    # take off as the example missions do (examples/_metrics.py `hover_ready`, through the
    # client's takeoff: GUIDED, arm, NAV_TAKEOFF), retrying while the EKF is not ready to arm
    mission = tmp_path / "takeoff.py"
    mission.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(EXAMPLES)!r})\n"
        "from _metrics import hover_ready\n\n"
        "async def main(gs):\n"
        "    return {'hover': await hover_ready(gs, 2.0, arm_wait_s=400.0)}\n")
    run = subprocess.run([sys.executable, "-m", "groundstation", "mission", "run", "--url", base, str(mission)],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-2000:]
    assert "phase: take-off to 2 m" in run.stdout
    hover = json.loads(run.stdout[run.stdout.rindex("\n{") + 1:run.stdout.rindex("}") + 1])["hover"]
    assert hover[2] >= 1.7, hover
    s = state(base)
    assert s["vehicle"]["armed"] and s["vehicle"]["mode"] == "LOITER", s["vehicle"]
    print(f"airborne after {time.monotonic() - t_start:.0f} s wall; the mission's refusals: "
          f"{run.stdout.count('take-off refused')}")

    # hover in POSHOLD, the paper's mode (the simulator's transmitter holds the sticks centred);
    # the VSL flexible -> rigid -> flexible
    code, body = post(base + "/api/vehicle/mode", {"mode": "POSHOLD"})
    assert code == 200 and body["mode"] == "POSHOLD", body
    home = state(base)["vehicle"]["position"]
    worst = [0.0, 0.0]

    def hovering_until(pred: Any, what: str) -> dict[str, Any]:
        def check() -> dict[str, Any] | None:
            s = state(base)
            x, y, z = s["vehicle"]["position"]
            worst[0] = max(worst[0], ((x - home[0]) ** 2 + (y - home[1]) ** 2) ** 0.5)
            worst[1] = max(worst[1], abs(z - 2.0))
            assert s["vehicle"]["armed"] and s["vehicle"]["mode"] == "POSHOLD", s["vehicle"]
            return s if pred(s) else None
        return wait_until(check, 300, what)

    for mode, done in (("rigid", lambda s: s["vsl"]["sigma"] >= 0.95),
                       ("flexible", lambda s: s["vsl"]["sigma"] <= 0.05)):
        code, body = post(base + "/api/vsl/stiffness", {"mode": mode})
        assert code == 202, body
        hovering_until(done, f"the VSL {mode}")
    assert worst[0] < 0.6 and worst[1] < 0.5, worst  # held its position through both transitions

    # land; ArduCopter disarms on its own once it detects the touchdown
    code, body = post(base + "/api/vehicle/land", {})
    assert code == 200 and body["mode"] == "LAND", body
    s = wait_until(lambda: (lambda s: s if not s["vehicle"]["armed"] else None)(state(base)), 300,
                   "disarm after landing")
    assert abs(s["vehicle"]["position"][2]) < 0.3
    print(f"SITL JSON flight (x{SPEEDUP}): {time.monotonic() - t_start:.0f} s wall; "
          f"worst horizontal {worst[0]:.2f} m, vertical {worst[1]:.2f} m")
