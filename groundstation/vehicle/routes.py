"""Vehicle commands over HTTP: mode, arm, disarm, goto, takeoff, land, rtl, hold, kill. Each
answers with the autopilot's word.

200 accepted; 422 a bad body (nothing sent); 409 refused, with the MAV_RESULT name or the
reason; 504 no COMMAND_ACK; 503 no vehicle (each refusal an RFC 9457 problem).

The long actions (takeoff, goto until there, land until touchdown) also run as operations with
`?operation=true`: 202 at once with `Location: /api/operations/{id}` (api/operations.py,
vehicle/actions.py); without it each answers as it always did.
"""

from __future__ import annotations

import math

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator

from groundstation.api.common import get_gs, require_token, result_response
from groundstation.api.operations import accepted_response, operations_of
from groundstation.core.messages import (
    ArmCommand,
    GotoCommand,
    HoldCommand,
    KillCommand,
    LandCommand,
    RtlCommand,
    SetModeCommand,
    TakeoffCommand,
)
from groundstation.vehicle import actions

router = APIRouter(prefix="/api/vehicle", tags=["vehicle"])

AS_OPERATION = Query(False, description="answer 202 at once with an operation "
                     "(`Location: /api/operations/{id}`) that ends when the action is complete")
OPERATION_202 = {202: {"description": "with `operation=true`: started; `Location` is the operation"}}


class ModeBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    mode: str = Field(min_length=1, max_length=32, examples=["GUIDED"],
                      description="ArduPilot Copter mode: STABILIZE, ALT_HOLD, LOITER, POSHOLD, "
                                  "GUIDED, LAND, RTL, BRAKE")


class ArmBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    force: bool = Field(False, description="bypass the autopilot's checks (magic 21196)")


def _finite(v: float) -> float:
    if not math.isfinite(v):
        raise ValueError("must be a finite number")
    return v


class GotoBody(BaseModel):
    """A GUIDED position target, ENU metres, yaw ENU rad (counter-clockwise from east)."""

    model_config = ConfigDict(extra="forbid")
    x: float = Field(ge=-500.0, le=500.0, description="east, m")
    y: float = Field(ge=-500.0, le=500.0, description="north, m")
    z: float = Field(ge=-10.0, le=120.0, description="up, m")
    yaw: float | None = Field(None, ge=-2 * math.pi, le=2 * math.pi, description="ENU rad")

    @field_validator("x", "y", "z", "yaw")
    @classmethod
    def finite(cls, v: float | None) -> float | None:
        return None if v is None else _finite(v)


@router.post("/mode", dependencies=[Depends(require_token)], summary="Set the flight mode")
async def set_mode(body: ModeBody, request: Request) -> JSONResponse:
    gs = get_gs(request)
    return result_response(await gs.bus.request("cmd/vehicle/mode", SetModeCommand(body.mode)))


@router.post("/arm", dependencies=[Depends(require_token)], summary="Arm the motors")
async def arm(request: Request, body: ArmBody | None = None) -> JSONResponse:
    gs = get_gs(request)
    force = body.force if body is not None else False
    return result_response(await gs.bus.request("cmd/vehicle/arm", ArmCommand(True, force)))


@router.post("/disarm", dependencies=[Depends(require_token)], summary="Disarm the motors")
async def disarm(request: Request, body: ArmBody | None = None) -> JSONResponse:
    gs = get_gs(request)
    force = body.force if body is not None else False
    return result_response(await gs.bus.request("cmd/vehicle/arm", ArmCommand(False, force)))


@router.post("/goto", dependencies=[Depends(require_token)], summary="Fly to an ENU position (GUIDED)",
             responses=OPERATION_202)  # type: ignore[arg-type]
async def goto(body: GotoBody, request: Request, operation: bool = AS_OPERATION,
               tolerance_m: float = Query(0.2, gt=0.0, le=50.0,
                                          description="with operation=true: how close is there, m"),
               timeout_s: float = Query(60.0, gt=0.0, le=600.0,
                                        description="with operation=true: how long it may take, s"),
               ) -> JSONResponse:
    gs = get_gs(request)
    cmd = GotoCommand(body.x, body.y, body.z, body.yaw)
    if operation:
        req = {**body.model_dump(), "tolerance_m": tolerance_m, "timeout_s": timeout_s}
        return accepted_response(operations_of(gs).start(
            "goto", req, actions.goto(gs.bus, cmd, tolerance_m, timeout_s)))
    return result_response(await gs.bus.request("cmd/vehicle/goto", cmd))


class TakeoffBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    alt_m: float = Field(ge=0.3, le=120.0, description="altitude above home to climb to, m")
    timeout_s: float = Field(60.0, gt=0.0, le=600.0, description="how long the climb may take, s")

    @field_validator("alt_m", "timeout_s")
    @classmethod
    def finite(cls, v: float) -> float:
        return _finite(v)


class EmptyBody(BaseModel):
    model_config = ConfigDict(extra="forbid")


class KillBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    confirm: bool = Field(False, description="must be true: the motors stop even in flight")


# the request's own overhead on top of the climb: mode, arming and takeoff acks
TAKEOFF_MARGIN_S = 30.0


@router.post("/takeoff", dependencies=[Depends(require_token)],
             summary="Take off from the ground (GUIDED, arm, NAV_TAKEOFF) and wait for the altitude",
             responses=OPERATION_202)  # type: ignore[arg-type]
async def takeoff(body: TakeoffBody, request: Request, operation: bool = AS_OPERATION) -> JSONResponse:
    gs = get_gs(request)
    if operation:
        return accepted_response(operations_of(gs).start(
            "takeoff", body.model_dump(), actions.takeoff(gs.bus, TakeoffCommand(body.alt_m, body.timeout_s))))
    return result_response(await gs.bus.request(
        "cmd/vehicle/takeoff", TakeoffCommand(body.alt_m, body.timeout_s),
        timeout_s=body.timeout_s + TAKEOFF_MARGIN_S))


@router.post("/land", dependencies=[Depends(require_token)], summary="Land here (LAND mode)",
             responses=OPERATION_202)  # type: ignore[arg-type]
async def land(request: Request, body: EmptyBody | None = None, operation: bool = AS_OPERATION,
               timeout_s: float = Query(120.0, gt=0.0, le=600.0,
                                        description="with operation=true: how long until disarmed, s"),
               ) -> JSONResponse:
    gs = get_gs(request)
    if operation:
        return accepted_response(operations_of(gs).start("land", {"timeout_s": timeout_s},
                                                         actions.land(gs.bus, timeout_s)))
    return result_response(await gs.bus.request("cmd/vehicle/land", LandCommand()))


@router.post("/rtl", dependencies=[Depends(require_token)], summary="Return to launch (RTL mode)")
async def rtl(request: Request, body: EmptyBody | None = None) -> JSONResponse:
    gs = get_gs(request)
    return result_response(await gs.bus.request("cmd/vehicle/rtl", RtlCommand()))


@router.post("/hold", dependencies=[Depends(require_token)],
             summary="Stop and hold position (BRAKE, else LOITER, else POSHOLD)")
async def hold(request: Request, body: EmptyBody | None = None) -> JSONResponse:
    gs = get_gs(request)
    return result_response(await gs.bus.request("cmd/vehicle/hold", HoldCommand()))


@router.post("/kill", dependencies=[Depends(require_token)],
             summary="Stop the motors now, even in flight (forced disarm); needs confirm=true")
async def kill(body: KillBody, request: Request) -> JSONResponse:
    gs = get_gs(request)
    return result_response(await gs.bus.request("cmd/vehicle/kill", KillCommand(body.confirm)))
