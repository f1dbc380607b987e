"""What every route module shares: the token check and CommandResult -> HTTP mapping."""

from __future__ import annotations

import hmac
from typing import TYPE_CHECKING, Any

from fastapi import HTTPException, Request
from fastapi.responses import JSONResponse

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


def require_token(request: Request) -> None:
    """FastAPI dependency for every command route: 401 without the right bearer token."""
    gs = get_gs(request)
    if not token_ok(gs, request.headers.get("authorization")):
        raise HTTPException(
            status_code=401,
            detail="a bearer token is required: send 'Authorization: Bearer TOKEN'",
            headers={"WWW-Authenticate": "Bearer"},
        )


def result_response(result: CommandResult, accepted_code: int = 200) -> JSONResponse:
    """A CommandResult as an HTTP answer: 2xx accepted, 409 refused, 504 timeout, 503 unavailable."""
    code = accepted_code if result.ok else STATUS_CODES.get(result.status, 500)
    body: dict[str, Any] = {"ok": result.ok, "status": result.status, "detail": result.detail}
    if result.id:
        body["id"] = result.id
    if result.data:
        body.update(result.data)
    return JSONResponse(body, status_code=code)
