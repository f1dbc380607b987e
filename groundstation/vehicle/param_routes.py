"""The autopilot's parameters over HTTP (docs/interfaces.md, "Parameters").

- `GET /api/vehicle/params[?wait=S][&refresh=true]`: the full list. The first call starts the
  download (PARAM_REQUEST_LIST, gaps re-read by index); 200 when the list is complete, else 202
  with the progress so far (`complete: false`, `received`, `total`) and `Retry-After`. `wait`
  (0..120 s) waits that long for the list to complete; `refresh` downloads it again.
- `GET /api/vehicle/params/{name}[?refresh=true]`: one parameter, from the cache (refreshed on
  every PARAM_VALUE) or, if not cached or `refresh`, read from the autopilot.
- `PUT /api/vehicle/params/{name}` `{"value": number}` (token): set, confirmed by the echoed
  PARAM_VALUE. 200 with the echoed value; 404 unknown name; 422 wrong type or outside the
  range ArduCopter's metadata gives; 409 the autopilot echoed another value; 504 no echo;
  503 no vehicle. Errors are problem+json (api/problems.py) with `ok: false` and `outcome`.

A GET that would make the aircraft's link carry a download is bounded, since any page a browser
opens can send a GET: with a token configured, it needs the token (a cached value does not);
a new list download at most every `REFRESH_MIN_S` (429 with `Retry-After` otherwise); at most
`MAX_READS` reads by name in flight (429).
"""

from __future__ import annotations

import math
from typing import Any

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator

from groundstation.api.common import get_gs, require_token, token_ok
from groundstation.api.problems import problem_response
from groundstation.vehicle.params import ParamCache, ParamError
from groundstation.vehicle.service import VehicleService

router = APIRouter(prefix="/api/vehicle/params", tags=["parameters"])

# ParamError.kind -> HTTP status
CODES = {"unknown": 404, "invalid": 422, "refused": 409, "timeout": 504, "unavailable": 503}
FETCH_TIMEOUT_S = 120.0
REFRESH_MIN_S = 30.0  # a new list download at most this often (a download is ~1000 PARAM_VALUEs)
MAX_READS = 4  # reads by name in flight at once


def _needs_token(request: Request) -> JSONResponse | None:
    """401 when a token is configured and this request does not carry it."""
    if token_ok(get_gs(request), request.headers.get("authorization")):
        return None
    return problem_response(401, detail="reading from the aircraft needs the bearer token: send "
                            "'Authorization: Bearer TOKEN' (cached values need none)", ok=False,
                            outcome="unauthorized", headers={"WWW-Authenticate": "Bearer"})


def _too_soon(retry_s: float, detail: str) -> JSONResponse:
    return problem_response(429, detail=detail, ok=False, outcome="refused",
                            headers={"Retry-After": str(max(1, int(retry_s + 0.999)))})


def _service(request: Request) -> VehicleService:
    svc = get_gs(request).services.get("vehicle", VehicleService)
    if svc is None:
        raise RuntimeError("the vehicle service is not installed")
    return svc


def _timeout(svc: VehicleService) -> float:
    return max(1.0, svc.s.ack_timeout_s * svc.s.retries)


def _error(exc: ParamError, **extra: Any) -> JSONResponse:
    code = CODES.get(exc.kind, 500)
    errors = ([{"loc": ["body", "value"], "msg": exc.detail, "type": "value_error"}]
              if exc.kind == "invalid" else None)
    if exc.value is not None:
        extra["value"] = exc.value
    return problem_response(code, detail=exc.detail, errors=errors, ok=False, outcome=exc.kind, **extra)


def _listing(cache: ParamCache) -> dict[str, Any]:
    body = cache.progress()
    body["params"] = [p.as_dict() for p in sorted(cache.params.values(), key=lambda p: p.name)]
    return body


@router.get("", summary="All parameters (downloaded on first use, with progress)",
            responses={202: {"description": "still downloading: the progress and what has come"},
                       503: {"description": "no vehicle"}, 504: {"description": "download failed"}})
async def list_params(request: Request,
                      wait: float = Query(0.0, ge=0.0, le=120.0, description="wait up to this long, s"),
                      refresh: bool = Query(False, description="download the list again")) -> JSONResponse:
    svc = _service(request)
    cache = svc.params
    if (refresh or not cache.complete) and not cache.fetching:
        if not cache.available():
            return problem_response(503, detail="no vehicle: no autopilot heartbeat", ok=False,
                                    outcome="unavailable", **cache.progress())
        denied = _needs_token(request)
        if denied is not None:
            return denied
        since = cache.since_fetch()
        if since is not None and since < REFRESH_MIN_S:
            return _too_soon(REFRESH_MIN_S - since, f"the list was downloaded {since:.0f} s ago; "
                             f"a new download at most every {REFRESH_MIN_S:g} s")
        cache.start_fetch(FETCH_TIMEOUT_S)
    if wait > 0 and not cache.complete:
        await cache.wait_fetch(wait)
    if cache.complete:
        return JSONResponse(_listing(cache))
    if not cache.fetching and cache.fetch_error:
        return problem_response(504, detail=cache.fetch_error, ok=False, outcome="timeout",
                                **cache.progress())
    return JSONResponse(_listing(cache), status_code=202, headers={"Retry-After": "1"})


@router.get("/{name}", summary="One parameter (cached, or read from the autopilot)",
            responses={404: {"description": "no such parameter"}, 503: {"description": "no vehicle"}})
async def get_param(name: str, request: Request,
                    refresh: bool = Query(False, description="read it from the autopilot")) -> JSONResponse:
    svc = _service(request)
    name = name.upper()
    p = None if refresh else svc.params.entry(name)
    if p is None:
        denied = _needs_token(request)
        if denied is not None:
            return denied
        if svc.params.reads_in_flight >= MAX_READS:
            return _too_soon(1.0, f"{MAX_READS} reads from the aircraft are under way; try again")
        svc.params.reads_in_flight += 1
        try:
            p = await svc.params.read_entry(name, _timeout(svc))
        except ParamError as exc:
            return _error(exc, name=name)
        finally:
            svc.params.reads_in_flight -= 1
    return JSONResponse(p.as_dict())


class ParamBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    value: float = Field(description="the new value (an integer for an integer parameter)")

    @field_validator("value")
    @classmethod
    def finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("must be a finite number")
        return v


@router.put("/{name}", dependencies=[Depends(require_token)],
            summary="Set a parameter, confirmed by the autopilot's echo",
            responses={404: {"description": "no such parameter"},
                       409: {"description": "the autopilot echoed another value"},
                       422: {"description": "wrong type or out of range"},
                       503: {"description": "no vehicle"}, 504: {"description": "no echo"}})
async def set_param(name: str, body: ParamBody, request: Request) -> JSONResponse:
    svc = _service(request)
    name = name.upper()
    previous = svc.params.get(name)
    try:
        value = await svc.params.set(name, body.value, _timeout(svc))
    except ParamError as exc:
        return _error(exc, name=name)
    p = svc.params.entry(name)
    out: dict[str, Any] = {"ok": True, "status": "accepted", "detail": f"{name} = {value:g}",
                           "name": name, "value": value, "previous": previous}
    if p is not None:
        out["type"] = p.as_dict()["type"]
    return JSONResponse(out)
