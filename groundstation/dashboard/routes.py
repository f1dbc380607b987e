"""The dashboard's routes: the page and its assets, `WS /ws`, alarm ack, `GET /api/meta`.

`GET /api/meta` gives the page what it would otherwise copy from the server: the link names
and labels in display order, and the LiCAS joint limits per arm (the `[teleop]` table's, as
the relay clips them).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Request, WebSocket
from fastapi.responses import FileResponse, JSONResponse, RedirectResponse
from pydantic import BaseModel, Field

from groundstation.api.common import get_gs, require_token, result_response, token_ok
from groundstation.api.webassets import web_dir
from groundstation.core.messages import AlarmAck
from groundstation.core.state import LINK_LABELS
from groundstation.dashboard.service import Dashboard
from groundstation.teleop.settings import TeleopSettings

WEB_DIR = web_dir()  # the dashboard assets, shipped as package data (`groundstation.web` in a wheel)


class AckBody(BaseModel):
    """`POST /api/alarms/ack`: one alarm id, or "*" for all."""

    id: str = Field(min_length=1, max_length=200)


def _static(name: str) -> FileResponse:
    path = (WEB_DIR / name).resolve()
    # No path may climb out of web/ ("..", symlinks): 404, not a file of the host.
    if not path.is_relative_to(WEB_DIR) or not path.is_file():
        raise HTTPException(status_code=404, detail=f"no such file {name!r}")
    # Origin-Agent-Cluster lets the browser keep the page in its own process, apart from the
    # embedded viser view (same site, other port), whose WebGL start-up can take seconds.
    return FileResponse(path, headers={"Cache-Control": "no-cache", "Origin-Agent-Cluster": "?1"})


def make_router(dash: Dashboard) -> APIRouter:
    """The dashboard's routes: the page, its assets, `WS /ws`, alarm ack, client list.

    Args:
        dash: the Dashboard the WebSocket route feeds from.
    """
    router = APIRouter(tags=["dashboard"])

    @router.get("/", include_in_schema=False)
    async def index() -> FileResponse:
        return _static("index.html")

    @router.get("/index.html", include_in_schema=False)
    async def index_html() -> RedirectResponse:
        return RedirectResponse("/")

    @router.get("/web/{name:path}", include_in_schema=False)
    async def asset(name: str) -> FileResponse:
        return _static(name)

    @router.get("/api/web/auth", summary="Whether a token is required, and whether the one sent is right")
    async def auth(request: Request) -> dict[str, Any]:
        gs = get_gs(request)
        return {"required": bool(gs.config.token),
                "ok": token_ok(gs, request.headers.get("authorization"))}

    @router.get("/api/web/clients", summary="Connected dashboard clients and their frame counters",
                dependencies=[Depends(require_token)])
    async def clients() -> dict[str, Any]:
        return {"rate_hz": dash.cfg.rate_hz, "build_ms": round(dash.build_ms, 3), "seq": dash.seq,
                "clients": dash.clients_info()}

    @router.post("/api/alarms/ack", summary="Acknowledge an alarm by id, or all with \"*\"",
                 dependencies=[Depends(require_token)])
    async def ack(body: AckBody, request: Request) -> JSONResponse:
        result = await get_gs(request).bus.request("cmd/alarm/ack", AlarmAck(body.id), timeout_s=2.0)
        return result_response(result)

    @router.get("/api/meta", summary="What the page shows but does not own: link names, joint limits")
    async def meta(request: Request) -> dict[str, Any]:
        gs = get_gs(request)
        teleop = gs.config.section("teleop", TeleopSettings)
        return {
            "vehicle_id": gs.config.vehicle,
            "links": [{"name": name, "label": label} for name, label in LINK_LABELS.items()],
            "joint_limits_deg": {
                "L": [[lo, hi] for lo, hi in zip(teleop.left_min_deg, teleop.left_max_deg, strict=True)],
                "R": [[lo, hi] for lo, hi in zip(teleop.right_min_deg, teleop.right_max_deg, strict=True)],
            },
        }

    @router.websocket("/ws")
    async def ws(websocket: WebSocket) -> None:
        await dash.serve_ws(websocket)

    return router
