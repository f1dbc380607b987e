"""VSL routes: `POST /api/vsl/stiffness`, `GET /api/vsl` and `POST /api/vsl/take-over`.

The route only checks the body and sends `cmd/vsl` to the stiffness service
(`groundstation/stiffness.py`): 202 with the command id once the broker has the command,
422 on a bad body (nothing sent), 503 when the VSL node is offline or the broker unreachable.
"""

from __future__ import annotations

import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, model_validator

from groundstation.api.common import get_gs, require_token, result_response
from groundstation.core.messages import CommandResult, VslCommand, VslProgress, VslState, to_dict
from groundstation.devices.vsl import payloads
from groundstation.mqtt.claim import VehicleClaim
from groundstation.mqtt.service import MqttLink

router = APIRouter(tags=["vsl"])

Sigma = Annotated[StrictFloat | StrictInt, Field(ge=0.0, le=1.0, allow_inf_nan=False,
                                                 description="0 fully flexible .. 1 fully rigid")]


class StiffnessBody(BaseModel):
    """Exactly one of `mode` and `sigma`; `id` optional (one is made up when missing)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={
        "examples": [{"mode": "rigid"}, {"sigma": 0.4}, {"mode": "flexible", "id": "grasp-1"}]})

    mode: Literal["flexible", "rigid"] | None = None
    sigma: Sigma | None = None
    id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$")] | None = None

    @model_validator(mode="after")
    def _exactly_one(self) -> StiffnessBody:
        payloads.target_sigma(self.mode, self.sigma)  # CommandError is a ValueError: a 422
        return self


@router.post("/api/vsl/stiffness", dependencies=[Depends(require_token)], status_code=202,
             summary="Set the VSL stiffness: flexible, rigid or a sigma in [0, 1]",
             responses={202: {"description": "sent to the VSL node; the body holds its `id`"},
                        422: {"description": "bad body: nothing was sent"},
                        503: {"description": "the VSL node is offline or the broker unreachable"}})
async def set_stiffness(body: StiffnessBody, request: Request) -> JSONResponse:
    # a bad body (NaN, both or neither of mode and sigma, ...) never gets here: the app's
    # RequestValidationError handler answers 422 (api/server.py)
    gs = get_gs(request)
    cmd = VslCommand(id=body.id or "", t=time.time(), mode=body.mode,
                     sigma=None if body.sigma is None else float(body.sigma), source="api")
    res = await gs.bus.request("cmd/vsl", cmd, timeout_s=3.0)
    return result_response(res, accepted_code=202)


class TakeOverBody(BaseModel):
    model_config = ConfigDict(extra="forbid")


@router.post("/api/vsl/take-over", dependencies=[Depends(require_token)],
             summary="Take this vehicle id over from another ground station on the broker",
             responses={200: {"description": "this ground station commands the VSL now; the other refuses"},
                        503: {"description": "no MQTT service, or the broker is unreachable"}})
async def take_over(body: TakeOverBody, request: Request) -> JSONResponse:
    # the operator's explicit answer to mqtt.vehicle_claimed (groundstation/mqtt/claim.py)
    gs = get_gs(request)
    claim = gs.services.get("claim", VehicleClaim)
    mqtt = gs.services.get("mqtt", MqttLink)
    if claim is None or mqtt is None:
        return result_response(CommandResult(False, "unavailable", "no MQTT service is installed"))
    others = claim.take_over()
    if not await mqtt.publish_claim():
        return result_response(CommandResult(False, "unavailable", f"MQTT broker {mqtt.url} is not connected"))
    who = ", ".join(f"{o.host} pid {o.pid}" for o in others) or "nobody else"
    return result_response(CommandResult(True, "accepted", f"vehicle {gs.config.vehicle!r} taken over from {who}",
                                         data={"overtaken": [o.instance for o in others]}))


@router.get("/api/vsl", summary="The VSL node's last state and the transition progress")
async def get_vsl(request: Request) -> dict[str, Any]:
    gs = get_gs(request)
    st: VslState | None = gs.bus.latest("vsl/state")
    prog: VslProgress | None = gs.bus.latest("vsl/progress")
    link = gs.bus.latest("link/vsl")
    return {"state": to_dict(st) if st else None, "progress": to_dict(prog) if prog else None,
            "link": to_dict(link) if link else None}
