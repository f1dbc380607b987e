"""One HTTP contract: every error a real `groundstation run` answers is an RFC 9457 problem
(`application/problem+json` with `type`, `title`, `status`, `detail`), 401, 404, 405, 413, 422
and 503 alike; the command refusals keep `detail` and `ok: false` and carry their old word in
`outcome`; successes keep their shapes; the OpenAPI schema lists each route's error statuses
with the one Problem schema. (409 and 504 come from a vehicle: tests/client/test_mavsdk_shape.py.)"""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from groundstation.api.errors import NO_ROUTE
from tests.support.procs import GsProcess, Ports, Process
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

TOKEN = "problem-token-0123456789abcdef"


def call(method: str, url: str, body: bytes | None = None,
         headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], Any]:
    """(status, headers, JSON body) of one request, errors included."""
    req = urllib.request.Request(url, data=body, method=method, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=15) as r:
            return r.status, dict(r.headers), json.loads(r.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), json.loads(e.read() or b"null")


def assert_problem(status: int, headers: dict[str, str], body: Any, code: int) -> None:
    assert status == code, (status, body)
    assert headers.get("content-type", "").startswith("application/problem+json"), headers
    assert isinstance(body, dict), body
    assert body["status"] == code and isinstance(body["title"], str) and body["title"]
    assert isinstance(body["type"], str) and isinstance(body["detail"], str) and body["detail"]


@pytest.fixture(scope="module")
def gs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    tmp = tmp_path_factory.mktemp("problems")
    token = tmp / "token"
    token.write_text(TOKEN)
    # with a token configured (enforced on loopback too) 401 is reachable
    g = GsProcess(Ports(), tmp, vehicle="pj", extra=["--token-file", str(token)])
    Process.start(g)  # the process only: GsProcess.start reads /api/state without the token

    def up() -> bool:
        try:
            return call("GET", g.base + "/api/state", headers=AUTH)[0] == 200
        except OSError:
            return False

    try:
        wait_until(up, 60, "the ground station's API")
        yield g
    finally:
        g.stop()


AUTH = {"Authorization": f"Bearer {TOKEN}"}
JSON = {"Content-Type": "application/json"}


def test_no_route_is_a_problem_that_names_the_call(gs: GsProcess) -> None:
    st, h, body = call("GET", gs.base + "/api/vehicle/armm", headers=AUTH)
    assert_problem(st, h, body, 404)
    assert body["type"] == NO_ROUTE and "/api/vehicle/armm" in body["detail"]
    # a resource that is not there is a 404 too, but not "no route"
    st, h, body = call("GET", gs.base + "/api/operations/0123456789abcdef", headers=AUTH)
    assert_problem(st, h, body, 404)
    assert body["type"] == "about:blank" and "no operation" in body["detail"]


def test_wrong_method_is_a_problem_with_allow(gs: GsProcess) -> None:
    st, h, body = call("DELETE", gs.base + "/api/vehicle/arm", headers=AUTH)
    assert_problem(st, h, body, 405)
    assert "POST" in h.get("allow", "") and "DELETE" in body["detail"]


def test_missing_token_is_a_problem_and_changes_nothing(gs: GsProcess) -> None:
    before = call("GET", gs.base + "/api/state", headers=AUTH)[2]["teleop"]["state"]
    st, h, body = call("POST", gs.base + "/api/estop", b"{}", JSON)
    assert_problem(st, h, body, 401)
    assert h.get("www-authenticate") == "Bearer"
    st, h, body = call("POST", gs.base + "/api/teleop/enable", b"{}",
                       {**JSON, "Authorization": "Bearer wrong"})
    assert_problem(st, h, body, 401)
    assert call("GET", gs.base + "/api/state", headers=AUTH)[2]["teleop"]["state"] == before
    # positive control: with the token the same command is answered by the route, 2xx
    st, _, body = call("POST", gs.base + "/api/estop", b"{}", {**JSON, **AUTH})
    assert 200 <= st < 300 and body["ok"] is True and body["status"] == "accepted", body


