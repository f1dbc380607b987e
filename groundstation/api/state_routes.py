"""`GET /api/state` (needs the token when one is configured, like `WS /ws`) and `GET /api/health`."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request

from groundstation.api.common import get_gs, require_token
from groundstation.core.state import snapshot

router = APIRouter(tags=["state"])


@router.get("/api/state", summary="One snapshot of everything the ground station knows",
            dependencies=[Depends(require_token)])
async def get_state(request: Request) -> dict[str, Any]:
    return snapshot(get_gs(request))


@router.get("/api/health", summary="Liveness of the ground station's own tasks")
async def get_health(request: Request) -> dict[str, Any]:
    gs = get_gs(request)
    tasks = gs.supervisor.health()
    return {"ok": all(t.state in ("running", "done") for t in tasks),
            "tasks": [{"name": t.name, "state": t.state, "restarts": t.restarts,
                       "last_error": t.last_error} for t in tasks]}
