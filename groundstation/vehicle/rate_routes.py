"""The autopilot's message rates over HTTP: what MAVSDK's `telemetry.set_rate_*` asks for.

- `POST /api/vehicle/message_interval` `{"message": "GLOBAL_POSITION_INT", "rate_hz": 10}`
  (token): `MAV_CMD_SET_MESSAGE_INTERVAL` to the autopilot, answered with its COMMAND_ACK (200
  accepted, 409 refused, 504 no ack, 503 no vehicle, 422 an unknown message or a bad rate:
  nothing sent). Once accepted, the rate is also the one asked for again on every reconnection
  (it replaces `[mavlink] stream_rates`' entry for this run). `rate_hz` 0 asks for the
  autopilot's default rate, -1 stops the message.
- `GET /api/vehicle/message_interval`: the rates asked for, and what the autopilot answered.
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator

from groundstation.api.common import get_gs, invalid_response, refusal, require_token, result_response
from groundstation.devices.mavlink.link import mavlink
from groundstation.vehicle.service import VehicleService

router = APIRouter(prefix="/api/vehicle/message_interval", tags=["vehicle"])

MAX_RATE_HZ = 1000.0


class IntervalBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    message: str = Field(min_length=1, max_length=64, examples=["GLOBAL_POSITION_INT"],
                         description="a MAVLink message name")
    rate_hz: float = Field(ge=-1.0, le=MAX_RATE_HZ, description="Hz; 0 the autopilot's default, -1 off")

    @field_validator("rate_hz")
    @classmethod
    def finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v


def _service(request: Request) -> VehicleService | None:
    return get_gs(request).services.get("vehicle", VehicleService)


@router.post("", dependencies=[Depends(require_token)],
             summary="Ask the autopilot to send a message at a rate (SET_MESSAGE_INTERVAL)")
async def set_interval(body: IntervalBody, request: Request) -> JSONResponse:
    svc = _service(request)
    if svc is None:
        return refusal("unavailable", "no vehicle service on this ground station")
    name = body.message.strip().upper()
    msg_id = svc.ids.get(name)
    if msg_id is None:
        return invalid_response(f"message: {body.message[:64]!r} is not a MAVLink message name",
                                [{"loc": ["body", "message"], "msg": "not a MAVLink message name",
                                  "type": "value_error"}])
    rate = float(body.rate_hz)
    if -1.0 < rate < 0.0:
        return invalid_response("rate_hz: a rate in Hz, 0 (the default) or -1 (off)",
                                [{"loc": ["body", "rate_hz"], "msg": "a rate, 0 or -1", "type": "value_error"}])
    interval_us = -1.0 if rate < 0 else (0.0 if rate == 0 else 1e6 / rate)
    res = await svc.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), interval_us)
    if res.ok:
        svc.s.stream_rates[name] = rate  # asked for again on a reconnection
        svc.stream_results[name] = f"{rate:g} Hz"
        res.data.update({"message": name, "rate_hz": rate})
    return result_response(res)


@router.get("", summary="The message rates asked of the autopilot and its answers",
            dependencies=[Depends(require_token)])
async def get_intervals(request: Request) -> dict[str, Any]:
    svc = _service(request)
    if svc is None:
        return {"rates_hz": {}, "answers": {}}
    return {"rates_hz": dict(svc.s.stream_rates), "answers": dict(svc.stream_results),
            "set_by_outputs": sorted(svc.overridden)}
