"""`GET /api/fleet` and the read-only fleet page `/fleet`: no command, no token to look."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.responses import FileResponse

from groundstation.api.webassets import web_dir
from groundstation.fleet.service import FleetService

PAGE = "fleet.html"
ASSETS = ("fleet.js", "style.css")  # the page's script and the dashboard's look


def make_router(svc: FleetService) -> APIRouter:
    router = APIRouter(tags=["fleet"])

    @router.get("/api/fleet", summary="Every vehicle on the broker, keyed by vehicle id")
    async def get_fleet() -> dict[str, Any]:
        snap = svc.fleet.snapshot()
        snap["broker"] = svc.current
        snap["failovers"] = svc.failovers
        return snap

    @router.get("/fleet", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(_asset(PAGE), headers={"Cache-Control": "no-cache"})

    @router.get("/fleet/{name}", include_in_schema=False)
    async def asset(name: str) -> FileResponse:
        if name not in ASSETS:  # only these: the fleet process serves no other file
            raise HTTPException(status_code=404)
        return FileResponse(_asset(name), headers={"Cache-Control": "no-cache"})

    return router


def _asset(name: str) -> str:
    return str(web_dir() / name)
