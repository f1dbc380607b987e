"""A real RabbitMQ cluster (two nodes, MQTT plugin): the VSL node on one, the ground station on
the other; commands and state cross the cluster, and the fleet view fails over to the node left."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import pytest

from tests.brokers import free_port
from tests.e2e.test_e2e import free_udp_port, get, post, wait_until
from tests.fleet.rabbitmq import Cluster, available

pytestmark = pytest.mark.skipif(available() is not None, reason=available() or "")


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    c = Cluster()
    try:
        c.start()
        yield c
    finally:
        c.stop()


def _spawn(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "groundstation", *args],
                            env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True)


def _stop(*procs: subprocess.Popen[str]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()


def test_stiffness_crosses_the_cluster_and_the_fleet_view_fails_over(cluster: Cluster) -> None:
    a, b = cluster.nodes
    p: dict[str, Any] = {k: free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    http, fleet_http = free_port(), free_port()
    base = f"http://127.0.0.1:{http}"
    gs = _spawn("run", "--vehicle", "rmq", "--mqtt", b.url, "--http", f"127.0.0.1:{http}",
                "--viser", f"127.0.0.1:{free_port()}", "--mavlink", f"udpin:127.0.0.1:{p['mav']}",
                "--leader", f"127.0.0.1:{p['leader']}", "--licas", f"127.0.0.1:{p['licas']}",
                "--licas-feedback", f"127.0.0.1:{p['fb']}", "--licas-keepalive", f"127.0.0.1:{p['ka']}")
    sim = _spawn("sim", "--vehicle", "rmq", "--mqtt", a.url, "--mavlink", f"udpout:127.0.0.1:{p['mav']}",
                 "--leader", f"127.0.0.1:{p['leader']}", "--licas", f"127.0.0.1:{p['licas']}",
                 "--licas-feedback", f"127.0.0.1:{p['fb']}", "--licas-keepalive", f"127.0.0.1:{p['ka']}",
                 "--no-mocap-noise", "--no-mocap-dropouts")
    # the observer's view reads node A first and knows node B
    fleet = _spawn("fleet", "--mqtt", f"{a.url},{b.url}", "--http", f"127.0.0.1:{fleet_http}")
    try:
        wait_until(lambda: get(base + "/api/state")["links"]["vsl"]["up"], 90,
                   "the VSL node (on node A) seen by the ground station (on node B)")
        code, body = post(base + "/api/vsl/stiffness", {"mode": "rigid"})
        assert code == 202, body
        wait_until(lambda: (get(base + "/api/state")["vsl"]["sigma"] or 0) >= 0.95, 40,
                   "the measured sigma crossing the cluster back")
        fbase = f"http://127.0.0.1:{fleet_http}/api/fleet"
        snap = wait_until(lambda: (lambda s: s if "rmq" in s["vehicles"] and s["vehicles"]["rmq"]["online"]
                                   and (s["vehicles"]["rmq"]["sigma"] or 0) >= 0.95 else None)(get(fbase)),
                          30, "the fleet view (node A) showing the mirror the ground station sends to B")
        assert snap["broker"] == a.url
        # node A dies with -9: the fleet view moves to B and still shows the vehicle
        a.kill()
        wait_until(lambda: (lambda s: s if s["broker"] == b.url and s["vehicles"]["rmq"]["online"]
                            else None)(get(fbase)), 60, "the fleet view failing over to node B")
        assert get(fbase)["failovers"] >= 1
    finally:
        _stop(fleet, sim, gs)
