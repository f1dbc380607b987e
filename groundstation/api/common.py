"""What every route module shares: the token check, CommandResult -> HTTP, and the one error shape.

Every error is an RFC 9457 problem (`application/problem+json`, `api.problems`): `type`,
`title`, `status` (the HTTP status), `detail`, plus `ok: false` and `outcome` (the command's
word: "refused", "timeout", "unavailable", "invalid") and, on a 422 (a bad body caught by
FastAPI's validation, or a value a route or a service refused), `errors: [{"loc", "msg",
"type"}]`. The input is never echoed back (a NaN in it could not be encoded as JSON).
"""

from __future__ import annotations

import hmac
from typing import TYPE_CHECKING, Any

from fastapi import HTTPException, Request
from fastapi.responses import JSONResponse

from groundstation.api.problems import problem_response
from groundstation.core.messages import CommandResult

if TYPE_CHECKING:
    from groundstation.core.station import Station

STATUS_CODES = {"accepted": 200, "refused": 409, "timeout": 504, "unavailable": 503, "invalid": 422}


def get_gs(request: Request) -> Station:
    return request.app.state.gs  # type: ignore[no-any-return]


def token_ok(gs: Station, header: str | None) -> bool:
    """True when no token is configured (loopback), or the bearer token matches."""
    token = gs.config.token
    if not token:
        return True
    if not header or not header.startswith("Bearer "):
        return False
    return hmac.compare_digest(header[7:].strip().encode(), token.encode())


async def require_token(request: Request) -> None:
    """FastAPI dependency for every command route: 401 without the right bearer token.

    `async` although it never awaits: FastAPI runs a plain `def` dependency in its thread pool,
    a hand-off to a worker thread and back on every command. On a loaded machine that was most
    of an e-stop's way to the relay (docs/benchmarks.md, bench_commands.py)."""
    gs = get_gs(request)
    if not token_ok(gs, request.headers.get("authorization")):
        raise HTTPException(
            status_code=401,
            detail="a bearer token is required: send 'Authorization: Bearer TOKEN'",
            headers={"WWW-Authenticate": "Bearer"},
        )


def invalid_response(detail: str, errors: list[dict[str, Any]] | None = None, **extra: Any) -> JSONResponse:
    """The 422 answer (see the module docstring); `errors` defaults to one entry for `detail`."""
    return _problem(422, "invalid", detail, extra,
                    errors if errors is not None
                    else [{"loc": ["body"], "msg": detail, "type": "value_error"}])


# members of the problem document a route's extra data may not replace
_PROBLEM_MEMBERS = frozenset({"type", "title", "status", "detail", "errors", "ok", "outcome"})


def _problem(code: int, outcome: str, detail: str, extra: dict[str, Any],
             errors: list[dict[str, Any]] | None = None) -> JSONResponse:
    """A refusal as a problem document: RFC 9457's members, `ok: false`, `outcome`, the extras."""
    more = {k: v for k, v in extra.items() if k not in _PROBLEM_MEMBERS}
    return problem_response(code, detail=detail, errors=errors, ok=False, outcome=outcome, **more)


def validation_errors(errors: Any) -> tuple[str, list[dict[str, Any]]]:
    """(detail, errors) of pydantic's `errors()`: locations and messages, never the input."""
    out = [{"loc": [x if isinstance(x, int) else str(x) for x in e.get("loc", ())],
            "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))} for e in errors]
    detail = "; ".join(f"{'.'.join(str(x) for x in e['loc'][1:]) or 'body'}: {e['msg']}" for e in out)
    return detail or "invalid request", out


def refusal(outcome: str, detail: str, **extra: Any) -> JSONResponse:
    """A refusal of a route's own (not a CommandResult): "refused" 409, "timeout" 504,
    "unavailable" 503, "invalid" 422, as a problem."""
    if outcome == "invalid":
        return invalid_response(detail, **extra)
    return _problem(STATUS_CODES.get(outcome, 500), outcome, detail, extra)


def result_response(result: CommandResult, accepted_code: int = 200) -> JSONResponse:
    """A CommandResult as an HTTP answer: 2xx accepted (`{"ok", "status", "detail", ...}`, as
    always), else a problem: 409 refused, 504 timeout, 503 unavailable, 422 invalid."""
    extra: dict[str, Any] = {}
    if result.id:
        extra["id"] = result.id
    if result.data:
        extra.update(result.data)
    if not result.ok and result.status == "invalid":
        return invalid_response(result.detail, **extra)
    code = accepted_code if result.ok else STATUS_CODES.get(result.status, 500)
    if not result.ok:
        return _problem(code, result.status, result.detail, extra)
    body: dict[str, Any] = {"ok": result.ok, "status": result.status, "detail": result.detail}
    if result.id:
        body["id"] = result.id
    if result.data:
        body.update(result.data)
    return JSONResponse(body, status_code=code)
