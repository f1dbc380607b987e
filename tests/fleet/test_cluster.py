"""A real RabbitMQ cluster (three nodes, MQTT plugin): the VSL node on one, the ground station on
another; commands and state cross the cluster, and a node killed with -9 in the middle of a
stiffness transition changes nothing the operator relies on."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.brokers import free_port
from tests.e2e.test_e2e import free_udp_port, get, post, wait_until
from tests.fleet.rabbitmq import Cluster, available

pytestmark = [pytest.mark.slow, pytest.mark.skipif(available() is not None, reason=available() or "")]


@pytest.fixture
def cluster() -> Iterator[Cluster]:
    c = Cluster()
    try:
        c.start()
        yield c
    finally:
        c.stop()


LOGS = Path(tempfile.gettempdir()) / "gs-cluster-test"


def _spawn(*args: str) -> subprocess.Popen[str]:
    """A groundstation process; its log in LOGS/<command>.log (read it when a wait times out)."""
    LOGS.mkdir(exist_ok=True)
    out = open(LOGS / f"{args[0]}.log", "w")  # noqa: SIM115 (closed with the process)
    return subprocess.Popen([sys.executable, "-m", "groundstation", *args],
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=out,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _stop(*procs: subprocess.Popen[str]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def test_stiffness_crosses_the_cluster_and_survives_a_node_killed_mid_transition(cluster: Cluster) -> None:
    a, b, c = cluster.nodes
    p: dict[str, Any] = {k: free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    http, fleet_http = free_port(), free_port()
    base = f"http://127.0.0.1:{http}"
    # the ground station on node B, the aircraft (its VSL node) on node A, each knowing both
    gs = _spawn("run", "--vehicle", "rmq", "--mqtt", f"{b.url},{c.url},{a.url}", "--http", f"127.0.0.1:{http}",
                "--viser", f"127.0.0.1:{free_port()}", "--mavlink", f"udpin:127.0.0.1:{p['mav']}",
                "--leader", f"127.0.0.1:{p['leader']}", "--licas", f"127.0.0.1:{p['licas']}",
                "--licas-feedback", f"127.0.0.1:{p['fb']}", "--licas-keepalive", f"127.0.0.1:{p['ka']}")
    sim = _spawn("sim", "--vehicle", "rmq", "--mqtt", f"{a.url},{b.url},{c.url}",
                 "--mavlink", f"udpout:127.0.0.1:{p['mav']}",
                 "--leader", f"127.0.0.1:{p['leader']}", "--licas", f"127.0.0.1:{p['licas']}",
                 "--licas-feedback", f"127.0.0.1:{p['fb']}", "--licas-keepalive", f"127.0.0.1:{p['ka']}",
                 "--no-mocap-noise", "--no-mocap-dropouts")
    # the observer's view reads node A first and knows node B
    fleet = _spawn("fleet", "--mqtt", f"{a.url},{b.url},{c.url}", "--http", f"127.0.0.1:{fleet_http}")
    fbase = f"http://127.0.0.1:{fleet_http}/api/fleet"
    try:
        wait_until(lambda: get(base + "/api/state")["links"]["vsl"]["up"], 90,
                   "the VSL node (on node A) seen by the ground station (on node B)")
        snap = wait_until(lambda: (lambda s: s if "rmq" in s["vehicles"] and s["vehicles"]["rmq"]["online"]
                                   else None)(get(fbase)),
                          30, "the fleet view (node A) showing the mirror the ground station sends to B")
        assert snap["broker"] == a.url
        code, body = post(base + "/api/vsl/stiffness", {"mode": "rigid"})
        assert code == 202, body
        cmd_id = body["id"]
        wait_until(lambda: 0.1 < (get(base + "/api/state")["vsl"]["sigma"] or 0) < 0.8, 30,
                   "the transition under way")
        a.kill()  # -9, mid-transition: the VSL node and the fleet view were on it
        s = wait_until(lambda: (lambda s: s if (s["vsl"]["sigma"] or 0) >= 0.95 else None)(
            get(base + "/api/state")), 60, "the transition completing through node B")
        assert s["vsl"]["last_cmd_id"] == cmd_id  # the accepted command's own outcome
        assert not any(al["id"] == "vsl.timeout" and al["active"] for al in s["alarms"])
        wait_until(lambda: (lambda f: f if f["broker"] == b.url and f["vehicles"]["rmq"]["online"]
                            and (f["vehicles"]["rmq"]["sigma"] or 0) >= 0.95 else None)(get(fbase)),
                   60, "the fleet view failing over to node B")
        assert get(fbase)["failovers"] >= 1
        # no node left: a command is refused at once, never accepted and lost
        b.kill()
        c.kill()
        wait_until(lambda: not get(base + "/api/state")["links"]["mqtt"]["up"], 30, "the broker lost")
        code, body = post(base + "/api/vsl/stiffness", {"mode": "flexible"})
        assert code == 503, body
    finally:
        _stop(fleet, sim, gs)
