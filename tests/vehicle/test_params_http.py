"""The parameter routes (groundstation/vehicle/param_routes.py) over real HTTP and loopback UDP,
against the simulated autopilot and scripted ones (a slow list, a set never echoed)."""

from __future__ import annotations

import asyncio
from typing import Any

import httpx

from groundstation.devices.mavlink.link import mavlink
from groundstation.sim.aircraft import AircraftEndpoint
from tests.support.waiting import wait_until_async
from tests.vehicle.test_params import TABLE, ParamPeer
from tests.vehicle.test_vehicle import StandInModel, config, start_gs

PROBLEM = "application/problem+json"


async def test_list_read_and_set_over_http() -> None:
    gs, svc, port = await start_gs(config(token="s3cret"))
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05
    auth = {"Authorization": "Bearer s3cret"}
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=30) as c:
            r = await c.get("/api/vehicle/params")
            assert r.status_code == 503 and r.headers["content-type"] == PROBLEM  # no vehicle yet
            await ac.start()
            await wait_until_async(lambda: svc.connected, 5, "the simulated autopilot")
            # attack: a download the aircraft's link must carry, without the token; nothing is sent
            r = await c.get("/api/vehicle/params", params={"wait": 1})
            assert r.status_code == 401 and svc.params.fetches == 0
            r = await c.get("/api/vehicle/params/WPNAV_ACCEL")
            assert r.status_code == 401 and not svc.params.params
            r = await c.get("/api/vehicle/params", params={"wait": 10}, headers=auth)
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["complete"] and body["received"] == body["total"] == len(ac.params)
            by_name = {p["name"]: p for p in body["params"]}
            assert by_name["WPNAV_ACCEL"]["value"] == 250.0 and by_name["WPNAV_ACCEL"]["range"] == [50.0, 500.0]
            assert by_name["FRAME_CLASS"]["type"] == "INT8"

            r = await c.get("/api/vehicle/params/WPNAV_ACCEL")  # cached: an observer may read it
            assert r.status_code == 200 and r.json()["value"] == 250.0
            # a second download within 30 s: refused, the cache kept
            r = await c.get("/api/vehicle/params", params={"refresh": "true"}, headers=auth)
            assert r.status_code == 429 and int(r.headers["retry-after"]) > 20 and svc.params.fetches == 1
            # attack: no token; then a wrong one: nothing is sent, nothing changes
            r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": 100})
            assert r.status_code == 401
            r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": 100},
                            headers={"Authorization": "Bearer guess"})
            assert r.status_code == 401
            for bad in [{"value": 5000}, {"value": "fast"}, {}, {"value": 100, "extra": 1}]:
                r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json=bad, headers=auth)
                assert r.status_code == 422, (bad, r.text)
                assert r.headers["content-type"] == PROBLEM
            r = await c.put("/api/vehicle/params/FRAME_CLASS", json={"value": 1.5}, headers=auth)
            assert r.status_code == 422 and "integer" in r.json()["detail"]
            r = await c.put("/api/vehicle/params/NO_SUCH_PARAM", json={"value": 1}, headers=auth)
            assert r.status_code == 404 and r.json()["outcome"] == "unknown"
            r = await c.get("/api/vehicle/params/NO_SUCH_PARAM", headers=auth)
            assert r.status_code == 404
            assert ac.stats.get("param_set", 0) == 0 and ac.params["WPNAV_ACCEL"] == 250.0
            # positive control: the right token and a good value
            r = await c.put("/api/vehicle/params/wpnav_accel", json={"value": 125}, headers=auth)
            assert r.status_code == 200, r.text
            b = r.json()
            assert (b["ok"], b["name"], b["value"], b["previous"]) == (True, "WPNAV_ACCEL", 125.0, 250.0)
            assert ac.params["WPNAV_ACCEL"] == 125.0 and ac.stats["param_set"] == 1
            r = await c.get("/api/vehicle/params/WPNAV_ACCEL", params={"refresh": "true"}, headers=auth)
            assert r.json()["value"] == 125.0
    finally:
        await ac.stop()
        await gs.stop()


class SlowListPeer(ParamPeer):
    """Answers PARAM_REQUEST_LIST with the first half only; the rest come when read by index."""

    def _on(self, m: Any) -> None:
        if m.get_type() == "PARAM_REQUEST_LIST":
            self.drop = set(range(len(self.table) // 2, len(self.table)))
        super()._on(m)


async def test_the_list_answers_202_with_progress_then_200() -> None:
    gs, svc, port = await start_gs(config())
    peer = SlowListPeer(port, TABLE)
    await peer.start()
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=30) as c:
            r = await c.get("/api/vehicle/params")
            assert r.status_code == 202 and r.headers["retry-after"] == "1"
            assert r.json()["complete"] is False
            await wait_until_async(lambda: svc.params.received_count() > 0, 5, "the first values")
            r = await c.get("/api/vehicle/params")
            first = r.json()
            assert r.status_code == 202 and 0 < first["received"] < first["total"] == len(TABLE)
            r = await c.get("/api/vehicle/params", params={"wait": 20})
            assert r.status_code == 200 and r.json()["received"] == len(TABLE)
            assert sorted(set(peer.reads_by_index)) == list(range(len(TABLE) // 2, len(TABLE)))
    finally:
        await peer.stop()
        await gs.stop()


async def test_a_set_without_echo_is_504_and_an_other_echo_409() -> None:
    gs, svc, port = await start_gs(config())
    peer = ParamPeer(port, TABLE, echo_set="no")
    await peer.start()
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=30) as c:
            r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": 100})
            assert r.status_code == 504 and r.json()["outcome"] == "timeout"
            assert len(peer.sets) == svc.s.retries
            peer.echo_set = 300.0
            r = await c.put("/api/vehicle/params/WPNAV_ACCEL", json={"value": 100})
            assert r.status_code == 409 and r.json()["value"] == 300.0
            peer.link.send(peer.link.mav.param_value_encode(b"P_00", 7.0, mavlink.MAV_PARAM_TYPE_REAL32,
                                                            len(TABLE), 0))
            await wait_until_async(lambda: svc.params.get("P_00") == 7.0, 3, "an unasked PARAM_VALUE")
            r = await c.get("/api/vehicle/params/P_00")
            assert r.json()["value"] == 7.0  # the cache follows every PARAM_VALUE
    finally:
        await peer.stop()
        await gs.stop()


async def test_reads_from_the_aircraft_are_bounded() -> None:
    """Any page can send GETs: at most 4 reads by name in flight, the fifth is 429 at once."""
    gs, svc, port = await start_gs(config())
    peer = ParamPeer(port, TABLE)  # it never answers for names it does not have
    await peer.start()
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}", timeout=30) as c:
            slow = [asyncio.ensure_future(c.get(f"/api/vehicle/params/NOPE_{i}")) for i in range(4)]
            await wait_until_async(lambda: svc.params.reads_in_flight == 4, 5, "four reads under way")
            r = await c.get("/api/vehicle/params/NOPE_X")
            assert r.status_code == 429 and r.headers["retry-after"] == "1"
            assert [x.status_code for x in await asyncio.gather(*slow)] == [404] * 4
            assert svc.params.reads_in_flight == 0
            r = await c.get("/api/vehicle/params/P_03")  # positive control: a read goes through again
            assert r.status_code == 200 and r.json()["value"] == 3.0
    finally:
        await peer.stop()
        await gs.stop()
