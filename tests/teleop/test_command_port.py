"""The relay's own HTTP command port (groundstation/teleop/relay/command_port.py), against a real relay
process with the LiCAS simulator over loopback: e-stop, enable and disable without the main
process; the token and the dashboard's origin; bad HTTP never reaches the arms nor stops the
relay; an e-stop still works while main is stopped (SIGSTOP).
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from tests.teleop.test_teleop import POSE_A, TOLERANT, Rig, close_rig, make_rig, wait_until

TOKEN = "c0mmand-p0rt-t0ken"


def port_of(url: str) -> int:
    return int(url.split("://", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])


@pytest.fixture
async def rig() -> AsyncIterator[Rig]:
    r = await make_rig(teleop=TOLERANT)
    yield r
    await close_rig(r)


@pytest.fixture
async def token_rig() -> AsyncIterator[Rig]:
    r = await make_rig(teleop=TOLERANT, token=TOKEN)
    yield r
    await close_rig(r)


def base(rig: Rig) -> str:
    url = rig.gs.urls["teleop_commands"]
    return url.rsplit("/api/", 1)[0]


async def test_estop_enable_disable_through_the_relays_port(rig: Rig) -> None:
    tel = rig.tel
    b = base(rig)
    assert rig.gs.urls["teleop_commands"] == f"{b}/api/teleop/command"
    assert tel.stats()["ports"]["command"] == port_of(b)
    seen: list[Any] = []  # what the recorder gets: the commands on their request topic
    rig.gs.bus.listen("cmd/teleop", lambda _t, m: seen.append((m.action, m.source)))
    await wait_until(lambda: tel.feedback_fresh(), what="feedback")
    async with rig.leader(POSE_A), httpx.AsyncClient(timeout=5) as c:
        r = await c.post(f"{b}/api/teleop/enable")
        assert r.status_code == 200 and r.json()["via"] == "relay", r.text
        await rig.wait_state("tracking", 10.0)
        sim = rig.sim
        assert sim is not None
        r = await c.post(f"{b}/api/estop")
        assert r.status_code == 200 and r.json()["state"] == "estop", r.text
        # main learns it from the relay's status, and nothing more reaches the arms
        await rig.wait_state("estop", 5.0)
        assert "relay-http" in tel.reason
        await asyncio.sleep(0.2)  # what was already in flight
        n = sim.refs_applied
        await asyncio.sleep(0.3)
        assert sim.refs_applied == n
        # the one-URL form, as the dashboard sends it
        r = await c.post(f"{b}/api/teleop/command", json={"op": "enable"})
        assert r.status_code == 200, r.text
        await rig.wait_state("tracking", 10.0)
        r = await c.post(f"{b}/api/teleop/command", json={"op": "disable"})
        assert r.status_code == 200 and r.json()["state"] == "disabled", r.text
        await rig.wait_state("disabled", 5.0)
        r = await c.get(f"{b}/api/teleop/state")
        assert r.json() == {"ok": True, "state": "disabled", "reason": "disabled (relay-http)", "via": "relay"}
        # a command the relay cannot carry out says so
        r = await c.post(f"{b}/api/teleop/command", json={"op": "enable", "source": "vr-headset"})
        assert r.status_code == 422 and "source" in r.json()["detail"]
    await wait_until(lambda: (tel.stats()["command_port"] or {}).get("commands", 0) >= 4, 5.0,
                     "the command port's counters at main")
    assert seen[:4] == [("enable", "relay-http"), ("estop", "relay-http"), ("enable", "relay-http"),
                        ("disable", "relay-http")], seen


async def test_bad_requests_are_answered_counted_and_never_move_the_arms(rig: Rig) -> None:
    tel = rig.tel
    b = base(rig)
    port = port_of(b)
    await wait_until(lambda: tel.feedback_fresh(), what="feedback")
    async with rig.leader(POSE_A), httpx.AsyncClient(timeout=5) as c:
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 10.0)
        cases: list[tuple[str, str, Any, int]] = [
            ("POST", "/api/teleop/command", b"{not json", 422),
            ("POST", "/api/teleop/command", b"[1, 2]", 422),
            ("POST", "/api/teleop/command", b'{"op": "launch"}', 422),
            ("POST", "/api/teleop/command", b"x" * 5000, 413),
            ("GET", "/api/estop", None, 405),
            ("POST", "/api/vehicle/arm", b"", 404),
        ]
        for method, path, body, code in cases:
            r = await c.request(method, b + path, content=body)
            assert r.status_code == code, (path, r.status_code, r.text)
            assert r.json()["ok"] is False and r.json()["detail"]
        # not HTTP at all, and a connection cut in the middle of a request
        for junk in (b"\x00\xff GARBAGE\r\n\r\n", b"POST /api/estop HTTP/1.1\r\nContent-Length: 99\r\n\r\nab"):
            with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
                s.sendall(junk)
                if junk.startswith(b"\x00"):
                    assert s.recv(4096).startswith(b"HTTP/1.1 400 ")
        # more idle connections than the port keeps: the oldest make room, a command still goes through
        idle = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(40)]
        try:
            await asyncio.sleep(0.2)
            assert tel.state == "tracking"  # none of that stopped the relay or reached the arms
            r = await c.post(f"{b}/api/estop")
            assert r.status_code == 200, r.text
            await rig.wait_state("estop", 5.0)
        finally:
            for s in idle:
                s.close()
    await wait_until(lambda: sum((tel.stats()["command_port"] or {}).get("rejected", {}).values()) >= 8, 5.0,
                     "the rejections counted")
    rej = tel.stats()["command_port"]["rejected"]
    assert {"body", "too_large", "method", "not_found", "bad_http", "evicted"} <= set(rej), rej


async def test_the_token_and_the_dashboards_origin(token_rig: Rig) -> None:
    rig = token_rig
    tel = rig.tel
    b = base(rig)
    url = f"{b}/api/teleop/command"
    await wait_until(lambda: tel._access_sent is not None, 5.0, "main's access message to the relay")
    dashboard = f"http://127.0.0.1:{rig.gs.http_port}"
    async with httpx.AsyncClient(timeout=5) as c:
        r = await c.post(url, json={"op": "estop"})
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        r = await c.post(url, json={"op": "estop"}, headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401
        assert tel.state == "disabled"
        auth = {"Authorization": f"Bearer {TOKEN}"}
        # another web page the operator has open cannot command the arms, even with a token
        r = await c.post(url, json={"op": "estop"}, headers={**auth, "Origin": "http://example.com"})
        assert r.status_code == 403 and "access-control-allow-origin" not in r.headers
        r = await c.post(url, json={"op": "estop"}, headers={**auth, "Origin": "http://127.0.0.1:1"})
        assert r.status_code == 403
        # the dashboard's preflight and command
        r = await c.options(url, headers={"Origin": dashboard, "Access-Control-Request-Method": "POST",
                                          "Access-Control-Request-Headers": "authorization, content-type"})
        assert r.status_code == 204, r.text
        assert r.headers["access-control-allow-origin"] == dashboard
        assert "authorization" in r.headers["access-control-allow-headers"].lower()
        assert int(r.headers["access-control-max-age"]) >= 60
        r = await c.post(url, json={"op": "estop"}, headers={**auth, "Origin": dashboard})
        assert r.status_code == 200 and r.headers["access-control-allow-origin"] == dashboard, r.text
        await rig.wait_state("estop", 5.0)


async def test_estop_while_main_is_stopped(rig: Rig) -> None:
    """The point of the port: main's loop blocked (as if hung or not scheduled), the relay still
    takes the e-stop and answers it."""
    tel = rig.tel
    b = base(rig)
    await wait_until(lambda: tel.feedback_fresh(), what="feedback")
    async with rig.leader(POSE_A):
        assert (await rig.enable()).ok
        await rig.wait_state("tracking", 10.0)
        pid = tel.relay_pid
        sim = rig.sim
        assert sim is not None and pid is not None

        def blocked_loop_estop() -> tuple[int, str]:
            # runs on the loop's thread: main's loop is stuck in here, as if hung
            with httpx.Client(timeout=5) as c:
                r = c.post(f"{b}/api/estop")
            return r.status_code, r.json()["state"]

        code, state = blocked_loop_estop()
        assert (code, state) == (200, "estop")
        # main's loop could not have passed it on: the relay answered on its own
        n = sim.refs_applied
        await asyncio.sleep(0.3)
        # the simulator runs on this loop too: it read what was in flight, then nothing new
        m = sim.refs_applied
        await asyncio.sleep(0.3)
        assert sim.refs_applied == m >= n
        await rig.wait_state("estop", 5.0)


async def test_the_client_uses_the_relays_port_and_falls_back_to_the_api(rig: Rig) -> None:
    from groundstation.client import Refused, connect

    tel = rig.tel
    async with connect(rig.http) as gs:
        assert gs.teleop.relay_url == rig.gs.urls["teleop_commands"]
        r = await gs.teleop.estop()
        assert r["via"] == "relay" and r["state"] == "estop"
        await rig.wait_state("estop", 5.0)
        # the relay's port gone (say, firewalled): the same call through the API
        dead = socket.socket()
        dead.bind(("127.0.0.1", 0))  # bound, never listening: connection refused
        gs.teleop.relay_url = f"http://127.0.0.1:{dead.getsockname()[1]}/api/teleop/command"
        try:
            r = await gs.teleop.disable()
        finally:
            dead.close()
        assert r["ok"] and "via" not in r
        await rig.wait_state("disabled", 5.0)
        # a refusal from the relay raises the client's own error, once
        gs.teleop.learn(await gs.state())
        if rig.sim is not None:
            await rig.sim.stop()  # no feedback: enabling cannot align safely
            rig.sim = None
        await wait_until(lambda: not tel.feedback_fresh(), 5.0, "the feedback to go stale")
        with pytest.raises(Refused, match="relay's command port.*feedback"):
            await gs.teleop.enable()
