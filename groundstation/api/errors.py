"""Every error the API answers is one RFC 9457 problem (`application/problem+json`).

- `install(app)` puts the exception handlers in place: FastAPI's and Starlette's `HTTPException`
  (401, 404 no such route, 405, 413, ...), a bad request (422, the input never echoed) and any
  unexpected exception (500: a bug, logged with its traceback, the answer without it).
- `document(app)` lists each route's error statuses in the OpenAPI schema, all with the one
  `Problem` schema, so a client (and schemathesis) knows every status it can get.

A route's own refusals (409, 503, 504, 422) are made by `api.common.result_response` and
`invalid_response`, in the same shape. The members are RFC 9457's `type`, `title`, `status`
(the HTTP status, a number) and `detail`, plus ours: `errors` (a list of `{"loc", "msg",
"type"}`), `ok` (false) and `outcome` (`"refused"`, `"timeout"`, `"unavailable"` or
`"invalid"`: the word the command answers carried as `status` before).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

from fastapi import FastAPI, Request, routing
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException

from groundstation.api.common import invalid_response, require_token, validation_errors
from groundstation.api.problems import PROBLEM_JSON, problem_response
from groundstation.api.security import _checks_token

__all__ = ["NO_ROUTE", "install", "document", "PROBLEM_SCHEMA", "problem_responses"]

log = logging.getLogger(__name__)

# the `type` of a 404 for a path (or method) this ground station has no route for: the client
# tells a mistyped path from a missing resource (an unknown operation id, parameter name) by it
NO_ROUTE = "urn:groundstation:problem:no-route"

PROBLEM_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "Problem",
    "description": "RFC 9457 problem details, plus `errors`, `ok` and `outcome`",
    "properties": {
        "type": {"type": "string", "description": "a URI naming the problem; about:blank: see `status`"},
        "title": {"type": "string", "description": "the status's short phrase, e.g. Conflict"},
        "status": {"type": "integer", "description": "the HTTP status"},
        "detail": {"type": "string", "description": "what went wrong this time, in words"},
        "errors": {"type": "array", "items": {"type": "object", "properties": {
            "loc": {"type": "array", "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]}},
            "msg": {"type": "string"}, "type": {"type": "string"}}}},
        "ok": {"type": "boolean", "description": "always false (as the command answers had it)"},
        "outcome": {"type": "string", "enum": ["refused", "timeout", "unavailable", "invalid"],
                    "description": "the command's outcome (its `status` before RFC 9457)"},
    },
    "required": ["type", "title", "status", "detail"],
    "additionalProperties": True,
}

DESCRIPTIONS = {
    400: "the request is not well-formed HTTP (e.g. a bad Content-Length)",
    401: "a bearer token is required (`WWW-Authenticate: Bearer`)",
    403: "refused for this party (e.g. a page of another origin)",
    404: "no such resource (or no such route: `type` " + NO_ROUTE + ")",
    409: "refused: the autopilot, the VSL node or a safety gate said no (`reasons`)",
    413: "the request body is too large",
    415: "a body that is not application/json",
    421: "a Host this ground station does not serve (DNS rebinding)",
    429: "too many wrong credentials from this address (`Retry-After`)",
    422: "the request is invalid (`errors`); nothing was sent",
    500: "a bug in the ground station (logged there)",
    503: "the device or the link behind it is not there",
    504: "the device did not answer in time",
}


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` entries for these statuses, each a problem document."""
    return {s: {"description": DESCRIPTIONS.get(s, "problem"),
                "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}}}
            for s in statuses}


# ------------------------------------------------------------------ handlers


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    """`HTTPException` raised by a route, a dependency (401) or the router (404, 405)."""
    detail = exc.detail
    errors = None
    if not isinstance(detail, str):
        errors = detail if isinstance(detail, list) else None
        detail = "; ".join(str(e.get("msg", e)) if isinstance(e, dict) else str(e)
                           for e in detail) if isinstance(detail, list) else str(detail)
    type_ = "about:blank"
    if exc.status_code == 404 and "endpoint" not in request.scope:
        # the router found no route: say which call this ground station does not have
        type_ = NO_ROUTE
        detail = f"this ground station has no route {request.method} {request.url.path}"
    elif exc.status_code == 405 and detail == "Method Not Allowed":
        allow = (exc.headers or {}).get("Allow", "")
        detail = f"{request.url.path} does not take {request.method}" + (f" (only {allow})" if allow else "")
    return problem_response(exc.status_code, detail=detail, errors=errors,
                            headers=dict(exc.headers) if exc.headers else None, type_=type_)


async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
    """A bad body, query or path parameter: 422 in the one shape, the input not echoed."""
    detail, errors = validation_errors(exc.errors())
    return invalid_response(detail, errors)


async def _bug(request: Request, exc: Exception) -> JSONResponse:
    """Anything a route did not expect: a 500 problem (the traceback goes to the log only)."""
    log.error("%s %s failed", request.method, request.url.path, exc_info=exc)
    return problem_response(500, detail=f"{request.method} {request.url.path}: internal error "
                            f"({type(exc).__name__}); the ground station's log has the details")


def install(app: FastAPI) -> None:
    """The exception handlers that make every error a problem document."""
    app.add_exception_handler(StarletteHTTPException, _http_error)  # type: ignore[arg-type]
    app.add_exception_handler(RequestValidationError, _invalid)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _bug)


# ------------------------------------------------------------------ OpenAPI


def _error_statuses(route: APIRoute, path: str, method: str) -> list[int]:
    """The error statuses this route can answer (besides what a route declared itself)."""
    out = {421, 500}  # the Host check (api/security.py) comes before any route
    if _checks_token(route, require_token):
        out.update({401, 429})
    d = route.dependant
    if d.path_params or d.query_params or d.body_params or d.header_params:
        out.add(422)
    if d.path_params or path.startswith("/docs/"):
        out.add(404)
    if method != "GET":
        # a command: refused, not answered, device missing; a body past the limit
        # api/security.py: a foreign Origin, a bad or too large body, a form's media type
        out.update({400, 403, 409, 413, 415, 422, 503, 504})
    elif path.startswith(("/api/sim", "/api/vehicle", "/api/replay", "/api/record")):
        out.add(503)  # a read of a device that is not there
    return sorted(out)


def document(app: FastAPI, extra: Callable[[dict[str, Any]], None] | None = None) -> None:
    """Make `app.openapi()` list every route's error statuses with the `Problem` schema.

    Args:
        app: the API.
        extra: a further step on the finished schema (e.g. the security scheme).
    """

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description,
                             routes=app.routes)
        comps = schema.setdefault("components", {}).setdefault("schemas", {})
        comps["Problem"] = PROBLEM_SCHEMA
        comps.pop("HTTPValidationError", None)
        comps.pop("ValidationError", None)
        for ctx in routing.iter_route_contexts(app.routes):
            route = ctx.original_route
            if not isinstance(route, APIRoute) or not route.include_in_schema:
                continue
            item = schema.get("paths", {}).get(ctx.path_format or route.path_format, {})
            for method in route.methods or ():
                op = item.get(method.lower())
                if op is None:
                    continue
                responses = op.setdefault("responses", {})
                for status, entry in problem_responses(*_error_statuses(route, ctx.path_format or route.path_format, method)).items():
                    key = str(status)
                    if key == "422" or key not in responses:
                        responses[key] = entry
                for key, entry in responses.items():
                    if key[:1] in "45":  # a route's own error entry: its words, the one schema
                        entry["content"] = problem_responses(int(key))[int(key)]["content"]
        if extra is not None:
            extra(schema)
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
