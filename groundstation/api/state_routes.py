"""`GET /api/state` and `GET /api/health`.

With a token configured, `GET /api/state` needs it, like `WS /ws`, unless the operator opened it to
observers with `[web] public_state = true` (the dashboard's read-only mode).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request

from groundstation.api.common import get_gs, require_token
from groundstation.core.state import snapshot

router = APIRouter(tags=["state"])


async def state_access(request: Request) -> None:
    """`require_token`, unless `[web] public_state` (set by `create_app` on `app.state`)."""
    if not getattr(request.app.state, "public_state", False):
        await require_token(request)


@router.get("/api/state", summary="One snapshot of everything the ground station knows",
            dependencies=[Depends(state_access)])
async def get_state(request: Request) -> dict[str, Any]:
    return snapshot(get_gs(request))


@router.get("/api/health", summary="Liveness of the ground station's own tasks")
async def get_health(request: Request) -> dict[str, Any]:
    gs = get_gs(request)
    tasks = gs.supervisor.health()
    return {"ok": all(t.state in ("running", "done") for t in tasks),
            "tasks": [{"name": t.name, "state": t.state, "restarts": t.restarts,
                       "last_error": t.last_error} for t in tasks]}
