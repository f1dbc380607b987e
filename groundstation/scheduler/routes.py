"""`/api/scheduler`: switch the autonomous stiffness scheduler, set its phase or target points."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Literal

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field, field_validator

from groundstation.api.common import invalid_response, require_token
from groundstation.scheduler.service import Target

if TYPE_CHECKING:
    from groundstation.scheduler.service import SchedulerService


class SchedulerBody(BaseModel):
    """Every field optional: only what is given changes."""

    enabled: bool | None = None
    policy: Literal["phase", "disturbance", "combined"] | None = None
    attitude_on_rad: float | None = None
    attitude_off_rad: float | None = None
    swing_on_j_per_kg: float | None = None
    swing_off_j_per_kg: float | None = None
    load_on_n: float | None = None
    load_off_n: float | None = None
    settle_s: float | None = None
    min_dwell_s: float | None = None
    override_s: float | None = None

    # strict: `"enabled": 0` or `"z": false` are not what the schema says (found by schemathesis)
    model_config = {"extra": "forbid", "strict": True}


class TargetBody(BaseModel):
    model_config = {"strict": True}

    kind: str = Field(min_length=1, max_length=32)
    x: float
    y: float
    z: float = 0.0
    radius_m: float = Field(default=0.5, gt=0, le=50)
    name: str = Field(default="", max_length=64)

    @field_validator("x", "y", "z")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v


class PhaseBody(BaseModel):
    """`phase` ("pickup", "transit", "release", ...; null clears it) and/or `targets`."""

    phase: str | None = Field(default=None, max_length=32)
    targets: list[TargetBody] | None = Field(default=None, max_length=64)

    model_config = {"extra": "forbid", "strict": True}


def make_router(svc: SchedulerService) -> APIRouter:
    """The routes of one scheduler service.

    Args:
        svc: the running `SchedulerService`.
    """
    router = APIRouter(tags=["scheduler"])

    @router.get("/api/scheduler", summary="The scheduler's state")
    async def get_scheduler() -> dict[str, Any]:
        return svc.status()

    @router.post("/api/scheduler", dependencies=[Depends(require_token)],
                 summary="Enable/disable automatic stiffness switching, choose the policy")
    async def post_scheduler(body: SchedulerBody) -> JSONResponse:
        fields = body.model_dump(exclude_none=True)
        enabled = fields.pop("enabled", None)
        policy = fields.pop("policy", None)
        try:
            svc.configure(enabled=enabled, policy=policy, **fields)
        except (ValueError, TypeError) as exc:
            return invalid_response(str(exc))
        return JSONResponse({"ok": True, "status": "accepted", "detail": "", **svc.status()})

    @router.post("/api/scheduler/phase", dependencies=[Depends(require_token)],
                 summary="Set the mission phase and/or the pick-up / release target points")
    async def post_phase(body: PhaseBody) -> JSONResponse:
        if "phase" in body.model_fields_set:
            svc.policy.set_phase(body.phase)
        if body.targets is not None:
            svc.policy.targets = [Target(**t.model_dump()) for t in body.targets]
        return JSONResponse({"ok": True, "status": "accepted", "detail": "", **svc.status()})

    return router
