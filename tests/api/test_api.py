"""Every HTTP route of a full ground station: auth on every command, and no bad body is a 500."""

from __future__ import annotations

import socket
from collections.abc import AsyncIterator

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from tests.brokers import free_port

TOKEN = "test-token-0123456789abcdef"
GARBAGE = [b"not json", b'{"mode": NaN, "sigma": NaN, "x": Infinity}', b"[]", b"{}", b'{"mode": 5}',
           b'"rigid"', b"\xff\xfe", b'{"sigma": 1e999}']


def free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
async def station() -> AsyncIterator[tuple[GroundStation, str]]:
    config = Config(
        vehicle="apitest", mavlink=f"udpin:127.0.0.1:{free_udp()}", leader=f"127.0.0.1:{free_udp()}",
        licas=f"127.0.0.1:{free_udp()}", licas_feedback=f"127.0.0.1:{free_udp()}",
        licas_keepalive=f"127.0.0.1:{free_udp()}", mqtt=f"embedded://127.0.0.1:{free_port()}",
        http=f"0.0.0.0:{free_port()}", viser=f"127.0.0.1:{free_port()}",
        # the tests below send many wrong tokens on purpose: the guess limit is tests/security's
        sections={"web": {"auth_max_failures": 100_000}},
    )
    config.token = TOKEN
    gs = GroundStation(config)
    await gs.start()
    try:
        yield gs, f"http://127.0.0.1:{gs.http_port}"
    finally:
        await gs.stop()


async def _post_routes(c: httpx.AsyncClient) -> list[str]:
    spec = (await c.get("/openapi.json")).json()
    return sorted(path for path, ops in spec["paths"].items() if "post" in ops)


async def test_every_command_needs_the_token_and_has_no_effect_without_it(station):
    gs, base = station
    commands = gs.bus.subscribe("cmd/*", maxsize=10_000)
    async with httpx.AsyncClient(base_url=base, timeout=10) as c:
        routes = await _post_routes(c)
        assert {"/api/vsl/stiffness", "/api/teleop/enable", "/api/teleop/disable", "/api/estop",
                "/api/vehicle/mode", "/api/vehicle/arm", "/api/vehicle/goto"} <= set(routes)
        for path in routes:
            for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"},
                            {"Authorization": TOKEN}):
                r = await c.post(path, json={"mode": "rigid"}, headers=headers)
                assert r.status_code == 401, (path, headers, r.status_code)
        # with a token set, reading the state needs it too (like WS /ws)
        assert (await c.get("/api/state")).status_code == 401
        assert (await c.get("/api/state", headers={"Authorization": f"Bearer {TOKEN}"})).status_code == 200
    assert commands.drain() == [], "a refused request reached a service"


async def test_no_bad_body_is_a_server_error(station):
    gs, base = station
    # what a stiffness command that got through would be on the bus: the request to the VSL
    # service and its MQTT publish (every GARBAGE body is invalid for /api/vsl/stiffness)
    vsl_commands = gs.bus.subscribe("cmd/vsl", "cmd/mqtt/publish", maxsize=10_000)
    auth = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
    async with httpx.AsyncClient(base_url=base, timeout=10) as c:
        routes = await _post_routes(c)
        for path in routes:
            if path.endswith(("/estop", "/disable", "/record/stop", "/disarm", "/pause", "/play")):
                continue  # bodiless commands: any body is ignored, by design
            for body in GARBAGE:
                r = await c.post(path, content=body, headers=auth)
                assert r.status_code in (200, 202, 409, 422, 503, 504), (path, body, r.status_code, r.text[:200])
        r = await c.post("/api/vsl/stiffness", content=b'{"sigma": NaN}', headers=auth)
        assert r.status_code == 422
        assert vsl_commands.drain() == [], "a bad stiffness body reached the VSL service"
        # and the check can fail: a good body does reach it (refused there: no VSL node)
        r = await c.post("/api/vsl/stiffness", json={"mode": "rigid"}, headers=auth)
        assert r.status_code == 503
    assert [t for t, _ in vsl_commands.drain()] == ["cmd/vsl"]
