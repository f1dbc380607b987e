"""Every failure of the client is a `GroundStationError`, mapped from the API's problem documents.

| exception | when |
| --- | --- |
| `Refused` | 409: the autopilot, the VSL node or a safety gate said no (`reasons` has the autopilot's words) |
| `Timeout` (also a `TimeoutError`) | 504, or a wait that did not complete in time |
| `Unavailable` | 503: the device or the link behind it is not there; a service this ground station does not have |
| `NotFound` | 404: a resource that is not there (an unknown parameter, an operation id), or a mistyped path |
| `LinkLost` | the ground station does not answer, or a link a wait depends on went down |
| `AuthError` | 401: a token is needed; 403: this party (e.g. a foreign `Origin`) is refused; 429: too many wrong tokens from here |
| `InvalidRequest` (also a `ValueError`) | 422, 413/415 (a too large or non-JSON body), or a local check: nothing was sent |
| `GroundStationError` itself | any other status (421 a Host it does not serve, 500 a bug there) |
"""

from __future__ import annotations

from typing import Any

__all__ = ["GroundStationError", "Refused", "Timeout", "Unavailable", "NotFound", "LinkLost",
           "AuthError", "InvalidRequest", "error_for", "SERVICE_PATHS", "NO_ROUTE"]

# the problem `type` of a 404 for a path the ground station has no route for (api/errors.py)
NO_ROUTE = "urn:groundstation:problem:no-route"

# path prefix -> the service behind it: a "no route" 404 under one of these is a service this
# ground station does not have (e.g. no simulator control on a real aircraft's), not a typo
SERVICE_PATHS: dict[str, str] = {
    "/api/sim": "scenario control (simcontrol)", "/api/scheduler": "the stiffness scheduler",
    "/api/record": "the recorder", "/api/replay": "replay", "/api/vehicle/params": "parameters",
    "/api/vehicle/message_interval": "message rates", "/api/operations": "operations",
    "/api/vehicle": "the vehicle", "/api/vsl": "the VSL", "/api/teleop": "teleoperation",
    "/api/licas": "teleoperation", "/api/estop": "teleoperation", "/api/fleet": "the fleet view",
}


class GroundStationError(Exception):
    """Anything that went wrong talking to the ground station.

    Attributes:
        call: the request, e.g. "POST /api/vehicle/goto" (None for local waits).
        status_code: the HTTP status, if there was an answer.
        detail: the ground station's reason, as it said it.
        problem: the whole RFC 9457 problem document it answered (None without one).
        reasons: the autopilot's STATUSTEXTs around a refusal (`problem["reasons"]`), if any.
    """

    def __init__(self, message: str, *, call: str | None = None, status_code: int | None = None,
                 detail: Any = None, problem: dict[str, Any] | None = None) -> None:
        super().__init__(message)
        self.call = call
        self.status_code = status_code
        self.detail = detail
        self.problem = problem
        reasons = (problem or {}).get("reasons")
        self.reasons: list[str] = [str(r) for r in reasons] if isinstance(reasons, list) else []


class Refused(GroundStationError):
    """The command was refused (409): the autopilot, a pre-arm check or a safety gate said no."""


class Timeout(GroundStationError, TimeoutError):
    """No answer in time (504), or what a wait was waiting for did not happen in time."""


class Unavailable(GroundStationError):
    """The service or the link behind a command is not there (503), or not installed."""


class NotFound(GroundStationError):
    """404: no such resource (parameter, operation), or no such route (a mistyped path)."""


class LinkLost(GroundStationError):
    """The ground station is unreachable, or a link a wait depends on went down."""


class AuthError(GroundStationError):
    """The ground station wants a valid bearer token (401), refuses this party (403), or has
    seen too many wrong tokens from here (429, `Retry-After`)."""


class InvalidRequest(GroundStationError, ValueError):
    """A value was not acceptable (422; 413, 415 for the body itself; or checked here):
    nothing was sent to the vehicle."""


_BY_STATUS: dict[int, type[GroundStationError]] = {
    401: AuthError, 403: AuthError, 404: NotFound, 409: Refused,
    413: InvalidRequest, 415: InvalidRequest, 422: InvalidRequest, 429: AuthError,
    503: Unavailable, 504: Timeout,
}


def detail_text(detail: Any) -> str:
    """The words of a `detail` (a string, or FastAPI's list of validation errors)."""
    if isinstance(detail, list):
        parts = []
        for d in detail:
            if isinstance(d, dict):
                loc = ".".join(str(x) for x in d.get("loc", []) if x != "body")
                parts.append(f"{loc}: {d.get('msg', d)}" if loc else str(d.get("msg", d)))
            else:
                parts.append(str(d))
        return "; ".join(parts)
    return str(detail)


def _service_of(path: str) -> str | None:
    path = path.split("?", 1)[0]
    for prefix in sorted(SERVICE_PATHS, key=len, reverse=True):
        if path == prefix or path.startswith(prefix + "/"):
            return SERVICE_PATHS[prefix]
    return None


def error_for(call: str, path: str, status: int, body: Any, *, known_path: bool) -> GroundStationError:
    """The exception for an error answer.

    Args:
        call: e.g. "POST /api/vehicle/goto".
        path: the request's path.
        status: the HTTP status (>= 400).
        body: the decoded answer (a problem document, an older `{"detail"}`, or text).
        known_path: the client built the path itself (one of its own calls), so a "no route"
            404 means the service is not installed here rather than a mistyped path.
    """
    problem = body if isinstance(body, dict) else None
    detail: Any = problem.get("detail", problem) if problem is not None else body
    if status == 404 and problem is not None and (problem.get("type") == NO_ROUTE or
                                                  problem.get("detail") == "Not Found"):
        service = _service_of(path)
        if known_path and service is not None:
            return Unavailable(f"{call}: this ground station has no {service} (service not installed)",
                               call=call, status_code=404, detail=detail, problem=problem)
        return NotFound(f"{call}: 404 no such route on this ground station (a mistyped path?)",
                        call=call, status_code=404, detail=detail, problem=problem)
    cls = _BY_STATUS.get(status)
    if cls is None:
        cls = Unavailable if status in (502, 503) else GroundStationError
    return cls(f"{call}: {status} {detail_text(detail)}", call=call, status_code=status,
               detail=detail, problem=problem)
