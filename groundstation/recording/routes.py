"""`/api/record`: recording status, start, stop, and operator markers."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from groundstation.api.common import get_gs, invalid_response, refusal, require_token, result_response
from groundstation.api.problems import problem_response
from groundstation.core.messages import MarkerCommand
from groundstation.recording.recorder import RecordError

if TYPE_CHECKING:
    from groundstation.recording.recorder import Recorder


class StartBody(BaseModel):
    path: str | None = Field(
        default=None, description="a FILE.mcap or a directory (auto-named files) inside the "
        "recordings folder (the `[record] directory`, or the `--record` one): anything else is "
        "403; relative paths are taken from the ground station's working directory; default: the "
        "`[record] directory`", max_length=4096)


def inside(path: str, roots: list[Path]) -> bool:
    """True when `path` (symlinks and `..` resolved, as the recorder would open it) is one of
    `roots` or below one: the API records only into the recordings folder."""
    if "\x00" in path:
        return False
    try:
        target = Path(path).expanduser().resolve()
    except (OSError, RuntimeError, ValueError):
        return False
    return any(target == r or target.is_relative_to(r) for r in roots)


class MarkerBody(BaseModel):
    text: str = Field(min_length=1, max_length=500, description='e.g. "pick-up"')


def make_router(rec: Recorder, roots: list[Path] | None = None) -> APIRouter:
    """The routes of one recorder.

    Args:
        rec: the recorder service they control.
        roots: the folders `POST /api/record/start` may record into (resolved); default the
            recorder's `[record] directory`.
    """
    allowed = roots if roots is not None else [Path(rec.settings.directory).expanduser().resolve()]
    router = APIRouter(tags=["record"])

    @router.get("/api/record", summary="Recording status: file, bytes, messages, dropped")
    async def get_record() -> dict[str, Any]:
        return rec.status()

    @router.post("/api/record/start", summary="Start recording to an MCAP file",
                 dependencies=[Depends(require_token)])
    async def start(body: StartBody | None = None) -> JSONResponse:
        if body is not None and body.path is not None and not inside(body.path, allowed):
            return problem_response(
                403, detail="the API records only inside the recordings folder ("
                f"{', '.join(str(r) for r in allowed)}); give a path there, or set [record] "
                "directory", ok=False, outcome="refused")
        try:
            status = await rec.start(body.path if body else None)
        except RecordError as exc:
            if not rec.recording:
                return invalid_response(str(exc))
            return refusal("refused", str(exc))
        return JSONResponse({"ok": True, "status": "accepted", **status})

    @router.post("/api/record/stop", summary="Stop recording and close the file",
                 dependencies=[Depends(require_token)])
    async def stop() -> JSONResponse:
        try:
            status = await rec.stop()
        except RecordError as exc:
            return refusal("refused", str(exc))
        return JSONResponse({"ok": True, "status": "accepted", **status})

    @router.post("/api/record/marker", summary='An operator marker in the log ("pick-up")',
                 dependencies=[Depends(require_token)])
    async def marker(body: MarkerBody, request: Request) -> JSONResponse:
        result = await get_gs(request).bus.request("cmd/marker", MarkerCommand(body.text))
        return result_response(result)

    return router
