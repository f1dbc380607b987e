"""The dashboard service: static files, `WS /ws` frames, latest-frame-wins, alarm ack."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import socket
import time

import httpx
import pytest
import websockets

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.dashboard.service import _Client

SERVICES = ["groundstation.dashboard"]


async def start_gs(**kw: object) -> GroundStation:
    sections = kw.pop("sections", {"web": {"rate_hz": 25.0}})
    gs = GroundStation(Config(http="127.0.0.1:0", sections=sections, **kw), services=SERVICES)  # type: ignore[arg-type]
    await gs.start()
    return gs


def ws_url(gs: GroundStation) -> str:
    return f"ws://127.0.0.1:{gs.http_port}/ws"


def http_url(gs: GroundStation) -> str:
    return f"http://127.0.0.1:{gs.http_port}"


async def recv_json(ws: websockets.ClientConnection, timeout_s: float = 3.0) -> dict:
    return json.loads(await asyncio.wait_for(ws.recv(), timeout_s))


async def next_frame(ws: websockets.ClientConnection, timeout_s: float = 3.0) -> dict:
    while True:
        msg = await recv_json(ws, timeout_s)
        if msg["type"] == "frame":
            return msg


def test_mailbox_keeps_only_the_latest_frame() -> None:
    c = _Client("x")
    c.offer("1")
    c.offer("2")
    c.offer("3")
    assert c.skipped == 2
    assert asyncio.run(c.take()) == "3"
    assert c.frame is None


async def test_frames_carry_the_snapshot_and_the_fast_series() -> None:
    gs = await start_gs()
    try:
        async with websockets.connect(ws_url(gs)) as ws:
            hello = await recv_json(ws)
            assert hello["type"] == "hello" and hello["vehicle_id"] == "uav1"
            await next_frame(ws)
            t = time.time()
            for i in range(5):
                gs.bus.publish("vehicle/attitude", m.Attitude(t + i * 0.02, 0.1 * i, -0.05, 1.0, 0, 0, 0))
            gs.bus.publish("tip/state", m.TipState(t, (0.5, 0.0, 0.4), (0.2, -0.1)))
            gs.bus.publish("vsl/state", m.VslState(t, 1.0, 0.3, 1200, 4000, 19.5, True, None, "c1"))
            # a NaN anywhere must still give valid JSON (JSON.parse rejects NaN)
            gs.bus.publish("vehicle/battery", m.Battery(t, math.nan, 3.0, 50.0))
            got: dict[str, list] = {"att": [], "tip": [], "vsl": []}
            frame: dict = {}
            deadline = time.monotonic() + 3.0
            while (len(got["att"]) < 5 or not got["tip"] or not got["vsl"]) and time.monotonic() < deadline:
                frame = await next_frame(ws)
                for k in got:
                    got[k] += frame["series"][k]
    finally:
        await gs.stop()
    assert [round(r[1], 3) for r in got["att"]] == [0.0, 0.1, 0.2, 0.3, 0.4]
    assert got["tip"][0][1:] == [0.5, 0.0, 0.4, 0.2, -0.1]
    assert got["vsl"][0][1:] == [1.0, 0.3, 19.5]
    s = frame["state"]
    assert s["vsl"]["sigma"] == 0.3 and s["vsl"]["sigma_target"] == 1.0
    assert s["vehicle"]["battery"]["voltage_v"] is None
    assert set(s["links"]) >= {"mavlink", "leader", "licas", "vsl", "mqtt"}


async def test_frame_rate_is_what_was_configured() -> None:
    gs = await start_gs(sections={"web": {"rate_hz": 25.0}})
    try:
        async with websockets.connect(ws_url(gs)) as ws:
            first = await next_frame(ws)
            t0 = time.monotonic()
            n = 0
            while time.monotonic() - t0 < 2.0:
                last = await next_frame(ws)
                n += 1
    finally:
        await gs.stop()
    rate = n / (time.monotonic() - t0)
    # never faster than configured (the promise; a loaded machine can only make it slower), and
    # this client got every frame the station built (nothing skipped for a reader keeping up)
    assert first["rate_hz"] == 25.0 and 5.0 <= rate <= 27.0, rate
    assert last["seq"] - first["seq"] <= n + 2, (first["seq"], last["seq"], n)


async def _stalled_ws_client(port: int) -> asyncio.StreamWriter:
    """A WebSocket client that completes the handshake and then never reads a byte."""
    # limit=1024: the stream stops reading from the socket once 2 KiB are buffered
    reader, writer = await asyncio.open_connection("127.0.0.1", port, limit=1024)
    sock = writer.get_extra_info("socket")
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # and the kernel soon fills up too
    key = base64.b64encode(os.urandom(16)).decode()
    writer.write((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    status = await asyncio.wait_for(reader.readline(), 3.0)
    assert b"101" in status  # the handshake answer, then silence from our side
    return writer


async def test_a_stalled_client_does_not_slow_a_fast_one() -> None:
    gs = await start_gs(sections={"web": {"rate_hz": 25.0, "send_timeout_s": 1.5}})
    dash = gs.services["dashboard"]
    stalled = await _stalled_ws_client(gs.http_port)
    # big frames, so the stalled client's socket buffers fill within a fraction of a second
    for i in range(50):
        gs.alarms.raise_(f"test.{i}", "warning", "test", "x" * 1000)
    try:
        async with websockets.connect(ws_url(gs), max_size=None) as ws:
            first = await next_frame(ws)
            t0 = time.monotonic()
            n = 0
            while time.monotonic() - t0 < 2.5:
                last = await next_frame(ws)
                n += 1
            built = last["seq"] - first["seq"]  # frames the station built meanwhile
            # the stalled one is dropped after send_timeout_s; the fast one (still reading) stays
            deadline = time.monotonic() + 3.0
            while len(dash.clients) > 1 and time.monotonic() < deadline:
                await next_frame(ws)
            remaining = len(dash.clients)
    finally:
        stalled.close()
        await gs.stop()
    # the fast client got (nearly) every frame built, whatever the stalled one did: load on
    # this machine slows both alike, a stalled client holding up the fan-out would not
    assert built > 5 and n >= 0.8 * built, (n, built)
    assert remaining == 1


async def test_static_files_and_no_escape_from_web_dir() -> None:
    gs = await start_gs()
    try:
        async with httpx.AsyncClient(base_url=http_url(gs)) as c:
            page = await c.get("/")
            js = await c.get("/web/app.js")
            uplot = await c.get("/web/vendor/uPlot.iife.min.js")
            css = await c.get("/web/vendor/uPlot.min.css")
            missing = await c.get("/web/nope.js")
            escape = await c.get("/web/%2e%2e/pyproject.toml")
            escape2 = await c.get("/web/..%2F..%2Fetc%2Fpasswd")
    finally:
        await gs.stop()
    assert page.status_code == 200 and "ARMS STOP" in page.text
    assert "http://" not in page.text and "https://" not in page.text  # no CDN: works offline
    assert js.status_code == 200 and "WebSocket" in js.text
    assert uplot.status_code == 200 and "uPlot" in uplot.text
    assert css.status_code == 200
    assert missing.status_code == 404
    assert escape.status_code == 404 and escape2.status_code == 404


async def test_alarm_ack_route() -> None:
    gs = await start_gs()
    gs.alarms.raise_("vsl.fault", "critical", "vsl", "motor stalled")
    gs.alarms.raise_("mocap.lost", "warning", "mocap", "mocap link down")
    try:
        async with httpx.AsyncClient(base_url=http_url(gs)) as c:
            one = await c.post("/api/alarms/ack", json={"id": "vsl.fault"})
            after_one = {a["id"]: a["acked"] for a in (await c.get("/api/state")).json()["alarms"]}
            unknown = await c.post("/api/alarms/ack", json={"id": "no.such"})
            bad = await c.post("/api/alarms/ack", json={"alarm": 3})
            empty = await c.post("/api/alarms/ack", json={"id": ""})
            after_bad = {a["id"]: a["acked"] for a in (await c.get("/api/state")).json()["alarms"]}
            every = await c.post("/api/alarms/ack", json={"id": "*"})
            after_all = {a["id"]: a["acked"] for a in (await c.get("/api/state")).json()["alarms"]}
    finally:
        await gs.stop()
    assert one.status_code == 200 and one.json()["ok"] is True
    assert after_one == {"vsl.fault": True, "mocap.lost": False}
    assert unknown.status_code == 422 and "no.such" in unknown.json()["detail"]
    assert bad.status_code == 422 and empty.status_code == 422
    assert after_bad == after_one
    assert every.status_code == 200 and after_all == {"vsl.fault": True, "mocap.lost": True}


async def test_websocket_is_closed_on_shutdown() -> None:
    gs = await start_gs()
    async with websockets.connect(ws_url(gs)) as ws:
        await next_frame(ws)
        await gs.stop()
        with pytest.raises(websockets.ConnectionClosed):
            for _ in range(200):
                await asyncio.wait_for(ws.recv(), 3.0)
    assert gs.services["dashboard"].clients == set()


async def test_meta_serves_the_links_and_the_joint_limits_the_page_shows() -> None:
    gs = await start_gs(sections={"web": {"rate_hz": 25.0},
                                  "teleop": {"left_max_deg": [80.0, 90.0, 90.0, 150.0]}})
    try:
        async with httpx.AsyncClient(base_url=http_url(gs)) as c:
            meta = (await c.get("/api/meta")).json()
            js = (await c.get("/web/app.js")).text
    finally:
        await gs.stop()
    assert [lk["name"] for lk in meta["links"]] == ["mavlink", "leader", "licas", "vsl", "mqtt", "mocap"]
    assert {"name": "vsl", "label": "VSL node"} in meta["links"]
    # the [teleop] table's limits, as the relay clips them (INTERFACES: LiCAS A1)
    assert meta["joint_limits_deg"]["L"] == [[-90.0, 80.0], [-20.0, 90.0], [-90.0, 90.0], [-150.0, 150.0]]
    assert meta["joint_limits_deg"]["R"][1] == [-90.0, 20.0]
    # and the page no longer carries its own copy
    assert "-150, 150" not in js and '"VSL node"' not in js and "/api/meta" in js
