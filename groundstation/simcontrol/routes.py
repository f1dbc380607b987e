"""`/api/sim`: scenario control of the SIMULATOR (503 on a real aircraft).

Each route validates its body (422, nothing sent), then sends `cmd/sim` on the bus, which
groundstation/simcontrol.py publishes on `sim/{vehicle}/control`: 200 once the simulator
acknowledged, 503 when no simulator is online on this vehicle, 504 without an ack.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from groundstation.api.common import get_gs, invalid_response, require_token, result_response
from groundstation.core.messages import SimCommand
from groundstation.devices.simcontrol import MAX_FAN_N, MAX_IMPULSE_NS, MAX_PARCEL_KG, MAX_PAYLOAD_KG

if TYPE_CHECKING:
    from groundstation.simcontrol.service import SimControlLink

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vector = Annotated[list[Finite], Field(min_length=2, max_length=3)]


class ImpactBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    impulse: Vector = Field(description=f"N s at the VSL tip, ENU (|J| <= {MAX_IMPULSE_NS:g})",
                            examples=[[3.0, 0.0, 0.0]])


class FanBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    force: Vector | None = Field(None, description=f"steady force at the tip, N ENU (|F| <= {MAX_FAN_N:g})")
    gust_n: Finite = Field(0.0, ge=0.0, le=MAX_FAN_N, description="gust amplitude, N")
    gust_hz: Finite = Field(0.5, gt=0.0, le=20.0, description="gust frequency, Hz")
    off: bool = Field(False, description="true: stop the fan")


class ParcelBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    action: Literal["attach", "release"]
    kg: Finite = Field(0.6, ge=0.0, le=MAX_PARCEL_KG, description="mass of the parcel (attach)")


class PayloadBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kg: Finite = Field(ge=0.0, le=MAX_PAYLOAD_KG, description="payload at the tip, kg")


def _too_big(v: list[float], limit: float, name: str) -> JSONResponse | None:
    norm = sum(x * x for x in v) ** 0.5
    if norm > limit:
        return invalid_response(f"|{name}| = {norm:.1f} is above the {limit:g} limit")
    return None


def make_router(link: SimControlLink) -> APIRouter:
    """The routes of one scenario-control link.

    Args:
        link: the ground station's `SimControlLink`.
    """
    router = APIRouter(prefix="/api/sim", tags=["simulator"])

    async def send(request: Request, cmd: str, args: dict[str, Any]) -> JSONResponse:
        return result_response(await get_gs(request).bus.request("cmd/sim", SimCommand(cmd, args)))

    @router.get("", summary="Is a simulator online on this vehicle?")
    async def get_sim() -> dict[str, Any]:
        return link.state()

    @router.post("/impact", dependencies=[Depends(require_token)], summary="A blow at the VSL tip")
    async def impact(body: ImpactBody, request: Request) -> JSONResponse:
        return _too_big(body.impulse, MAX_IMPULSE_NS, "impulse") or await send(
            request, "impact", {"impulse": body.impulse})

    @router.post("/fan", dependencies=[Depends(require_token)], summary="Fans at the VSL tip, or off")
    async def fan(body: FanBody, request: Request) -> JSONResponse:
        if body.off:
            return await send(request, "fan_off", {})
        if body.force is None:
            return invalid_response("give force [x, y, z] N, or off: true")
        return _too_big(body.force, MAX_FAN_N, "force") or await send(
            request, "fan", {"force": body.force, "gust_n": body.gust_n, "gust_hz": body.gust_hz})

    @router.post("/parcel", dependencies=[Depends(require_token)],
                 summary="The tip picks up (attach) or lets go of (release) a parcel")
    async def parcel(body: ParcelBody, request: Request) -> JSONResponse:
        args: dict[str, Any] = {"action": body.action}
        if body.action == "attach":
            args["kg"] = body.kg
        return await send(request, "parcel", args)

    @router.post("/payload", dependencies=[Depends(require_token)], summary="Set the tip's payload mass")
    async def payload(body: PayloadBody, request: Request) -> JSONResponse:
        return await send(request, "payload", {"kg": body.kg})

    return router
