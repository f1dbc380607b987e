"""Replay routes: `GET /api/replay`, `POST /api/replay/pause|play|seek|speed`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from groundstation.api.common import invalid_response, require_token
from groundstation.replay.service import MAX_SPEED, Replayer


class SeekBody(BaseModel):
    t_s: float = Field(description="seconds from the start of the log")


class SpeedBody(BaseModel):
    speed: float = Field(gt=0, le=MAX_SPEED, description="1.0 is real time")


def make_router(rep: Replayer) -> APIRouter:
    """`/api/replay` routes of one replayer.

    Args:
        rep: the replayer they control.
    """
    router = APIRouter(tags=["replay"])

    def answer(fn: Callable[[], None]) -> JSONResponse:
        try:
            fn()
        except ValueError as exc:
            return invalid_response(str(exc))
        return JSONResponse({"ok": True, "status": "accepted", **rep.status()})

    @router.get("/api/replay", summary="Replay status: position, speed, state")
    async def get_replay() -> dict[str, Any]:
        return rep.status()

    @router.post("/api/replay/pause", dependencies=[Depends(require_token)])
    async def pause() -> JSONResponse:
        return answer(rep.pause)

    @router.post("/api/replay/play", dependencies=[Depends(require_token)])
    async def play() -> JSONResponse:
        return answer(rep.play)

    @router.post("/api/replay/seek", dependencies=[Depends(require_token)])
    async def seek(body: SeekBody) -> JSONResponse:
        return answer(lambda: rep.seek(body.t_s))

    @router.post("/api/replay/speed", dependencies=[Depends(require_token)])
    async def speed(body: SpeedBody) -> JSONResponse:
        return answer(lambda: rep.set_speed(body.speed))

    return router
