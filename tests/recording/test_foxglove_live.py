"""The live Foxglove server (`run --foxglove HOST:PORT`), spoken to as Foxglove does: the
foxglove.sdk.v1 WebSocket protocol (serverInfo, advertise, subscribe, binary message data)."""

from __future__ import annotations

import asyncio
import json
import struct
import time

import pytest
import websockets

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from tests.brokers import free_port
from tests.recording.foxglove_rules import check_schema

pytest.importorskip("foxglove", reason="foxglove-sdk (the foxglove extra) is not installed")


async def _recv_json(ws: websockets.ClientConnection, op: str) -> dict:
    while True:
        raw = await asyncio.wait_for(ws.recv(), 10)
        if isinstance(raw, str) and json.loads(raw)["op"] == op:
            return json.loads(raw)


async def test_live_server_advertises_readable_channels_and_streams_them() -> None:
    port = free_port()
    gs = GroundStation(Config(http="127.0.0.1:0", sections={"foxglove": {"live": f"127.0.0.1:{port}"}}),
                       services=["groundstation.recording"])
    await gs.start()
    try:
        assert gs.urls["foxglove"] == f"ws://127.0.0.1:{port}"
        gs.bus.publish("vsl/state", m.VslState(time.time(), 1.0, 0.5, 0, 0, 20.0, True, None, None))
        gs.bus.publish("vehicle/pose", m.VehiclePose(time.time(), (0.0, 0.0, 2.0), "mocap"))
        gs.bus.publish("mavlink/raw", m.MavlinkRaw(time.time(), "HEARTBEAT", b"\xfd\x09\x00"))
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                                      open_timeout=10) as ws:
            info = await _recv_json(ws, "serverInfo")
            assert info["name"] == "groundstation uav1"
            channels: dict[str, dict] = {}
            while not {"vsl/state", "/scene", "mavlink/raw"} <= set(channels):
                for c in (await _recv_json(ws, "advertise"))["channels"]:
                    channels[c["topic"]] = c
            for c in channels.values():
                assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
                check_schema(json.loads(c["schema"]), c["schemaName"])  # Foxglove keeps every channel
            assert channels["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            await ws.send(json.dumps({"op": "subscribe",
                                      "subscriptions": [{"id": 7, "channelId": channels["vsl/state"]["id"]}]}))
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                gs.bus.publish("vsl/state", m.VslState(time.time(), 1.0, 0.75, 0, 0, 20.0, True, None, None))
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(raw, bytes) and raw[0] == 1:
                    sub, _ = struct.unpack_from("<IQ", raw, 1)
                    assert sub == 7 and json.loads(raw[13:])["sigma"] == 0.75
                    break
            else:
                pytest.fail("no vsl/state message from the live server")
    finally:
        await gs.stop()
