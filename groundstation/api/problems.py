"""The API's one error shape: RFC 9457 problem details (`application/problem+json`).

A refusal is `{"type", "title", "status", "detail"}` plus, where there is more than one reason,
`errors` (a list of `{"loc", "msg", "type"}`). `type` is `about:blank` unless a route names a
more specific problem; `title` is the short, fixed phrase of the status ("Forbidden"), `detail`
the sentence for this occurrence. Any extra members a route adds stay next to them.
"""

from __future__ import annotations

from http import HTTPStatus
from typing import Any

from fastapi.responses import JSONResponse

__all__ = ["PROBLEM_JSON", "problem_body", "problem_response"]

PROBLEM_JSON = "application/problem+json"


def _title(status: int) -> str:
    try:
        return HTTPStatus(status).phrase
    except ValueError:
        return "Error"


def problem_body(status: int, title: str = "", detail: str = "",
                 errors: list[dict[str, Any]] | None = None, type_: str = "about:blank",
                 **extra: Any) -> dict[str, Any]:
    """The problem document as a dict (for a raw ASGI answer or an embedded error)."""
    body: dict[str, Any] = {"type": type_, "title": title or _title(status), "status": status,
                            "detail": detail}
    if errors is not None:
        body["errors"] = errors
    body.update(extra)
    return body


def problem_response(status: int, title: str = "", detail: str = "",
                     errors: list[dict[str, Any]] | None = None,
                     headers: dict[str, str] | None = None, type_: str = "about:blank",
                     **extra: Any) -> JSONResponse:
    """The problem document as an HTTP answer, `Content-Type: application/problem+json`."""
    return JSONResponse(problem_body(status, title, detail, errors, type_, **extra),
                        status_code=status, headers=headers, media_type=PROBLEM_JSON)
