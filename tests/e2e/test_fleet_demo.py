"""`groundstation demo --vehicles 2`: two aircraft, two ground stations, one broker; nothing of
one vehicle ever reaches the other (VSL, MAVLink, LiCAS), and the fleet view shows both."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.test_e2e import get, post, wait_until
from tests.support.ports import free_port_block

pytestmark = pytest.mark.slow


@pytest.fixture
def two(tmp_path: Path) -> Iterator[dict[str, Any]]:
    # vehicle i's ports are the first one's + i x the demo's strides (MAVLink 10, LiCAS and
    # leader 100, HTTP and viser 1): whole blocks, held for this test process
    udp, tcp = free_port_block(110), free_port_block(10)
    ports = {"mav": udp, "leader": udp + 1, "licas": udp + 2, "fb": udp + 3, "ka": udp + 4,
             "http": tcp, "viser": tcp + 4, "mqtt": tcp + 8, "fleet": tcp + 9}
    log = open(tmp_path / "demo.log", "wb")  # noqa: SIM115 - the child owns it
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "demo", "--vehicles", "2",
         "--mavlink", f"udpin:127.0.0.1:{ports['mav']}", "--leader", f"127.0.0.1:{ports['leader']}",
         "--licas", f"127.0.0.1:{ports['licas']}", "--licas-feedback", f"127.0.0.1:{ports['fb']}",
         "--licas-keepalive", f"127.0.0.1:{ports['ka']}", "--mqtt", f"embedded://127.0.0.1:{ports['mqtt']}",
         "--http", f"127.0.0.1:{ports['http']}", "--viser", f"127.0.0.1:{ports['viser']}",
         "--fleet-http", f"127.0.0.1:{ports['fleet']}"],
        env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True)  # its log in a file: an unread pipe would block it once full
    log.close()
    try:
        yield {"proc": proc, "uav1": f"http://127.0.0.1:{ports['http']}",
               "uav2": f"http://127.0.0.1:{ports['http'] + 1}", "fleet": f"http://127.0.0.1:{ports['fleet']}"}
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def test_two_vehicles_never_meet(two: dict[str, Any]) -> None:
    u1, u2 = two["uav1"], two["uav2"]

    def ready(base: str) -> dict[str, Any] | None:
        s = get(base + "/api/state")
        return s if (s["vehicle"]["connected"] and s["links"]["vsl"]["up"] and s["links"]["licas"]["up"]
                     and s["teleop"]["state"] == "tracking") else None

    s1 = wait_until(lambda: ready(u1), 120, "uav1 flying, its VSL and its arms tracking")
    s2 = wait_until(lambda: ready(u2), 120, "uav2 flying, its VSL and its arms tracking")
    assert (s1["vehicle_id"], s2["vehicle_id"]) == ("uav1", "uav2")
    assert (s1["vehicle"]["sysid"], s2["vehicle"]["sysid"]) == (1, 2)  # each its own autopilot
    # VSL: uav2 goes rigid, uav1 stays flexible
    code, body = post(u2 + "/api/vsl/stiffness", {"mode": "rigid"})
    assert code == 202, body
    wait_until(lambda: (get(u2 + "/api/state")["vsl"]["sigma"] or 0) >= 0.95, 40, "uav2 rigid")
    v1 = get(u1 + "/api/state")["vsl"]
    assert v1["sigma"] is not None and v1["sigma"] < 0.05 and v1["sigma_target"] == 0.0
    assert v1["last_cmd_id"] != body["id"]
    # MAVLink: a mode change on uav2 leaves uav1's mode alone
    mode1 = get(u1 + "/api/state")["vehicle"]["mode"]
    code, body = post(u2 + "/api/vehicle/mode", {"mode": "GUIDED"})
    assert code == 200, body
    assert get(u2 + "/api/state")["vehicle"]["mode"] == "GUIDED"
    assert get(u1 + "/api/state")["vehicle"]["mode"] == mode1 != "GUIDED"
    # LiCAS: uav2's arms stop, uav1's keep tracking
    code, body = post(u2 + "/api/estop", {})
    assert code == 200, body
    wait_until(lambda: get(u2 + "/api/state")["teleop"]["state"] == "estop", 10, "uav2 arms stopped")
    assert get(u1 + "/api/state")["teleop"]["state"] == "tracking"
    # the observers' view has both, keyed by id
    fleet = wait_until(lambda: (lambda f: f if {"uav1", "uav2"} <= set(f["vehicles"]) and
                                f["vehicles"]["uav2"]["teleop"]["state"] == "estop" else None)(
        get(two["fleet"] + "/api/fleet")), 20, "the fleet view with both vehicles")
    assert fleet["vehicles"]["uav1"]["teleop"]["state"] == "tracking"
    assert (fleet["vehicles"]["uav2"]["sigma"] or 0) >= 0.95 and (fleet["vehicles"]["uav1"]["sigma"] or 0) < 0.05
