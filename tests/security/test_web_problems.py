"""The API's one error shape (RFC 9457): what `problem_response` answers."""

from __future__ import annotations

import json

from groundstation.api.problems import PROBLEM_JSON, problem_response


def test_problem_response_has_the_rfc9457_members_and_media_type() -> None:
    r = problem_response(403, detail="foreign origin", headers={"Retry-After": "3"},
                         errors=[{"loc": ["header", "origin"], "msg": "foreign", "type": "x"}])
    body = json.loads(bytes(r.body))
    assert r.status_code == 403
    assert r.headers["content-type"] == PROBLEM_JSON
    assert r.headers["retry-after"] == "3"
    assert body == {"type": "about:blank", "title": "Forbidden", "status": 403,
                    "detail": "foreign origin",
                    "errors": [{"loc": ["header", "origin"], "msg": "foreign", "type": "x"}]}


def test_problem_response_without_errors_omits_them_and_keeps_extras() -> None:
    body = json.loads(bytes(problem_response(421, detail="d", id="c1").body))
    assert body["title"] == "Misdirected Request" and "errors" not in body and body["id"] == "c1"
