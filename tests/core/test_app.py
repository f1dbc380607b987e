import socket

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config, ConfigError
from tests.support.ports import free_port


async def test_state_snapshot_has_the_interfaces_minimum():
    gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}"), services=[])
    await gs.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            s = (await c.get("/api/state")).json()
            assert (await c.get("/docs")).status_code == 200
            health = (await c.get("/api/health")).json()
    finally:
        await gs.stop()
    assert s["vehicle"]["connected"] is False and s["vehicle"]["mode"] is None
    assert set(s["vehicle"]) >= {"connected", "mode", "armed", "attitude", "position"}
    assert set(s["vsl"]) >= {"sigma", "sigma_target", "moving", "tip"}
    assert set(s["vsl"]["tip"]) >= {"position", "alpha"}
    assert s["teleop"]["state"] == "disabled"
    assert set(s["links"]) >= {"mavlink", "leader", "licas", "vsl", "mqtt"}
    assert all(v["up"] is False for v in s["links"].values())
    assert s["alarms"] == []
    assert any(t["name"] == "http" for t in health["tasks"])


async def test_refuses_non_loopback_without_token():
    gs = GroundStation(Config(http=f"0.0.0.0:{free_port()}"), services=[])
    with pytest.raises(ConfigError, match="token"):
        await gs.start()
    await gs.stop()


async def test_busy_port_is_a_clear_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        gs = GroundStation(Config(http=f"127.0.0.1:{port}"), services=[])
        with pytest.raises(ConfigError, match="cannot listen"):
            await gs.start()
        await gs.stop()


async def test_bad_bodies_get_a_clean_422_even_with_nan():
    from fastapi import APIRouter
    from pydantic import BaseModel, Field

    class Body(BaseModel):
        sigma: float = Field(allow_inf_nan=False)

    router = APIRouter()
    seen = []

    @router.post("/api/test")
    async def post(body: Body) -> dict:
        seen.append(body)
        return {"ok": True}

    gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}"), services=[])
    gs.add_router(router)
    await gs.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            r = await c.post("/api/test", content=b'{"sigma": NaN, "x": Infinity}',
                             headers={"content-type": "application/json"})
            r2 = await c.post("/api/test", json={"sigma": "soft"})
    finally:
        await gs.stop()
    assert r.status_code == 422 and r.json()["outcome"] == "invalid"
    assert r2.status_code == 422 and "sigma" in r2.json()["detail"]
    assert seen == []


async def test_a_second_ground_station_on_the_same_port_and_loop_is_served():
    port = free_port()
    for _ in range(2):
        gs = GroundStation(Config(http=f"127.0.0.1:{port}"), services=[])
        await gs.start()
        try:
            async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=3) as c:
                assert (await c.get("/api/state")).status_code == 200
        finally:
            await gs.stop()
