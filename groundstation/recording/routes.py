"""`/api/record`: recording status, start, stop, and operator markers."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from groundstation.api.common import get_gs, invalid_response, require_token, result_response
from groundstation.core.messages import MarkerCommand
from groundstation.recording.recorder import RecordError

if TYPE_CHECKING:
    from groundstation.recording.recorder import Recorder


class StartBody(BaseModel):
    path: str | None = Field(
        default=None, description="a FILE.mcap or a directory (auto-named files); default: the "
        "`[record] directory`", max_length=4096)


class MarkerBody(BaseModel):
    text: str = Field(min_length=1, max_length=500, description='e.g. "pick-up"')


def make_router(rec: Recorder) -> APIRouter:
    """The routes of one recorder.

    Args:
        rec: the recorder service they control.
    """
    router = APIRouter(tags=["record"])

    @router.get("/api/record", summary="Recording status: file, bytes, messages, dropped")
    async def get_record() -> dict[str, Any]:
        return rec.status()

    @router.post("/api/record/start", summary="Start recording to an MCAP file",
                 dependencies=[Depends(require_token)])
    async def start(body: StartBody | None = None) -> JSONResponse:
        try:
            status = await rec.start(body.path if body else None)
        except RecordError as exc:
            if not rec.recording:
                return invalid_response(str(exc))
            return JSONResponse({"ok": False, "status": "refused", "detail": str(exc)}, status_code=409)
        return JSONResponse({"ok": True, "status": "accepted", **status})

    @router.post("/api/record/stop", summary="Stop recording and close the file",
                 dependencies=[Depends(require_token)])
    async def stop() -> JSONResponse:
        try:
            status = await rec.stop()
        except RecordError as exc:
            return JSONResponse({"ok": False, "status": "refused", "detail": str(exc)}, status_code=409)
        return JSONResponse({"ok": True, "status": "accepted", **status})

    @router.post("/api/record/marker", summary='An operator marker in the log ("pick-up")',
                 dependencies=[Depends(require_token)])
    async def marker(body: MarkerBody, request: Request) -> JSONResponse:
        result = await get_gs(request).bus.request("cmd/marker", MarkerCommand(body.text))
        return result_response(result)

    return router
