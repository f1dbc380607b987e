"""Access: with a token configured, commands and `WS /ws` need it; the page shell does not."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
import websockets
from websockets.typing import Subprotocol

from groundstation.app import GroundStation
from groundstation.core.config import Config

TOKEN = "s3cret-token-0123456789"


@pytest.fixture
async def gs():
    # On loopback with a token configured the token is enforced exactly as on a LAN address,
    # so the test never binds anything but 127.0.0.1.
    g = GroundStation(Config(http="127.0.0.1:0", token=TOKEN), services=["groundstation.dashboard"])
    await g.start()
    g.alarms.raise_("vsl.fault", "critical", "vsl", "motor stalled")
    yield g
    await g.stop()


def base(g: GroundStation) -> str:
    return f"127.0.0.1:{g.http_port}"


def acked(g: GroundStation) -> bool:
    return any(a.acked for a in g.alarms.listed() if a.id == "vsl.fault")


async def test_http_command_without_token_is_401_and_does_nothing(gs: GroundStation) -> None:
    async with httpx.AsyncClient(base_url=f"http://{base(gs)}") as c:
        none = await c.post("/api/alarms/ack", json={"id": "*"})
        wrong = await c.post("/api/alarms/ack", json={"id": "*"}, headers={"Authorization": "Bearer nope"})
        basic = await c.post("/api/alarms/ack", json={"id": "*"}, headers={"Authorization": f"Basic {TOKEN}"})
        clients = await c.get("/api/web/clients")
        assert not acked(gs)
        right = await c.post("/api/alarms/ack", json={"id": "*"}, headers={"Authorization": f"Bearer {TOKEN}"})
    assert none.status_code == wrong.status_code == basic.status_code == 401
    assert none.headers["www-authenticate"] == "Bearer"
    assert clients.status_code == 401
    assert right.status_code == 200 and acked(gs)


async def test_page_shell_and_auth_probe_are_open(gs: GroundStation) -> None:
    async with httpx.AsyncClient(base_url=f"http://{base(gs)}") as c:
        page = await c.get("/")
        probe = await c.get("/api/web/auth")
        probe_ok = await c.get("/api/web/auth", headers={"Authorization": f"Bearer {TOKEN}"})
    assert page.status_code == 200 and "token" in page.text
    assert probe.json() == {"required": True, "ok": False}
    assert probe_ok.json() == {"required": True, "ok": True}


async def closed_code(url: str, **kw: object) -> int:
    """Connect and return the close code the server ends the socket with (no frames before)."""
    async with websockets.connect(url, **kw) as ws:  # type: ignore[arg-type]
        with pytest.raises(websockets.ConnectionClosed):
            msg = await asyncio.wait_for(ws.recv(), 3.0)
            raise AssertionError(f"got a message without the token: {msg[:80]!r}")
        assert ws.close_code is not None
        return ws.close_code


async def test_websocket_without_or_with_a_wrong_token_is_closed_4401(gs: GroundStation) -> None:
    url = f"ws://{base(gs)}/ws"
    assert await closed_code(url) == 4401
    assert await closed_code(url + "?token=wrong") == 4401
    assert await closed_code(url, subprotocols=[Subprotocol("groundstation.v1"), Subprotocol("bearer.wrong")]) == 4401
    assert await closed_code(url, additional_headers={"Authorization": "Bearer wrong"}) == 4401
    assert gs.services["dashboard"].clients == set()


@pytest.mark.parametrize("how", ["query", "subprotocol", "header"])
async def test_websocket_with_the_token_gets_frames(gs: GroundStation, how: str) -> None:
    url = f"ws://{base(gs)}/ws"
    kw: dict[str, object] = {}
    if how == "query":
        url += f"?token={TOKEN}"
    elif how == "subprotocol":
        kw["subprotocols"] = [Subprotocol("groundstation.v1"), Subprotocol(f"bearer.{TOKEN}")]
    else:
        kw["additional_headers"] = {"Authorization": f"Bearer {TOKEN}"}
    async with websockets.connect(url, **kw) as ws:  # type: ignore[arg-type]
        hello = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
        frame = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
        if how == "subprotocol":
            assert ws.subprotocol == "groundstation.v1"  # never the token back
    assert hello["type"] == "hello" and hello["token_required"] is True
    assert frame["type"] == "frame" and frame["state"]["vehicle_id"] == "uav1"


async def test_no_token_configured_means_open_on_loopback() -> None:
    g = GroundStation(Config(http="127.0.0.1:0"), services=["groundstation.dashboard"])
    await g.start()
    try:
        async with websockets.connect(f"ws://{base(g)}/ws") as ws:
            hello = json.loads(await asyncio.wait_for(ws.recv(), 3.0))
        async with httpx.AsyncClient(base_url=f"http://{base(g)}") as c:
            probe = (await c.get("/api/web/auth")).json()
    finally:
        await g.stop()
    assert hello["token_required"] is False
    assert probe == {"required": False, "ok": True}
