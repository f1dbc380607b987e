"""The viser 3D view's port attacked (docs/security.md, "viser"): a foreign Host (DNS
rebinding) and a foreign-Origin WebSocket are refused, a client's share-URL request opens no
tunnel, and viewers beyond `[view3d] max_clients` are closed. Each with its positive control:
the view's own page and origin connect. Real viser, real WebSockets, on loopback."""

from __future__ import annotations

import asyncio
import http.client
from collections.abc import AsyncIterator
from typing import Any

import msgspec
import pytest
import viser
import websockets

from groundstation.app import GroundStation
from groundstation.core.config import Config

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture
async def view() -> AsyncIterator[Any]:
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0",
                              sections={"view3d": {"max_clients": 2}}), services=["groundstation.view3d"])
    await gs.start()
    try:
        yield gs.services["view3d"]
    finally:
        await gs.stop()


def get(port: int, host: str) -> int:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", "/", skip_host=True)
        conn.putheader("Host", host)
        conn.endheaders()
        r = conn.getresponse()
        r.read()
        return r.status
    finally:
        conn.close()


async def connect(port: int, origin: str | None) -> Any:
    return await websockets.connect(f"ws://127.0.0.1:{port}/", origin=origin, open_timeout=10,
                                    subprotocols=[websockets.Subprotocol(SUBPROTOCOL)])


async def test_foreign_host_and_origin_are_refused_the_view_itself_connects(view: Any) -> None:
    port = view.port
    assert await asyncio.to_thread(get, port, f"attacker.example:{port}") == 421
    assert await asyncio.to_thread(get, port, f"127.0.0.1:{port}") == 200  # positive control
    with pytest.raises(websockets.InvalidStatus) as exc:
        await connect(port, "http://attacker.example")
    assert exc.value.response.status_code == 403
    ws = await connect(port, f"http://127.0.0.1:{port}")  # the page viser served: its own origin
    try:
        await asyncio.wait_for(ws.recv(), 10)  # the scene starts arriving
    finally:
        await ws.close()
    assert view.guard.refused == {"host": 1, "origin": 1}


async def test_a_share_url_request_opens_no_tunnel(view: Any) -> None:
    ws = await connect(view.port, None)
    try:
        await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
        for _ in range(200):
            if view.guard.refused.get("share"):
                break
            await asyncio.sleep(0.02)
        assert view.guard.refused.get("share") == 1
        await asyncio.sleep(0.5)  # viser's own handler would have started the tunnel by now
        assert view.server._share_tunnel is None
        assert view.server.request_share_url() is None and view.server._share_tunnel is None
        # the connection goes on (positive control: the viewer is still served)
        await asyncio.wait_for(ws.recv(), 10)
    finally:
        await ws.close()


async def test_viewers_beyond_max_clients_are_closed(view: Any) -> None:
    held = [await connect(view.port, None) for _ in range(2)]
    try:
        for ws in held:
            await asyncio.wait_for(ws.recv(), 10)
        extra = await connect(view.port, None)
        with pytest.raises(websockets.ConnectionClosed) as exc:
            while True:
                await asyncio.wait_for(extra.recv(), 10)
        assert exc.value.rcvd is not None and exc.value.rcvd.code == 1013
        assert view.guard.refused.get("clients") == 1
    finally:
        for ws in held:
            await ws.close()
    # positive control: once one left, a new viewer gets in
    for _ in range(100):
        if len(view.server._websock_server._live_connections) < 2:
            break
        await asyncio.sleep(0.05)
    ws = await connect(view.port, None)
    try:
        await asyncio.wait_for(ws.recv(), 10)
    finally:
        await ws.close()


# ------------------------------------------------------------------ through the API's port

TOKEN = "viser-proxy-token-0123456789"


@pytest.fixture
async def proxied() -> AsyncIterator[Any]:
    cfg = Config(http="127.0.0.1:0", viser="127.0.0.1:0")
    cfg.token = TOKEN
    gs = GroundStation(cfg, services=["groundstation.dashboard", "groundstation.view3d"])
    await gs.start()
    try:
        yield gs
    finally:
        await gs.stop()


async def test_the_proxy_needs_the_token_and_then_serves_the_view(proxied: Any) -> None:
    import httpx

    gs = proxied
    base = f"http://127.0.0.1:{gs.http_port}"
    async with httpx.AsyncClient(base_url=base, timeout=10) as c:
        r = await c.get("/viser/")
        assert r.status_code == 401 and r.headers["content-type"] == "application/problem+json"
        r = await c.get("/viser/?token=wrong-token-0123456789")
        assert r.status_code == 401 and "gs_viser" not in r.headers.get("set-cookie", "")
        # positive control: the token in the query (the dashboard's iframe) sets the cookie
        r = await c.get(f"/viser/?token={TOKEN}")
        assert r.status_code == 200 and "<html" in r.text.lower()
        cookie = r.cookies.get("gs_viser")
        assert cookie and TOKEN not in cookie and "HttpOnly" in r.headers["set-cookie"]
        assert "samesite=strict" in r.headers["set-cookie"].lower()
        r = await c.get("/viser/", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200
    url = f"ws://127.0.0.1:{gs.http_port}/viser"
    own = f"http://127.0.0.1:{gs.http_port}"
    sub = [websockets.Subprotocol(SUBPROTOCOL)]
    ws = await websockets.connect(url, origin=own, subprotocols=sub, open_timeout=10)
    with pytest.raises(websockets.ConnectionClosed) as exc:
        await asyncio.wait_for(ws.recv(), 10)
    assert exc.value.rcvd is not None and exc.value.rcvd.code == 4401
    with pytest.raises(websockets.InvalidStatus) as bad:
        await websockets.connect(url, origin="http://attacker.example", subprotocols=sub, open_timeout=10,
                                 additional_headers={"Cookie": f"gs_viser={cookie}"})
    assert bad.value.response.status_code == 403
    # positive control: the cookie lets the view's own socket through to viser, both ways
    ws = await websockets.connect(url, origin=own, subprotocols=sub, open_timeout=10,
                                  additional_headers={"Cookie": f"gs_viser={cookie}"})
    try:
        assert ws.subprotocol == SUBPROTOCOL
        assert isinstance(await asyncio.wait_for(ws.recv(), 10), bytes)  # viser's scene messages
        view = gs.services["view3d"]
        for _ in range(100):
            if view.server._websock_server._live_connections:
                break
            await asyncio.sleep(0.05)
        assert len(view.server._websock_server._live_connections) == 1
        await ws.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))  # relayed, and refused there
        for _ in range(100):
            if view.guard.refused.get("share"):
                break
            await asyncio.sleep(0.05)
        assert view.guard.refused.get("share") == 1
    finally:
        await ws.close()


async def test_with_a_token_viser_off_loopback_is_a_start_up_error() -> None:
    from groundstation.core.config import ConfigError

    cfg = Config(http="127.0.0.1:0", viser="0.0.0.0:0")
    cfg.token = TOKEN
    gs = GroundStation(cfg, services=["groundstation.view3d"])
    with pytest.raises(ConfigError, match="open_without_token"):
        await gs.start()
    await gs.stop()
    # positive control: the operator says so, and it starts
    cfg = Config(http="127.0.0.1:0", viser="0.0.0.0:0", sections={"view3d": {"open_without_token": True}})
    cfg.token = TOKEN
    gs = GroundStation(cfg, services=["groundstation.view3d"])
    await gs.start()
    try:
        assert gs.services["view3d"].loopback_only is False
    finally:
        await gs.stop()
