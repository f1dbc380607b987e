"""Foxglove's Map panel (issue 22): a `/location` channel of `foxglove.LocationFix` from
GLOBAL_POSITION_INT, in recordings and live, and the shipped layout's Map panel following it."""

from __future__ import annotations

import asyncio
import json
import struct
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.recording.recorder import FOXGLOVE_SCHEMAS, LogWriter
from tests import ROOT
from tests.recording.foxglove_rules import check_schema
from tests.recording.test_foxglove import _channels, _conforms, recording
from tests.support.ports import free_tcp_port

__all__ = ["recording"]  # the module's 12 s `demo --record` fixture, used below


def test_the_location_fix_schema_is_one_foxglove_reads() -> None:
    fields = dict(check_schema(FOXGLOVE_SCHEMAS["foxglove.LocationFix"], "foxglove.LocationFix")
                  ["foxglove.LocationFix"])
    # what the Map panel reads (foxglove/schemas' LocationFix)
    assert fields["latitude"] == fields["longitude"] == fields["altitude"] == "float64"
    assert fields["position_covariance"] == "float64[]" and fields["position_covariance_type"] == "uint32"


def test_global_position_becomes_a_location_fix_and_bad_fixes_are_left_out(tmp_path: Path) -> None:
    path = tmp_path / "map.mcap"
    with LogWriter(path, tlog=None) as w:
        for i, (lat, lon) in enumerate([(55.7855, 12.5211), (55.78551, 12.52112), (float("nan"), 12.5),
                                        (91.0, 12.5), (55.7856, 12.5213)]):
            t = 1_800_000_000.0 + i
            w.write("vehicle/global_position", m.GlobalPosition(t, lat, lon, 13.0 + i, 3.0), int(t * 1e9))
    with open(path, "rb") as f:
        fixes = [(json.loads(msg.data), msg.log_time, sc.name if sc else "") for sc, ch, msg in make_reader(f).iter_messages()
                 if ch.topic == "/location"]
    assert [(d["latitude"], d["longitude"], d["altitude"]) for d, _, _ in fixes] == [
        (55.7855, 12.5211, 13.0), (55.78551, 12.52112, 14.0), (55.7856, 12.5213, 17.0)]
    for d, log_ns, schema_name in fixes:
        assert schema_name == "foxglove.LocationFix" and d["frame_id"] == "base_link"
        assert d["timestamp"] == {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000}
        assert d["position_covariance"] == [0.0] * 9 and d["position_covariance_type"] == 0  # UNKNOWN
        _conforms(d, FOXGLOVE_SCHEMAS["foxglove.LocationFix"], "/location")


async def test_live_server_streams_the_location_fix() -> None:
    pytest.importorskip("foxglove", reason="foxglove-sdk (the foxglove extra) is not installed")
    import websockets

    port = free_tcp_port()
    gs = GroundStation(Config(http="127.0.0.1:0", sections={"foxglove": {"live": f"127.0.0.1:{port}"}}),
                       services=["groundstation.recording"])
    await gs.start()
    try:
        gs.bus.publish("vehicle/global_position", m.GlobalPosition(time.time(), 55.7855, 12.5211, 13.0, 3.0))
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],  # type: ignore[list-item]
                                      open_timeout=10) as ws:
            channels: dict[str, dict[str, Any]] = {}
            deadline = time.monotonic() + 10
            while "/location" not in channels and time.monotonic() < deadline:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
                if msg.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in msg["channels"]})
            loc = channels["/location"]
            assert loc["schemaName"] == "foxglove.LocationFix" and loc["encoding"] == "json"
            check_schema(json.loads(loc["schema"]), loc["schemaName"])
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": loc["id"]}]}))
            while time.monotonic() < deadline + 10:
                gs.bus.publish("vehicle/global_position",
                               m.GlobalPosition(time.time(), 55.78561, 12.52131, 14.5, 4.5))
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if isinstance(raw, bytes) and raw[0] == 1:
                    sub, _ = struct.unpack_from("<IQ", raw, 1)
                    d = json.loads(raw[13:])
                    assert sub == 3 and (d["latitude"], d["longitude"], d["altitude"]) == (55.78561, 12.52131, 14.5)
                    break
            else:
                pytest.fail("no /location message from the live server")
    finally:
        await gs.stop()


@pytest.mark.slow
def test_a_real_recording_has_the_track_and_the_layout_maps_it(recording: Path) -> None:
    channels, counts, _ = _channels(recording)
    assert channels["/location"][0] == "foxglove.LocationFix" and counts["/location"] > 10
    with open(recording, "rb") as f:
        fixes = [json.loads(msg.data) for _, ch, msg in make_reader(f).iter_messages() if ch.topic == "/location"]
    # the simulator's home (sim/aircraft.py), a few metres around it
    assert all(abs(d["latitude"] - 55.7855) < 1e-3 and abs(d["longitude"] - 12.5211) < 1e-3 for d in fixes)
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    maps = {k: v for k, v in layout["configById"].items() if k.startswith("map!")}
    assert len(maps) == 1
    (panel,) = maps.values()
    assert panel["followTopic"] == "/location" and "/location" not in panel["disabledTopics"]

    def panels(node: Any) -> set[str]:
        return {node} if isinstance(node, str) else panels(node["first"]) | panels(node["second"])

    assert set(maps) <= panels(layout["layout"])  # placed, not only configured