def test_invalid_body_is_a_problem_with_errors_and_no_echo(gs: GsProcess) -> None:
    secret = "zz-not-echoed-zz"
    st, h, body = call("POST", gs.base + "/api/vehicle/mode",
                       json.dumps({"mode": 3, "extra": secret}).encode(), {**JSON, **AUTH})
    assert_problem(st, h, body, 422)
    assert body["ok"] is False and body["outcome"] == "invalid"
    assert {tuple(e["loc"]) for e in body["errors"]} >= {("body", "mode"), ("body", "extra")}
    assert secret not in json.dumps(body)
    # a value the service refuses is the same shape
    st, h, body = call("POST", gs.base + "/api/vehicle/kill", b"{}", {**JSON, **AUTH})
    assert_problem(st, h, body, 422)
    assert body["outcome"] == "invalid" and "confirm" in body["detail"] and body["errors"]


def test_body_too_large_is_a_problem(gs: GsProcess) -> None:
    big = json.dumps({"text": "x" * (80 * 1024)}).encode()
    st, h, body = call("POST", gs.base + "/api/record/marker", big, {**JSON, **AUTH})
    assert_problem(st, h, body, 413)


def test_no_vehicle_is_a_503_problem_with_the_old_members(gs: GsProcess) -> None:
    st, h, body = call("POST", gs.base + "/api/vehicle/arm", b"{}", {**JSON, **AUTH})
    assert_problem(st, h, body, 503)
    assert body["ok"] is False and body["outcome"] == "unavailable" and "vehicle" in body["detail"]
    # the operation form is refused the same way, in its result
    st, h, op = call("POST", gs.base + "/api/vehicle/land?operation=true", b"{}", {**JSON, **AUTH})
    assert st == 202 and h["location"] == f"/api/operations/{op['id']}", (st, op)


def test_openapi_lists_every_error_status_with_the_problem_schema(gs: GsProcess) -> None:
    st, _, schema = call("GET", gs.base + "/openapi.json")
    assert st == 200
    assert schema["components"]["schemas"]["Problem"]["required"] == ["type", "title", "status", "detail"]
    assert "bearer" in schema["components"]["securitySchemes"]
    seen = 0
    for path, item in schema["paths"].items():
        for method, op in item.items():
            errors = {k: v for k, v in op["responses"].items() if k[0] in "45"}
            assert "500" in errors and "421" in errors, (method, path, sorted(op["responses"]))
            for code, resp in errors.items():
                ref = resp["content"]["application/problem+json"]["schema"]["$ref"]
                assert ref == "#/components/schemas/Problem", (method, path, code)
            if method == "post":
                assert {"401", "409", "413", "422", "503", "504"} <= set(errors), (path, sorted(errors))
                assert op.get("security"), path
            seen += 1
    assert seen > 20
    takeoff = schema["paths"]["/api/vehicle/takeoff"]["post"]
    assert "202" in takeoff["responses"]
    assert any(p["name"] == "operation" for p in takeoff["parameters"])


def test_successes_keep_their_shapes(gs: GsProcess, tmp_path: Path) -> None:
    st, h, body = call("GET", gs.base + "/api/state", headers=AUTH)
    assert st == 200 and h["content-type"] == "application/json" and "vehicle" in body
    st, h, body = call("POST", gs.base + "/api/teleop/disable", b"{}", {**JSON, **AUTH})
    assert st == 200 and h["content-type"] == "application/json"
    assert body["ok"] is True and body["status"] == "accepted" and isinstance(body["detail"], str)


def test_an_operation_needs_the_token_like_any_command(gs: GsProcess) -> None:
    before = call("GET", gs.base + "/api/operations", headers=AUTH)[2]
    st, h, body = call("POST", gs.base + "/api/vehicle/takeoff?operation=true",
                       json.dumps({"alt_m": 2.0}).encode(), JSON)
    assert_problem(st, h, body, 401)
    st, h, body = call("GET", gs.base + "/api/operations")  # reading them needs it too
    assert_problem(st, h, body, 401)
    after = call("GET", gs.base + "/api/operations", headers=AUTH)[2]
    assert after == before  # nothing started
    # positive control: with the token it starts (and, with no vehicle, fails as the sync call would)
    st, h, op = call("POST", gs.base + "/api/vehicle/takeoff?operation=true",
                     json.dumps({"alt_m": 2.0}).encode(), {**JSON, **AUTH})
    assert st == 202 and h["location"] == op["location"]
    wait_until(lambda: call("GET", gs.base + op["location"], headers=AUTH)[2]["state"] == "failed", 15,
               "the operation to end")
    end = call("GET", gs.base + op["location"], headers=AUTH)[2]
    assert end["problem"]["status"] == 503 and end["problem"]["outcome"] == "unavailable"
