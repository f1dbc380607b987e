"""Teleoperation routes: the gate, the emergency stop, LiCAS op-codes and the virtual leader.

Every route only sends a bus request to the teleop service (`groundstation/teleop/service.py`, which forwards to the relay process) and
maps its `CommandResult` to HTTP (409 refused, 422 invalid, 503 no teleop service).
"""

from __future__ import annotations

import math
import time
from typing import Annotated, Literal

from fastapi import APIRouter, Body, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, StrictBool, StrictInt

from groundstation.api.common import get_gs, invalid_response, require_token, result_response
from groundstation.core.messages import LeaderSample, OpcodeCommand, TeleopCommand

router = APIRouter(tags=["teleop"])


class EnableBody(BaseModel):
    """Which leader drives the follower: the AC1 on the leader port, or the dashboard's panel."""

    source: Literal["leader", "virtual"] = "leader"


class OpcodeBody(BaseModel):
    code: StrictInt = Field(ge=-(2**31), le=2**31 - 1,
                            description="0 keep-alive, -1 terminate (needs confirm), > 0 a task")
    confirm: StrictBool = False


class VirtualLeaderBody(BaseModel):
    # NaN/inf pass the parser and are refused in the route: FastAPI's own 422 would echo the NaN
    # and fail to serialise it (a 500)
    q_left: list[float] = Field(min_length=4, max_length=4, description="rad, q1..q4 (finite)")
    q_right: list[float] = Field(min_length=4, max_length=4, description="rad, q1..q4 (finite)")


@router.post("/api/teleop/enable", dependencies=[Depends(require_token)],
             summary="Enable teleoperation: align the follower to the leader, then track")
async def enable(request: Request, body: Annotated[EnableBody | None, Body()] = None) -> JSONResponse:
    source = "virtual" if body is not None and body.source == "virtual" else "api"
    res = await get_gs(request).bus.request("cmd/teleop", TeleopCommand("enable", source=source))
    return result_response(res)


@router.post("/api/teleop/disable", dependencies=[Depends(require_token)],
             summary="Disable teleoperation: no more references")
async def disable(request: Request) -> JSONResponse:
    res = await get_gs(request).bus.request("cmd/teleop", TeleopCommand("disable"))
    return result_response(res)


@router.post("/api/teleop/leader/release", dependencies=[Depends(require_token)],
             summary="Release the leader source lock: the next valid sender is locked (409 while tracking or aligning)")
async def release_leader(request: Request) -> JSONResponse:
    res = await get_gs(request).bus.request("cmd/teleop", TeleopCommand("release"))
    return result_response(res)


@router.post("/api/estop", dependencies=[Depends(require_token)],
             summary="Emergency stop of teleoperation: nothing is sent until re-enabled")
async def estop(request: Request) -> JSONResponse:
    res = await get_gs(request).bus.request("cmd/teleop", TeleopCommand("estop"))
    return result_response(res)


@router.post("/api/licas/opcode", dependencies=[Depends(require_token)],
             summary="Send a LiCAS op-code; terminate (-1) only with confirm=true (sent 3 times)")
async def opcode(request: Request, body: OpcodeBody) -> JSONResponse:
    res = await get_gs(request).bus.request("cmd/licas/opcode", OpcodeCommand(body.code, body.confirm))
    return result_response(res)


@router.post("/api/teleop/virtual_leader", dependencies=[Depends(require_token)],
             summary="Inject a leader sample from the dashboard (needs enable with source 'virtual')")
async def virtual_leader(request: Request, body: VirtualLeaderBody) -> JSONResponse:
    if not all(math.isfinite(x) for x in body.q_left + body.q_right):
        return invalid_response("q_left and q_right must hold finite numbers")
    ql, qr = body.q_left, body.q_right
    sample = LeaderSample(time.time(), "virtual", 0.0, (ql[0], ql[1], ql[2], ql[3]), (qr[0], qr[1], qr[2], qr[3]), 0.0)
    res = await get_gs(request).bus.request("cmd/teleop/virtual_leader", sample)
    return result_response(res)
