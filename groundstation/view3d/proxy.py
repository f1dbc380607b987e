"""The 3D view through the API's own port: `GET /viser/...` and `WS /viser`, behind the token.

viser takes no token, so it stays on loopback; a viewer elsewhere (or any viewer when a token is
set) reaches it through the ground station's authenticated port, which already has the Host and
Origin checks, the body limit, TLS and the guess limit (`api.security`). The page viser serves
connects its WebSocket to its own URL without the query (`ws://HOST/viser`), so:

- `GET /viser/{path}` forwards to viser's HTTP server on loopback. With a token configured it
  needs the token: `Authorization: Bearer TOKEN`, or `?token=TOKEN` (what the dashboard's iframe
  uses), which also sets a cookie (`gs_viser`: an HMAC of the token, not the token; `HttpOnly`,
  `SameSite=Strict`, path `/viser`) so the page's own requests and WebSocket are let in;
- `WS /viser` relays messages both ways between the viewer and viser (the `viser-v*`
  subprotocol passed through); without the token it is closed with 4401, like `/ws`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
from typing import TYPE_CHECKING, Any

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import RedirectResponse, Response

from groundstation.api.problems import problem_response

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

COOKIE = "gs_viser"
PREFIX = "/viser"
CLOSE_UNAUTHORIZED = 4401
# what a viser answer may carry back (hop-by-hop and length headers are the server's own)
PASS_HEADERS = ("content-type", "cache-control", "etag", "last-modified", "content-encoding")


def cookie_value(token: str) -> str:
    return hmac.new(token.encode(), b"groundstation viser proxy", hashlib.sha256).hexdigest()


def authorized(token: str | None, headers: Any, query: Any, cookies: Any) -> bool:
    """No token configured, or the bearer header, the `token` query or the cookie matches."""
    if not token:
        return True
    good = token.encode()
    auth = headers.get("authorization") or ""
    offered = [auth[7:].strip()] if auth.startswith("Bearer ") else []
    offered.append(query.get("token") or "")
    if any(c and hmac.compare_digest(c.encode(), good) for c in offered):
        return True
    cookie = cookies.get(COOKIE) or ""
    return bool(cookie) and hmac.compare_digest(cookie.encode(), cookie_value(token).encode())


def make_router(gs: Station, viser_port: int) -> APIRouter:
    """The proxy routes to the viser server on `127.0.0.1:viser_port`."""
    router = APIRouter(tags=["3d view"])
    upstream = f"127.0.0.1:{viser_port}"
    client = httpx.AsyncClient(base_url=f"http://{upstream}", timeout=10.0)

    async def close_client() -> None:
        await client.aclose()

    gs.on_stop(close_client)

    @router.get(PREFIX, include_in_schema=False)
    async def bare(request: Request) -> RedirectResponse:
        q = request.url.query
        return RedirectResponse(f"{PREFIX}/" + (f"?{q}" if q else ""))

    @router.get(PREFIX + "/{path:path}", summary="The 3D view (viser) through this port",
                include_in_schema=False)
    async def http_proxy(path: str, request: Request) -> Response:
        token = gs.config.token
        if not authorized(token, request.headers, request.query_params, request.cookies):
            return problem_response(401, detail="the 3D view needs the token: open /viser/?token=TOKEN "
                                    "or send 'Authorization: Bearer TOKEN'",
                                    headers={"WWW-Authenticate": "Bearer"})
        params = httpx.QueryParams([(k, v) for k, v in request.query_params.multi_items() if k != "token"])
        try:
            # the bytes as viser sent them (its gzip included): passed on, not decoded here
            r = await client.send(client.build_request(
                "GET", f"/{path}", params=params,
                headers={"Accept-Encoding": request.headers.get("accept-encoding", "identity")}), stream=True)
            try:
                body = b"".join([chunk async for chunk in r.aiter_raw()])
            finally:
                await r.aclose()
        except httpx.HTTPError as exc:
            return problem_response(503, detail=f"the 3D view (viser on {upstream}) does not answer: {exc}")
        resp = Response(body, status_code=r.status_code,
                        headers={k: v for k, v in r.headers.items() if k.lower() in PASS_HEADERS})
        resp.headers["Origin-Agent-Cluster"] = "?1"
        if token and request.query_params.get("token"):
            resp.set_cookie(COOKIE, cookie_value(token), httponly=True, samesite="strict", path=PREFIX,
                            secure=request.url.scheme == "https")
        return resp

    @router.websocket(PREFIX)
    async def ws_proxy(ws: WebSocket) -> None:
        offered = [p.strip() for p in (ws.headers.get("sec-websocket-protocol") or "").split(",") if p.strip()]
        sub = next((p for p in offered if p.startswith("viser-v")), None)
        if not authorized(gs.config.token, ws.headers, ws.query_params, ws.cookies):
            await ws.accept(subprotocol=sub)
            await ws.close(code=CLOSE_UNAUTHORIZED, reason="token required")
            return
        try:
            up = await websockets.connect(f"ws://{upstream}/", open_timeout=5, max_size=None, compression=None,
                                          subprotocols=[websockets.Subprotocol(sub)] if sub else None)
        except (OSError, websockets.WebSocketException, TimeoutError) as exc:
            log.info("viser proxy: cannot reach viser on %s: %s", upstream, exc)
            await ws.close(code=1011)
            return
        await ws.accept(subprotocol=up.subprotocol)

        async def down() -> None:  # viser -> the viewer
            async for msg in up:
                if isinstance(msg, bytes):
                    await ws.send_bytes(msg)
                else:
                    await ws.send_text(msg)

        async def upward() -> None:  # the viewer -> viser
            while True:
                m = await ws.receive()
                if m["type"] == "websocket.disconnect":
                    return
                if m.get("bytes") is not None:
                    await up.send(m["bytes"])
                elif m.get("text") is not None:
                    await up.send(m["text"])

        tasks = [asyncio.create_task(down()), asyncio.create_task(upward())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await up.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect, OSError):
                await ws.close()

    return router
