"""Issue 23: a route that fails unexpectedly (a bug) answers 500 in the one error shape
(`application/problem+json`, RFC 9457), without its traceback or the exception's text, and the
client maps that real answer to a plain `GroundStationError` (no subclass: nothing to retry or fix
on the caller's side). The route is the test's own: the shipped ones have no known bug to call."""

from __future__ import annotations

from collections.abc import AsyncIterator

import httpx
import pytest
from fastapi import APIRouter

from groundstation.app import GroundStation
from groundstation.client import GroundStationError, Refused, connect
from groundstation.core.config import Config


@pytest.fixture
async def base() -> AsyncIterator[str]:
    r = APIRouter()

    @r.get("/api/test/bug")
    async def bug() -> dict[str, str]:
        raise KeyError("a-secret-from-the-internals")

    @r.get("/api/test/ok")
    async def ok() -> dict[str, str]:
        return {"answer": "fine"}

    gs = GroundStation(Config(http="127.0.0.1:0", mavlink="udpin:127.0.0.1:0"), services=[])
    gs.add_router(r)
    await gs.start()
    try:
        yield f"http://127.0.0.1:{gs.http_port}"
    finally:
        await gs.stop()


async def test_a_bug_is_a_500_problem_without_its_internals(base: str) -> None:
    async with httpx.AsyncClient(base_url=base) as c:
        good = await c.get("/api/test/ok")  # the control: the same router answers
        assert good.status_code == 200 and good.json() == {"answer": "fine"}
        r = await c.get("/api/test/bug")
    assert r.status_code == 500
    assert r.headers["content-type"].startswith("application/problem+json")
    doc = r.json()
    assert doc["status"] == 500 and doc["title"] == "Internal Server Error" and doc["type"]
    assert "KeyError" in doc["detail"] and "/api/test/bug" in doc["detail"]
    assert "a-secret-from-the-internals" not in r.text and "Traceback" not in r.text


async def test_the_client_maps_the_real_500_to_a_plain_ground_station_error(base: str) -> None:
    async with connect(base) as gs:
        assert await gs.request("GET", "/api/test/ok") == {"answer": "fine"}
        with pytest.raises(GroundStationError) as exc:
            await gs.request("GET", "/api/test/bug")
    assert type(exc.value) is GroundStationError and not isinstance(exc.value, Refused | TimeoutError)
    assert exc.value.status_code == 500 and exc.value.problem is not None
    assert exc.value.problem["status"] == 500 and "KeyError" in str(exc.value)
