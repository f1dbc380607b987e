"""The recorder: API, file format (checked against the MCAP spec and the mcap package's own
reader), markers, rotation, and a `kill -9` that loses at most the last second."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx
import pytest
from mcap.reader import make_reader

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.bus import Bus
from groundstation.core.config import Config
from groundstation.recording.export import repair
from groundstation.recording.reader import LogError, LogReader
from groundstation.recording.recorder import Recorder, RecordSettings
from tests import ROOT


def att(i: int) -> m.Attitude:
    return m.Attitude(1000.0 + i, 0.01 * i, -0.02, 1.5, 0.0, 0.0, 0.0)


async def _until(cond, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


@pytest.fixture
async def gs(tmp_path):
    # the API records only inside the recordings folder: here the test's own
    g = GroundStation(Config(http="127.0.0.1:0", record=None, sections={"record": {"directory": str(tmp_path)}}),
                      services=["groundstation.recording"])
    await g.start()
    yield g
    await g.stop()


def client(g: GroundStation, **kw) -> httpx.AsyncClient:
    return httpx.AsyncClient(base_url=f"http://127.0.0.1:{g.http_port}", **kw)


async def test_api_records_every_topic_in_order_with_markers(gs, tmp_path):
    path = tmp_path / "flight.mcap"
    async with client(gs) as c:
        r = await c.post("/api/record/start", json={"path": str(path)})
        assert r.status_code == 200 and r.json()["recording"] is True
        assert (await c.post("/api/record/start", json={})).status_code == 409
        for i in range(300):
            gs.bus.publish("vehicle/attitude", att(i))
            gs.bus.publish("vehicle/pose", m.VehiclePose(1000.0 + i, (1.0, 2.0, 3.0 + i), "mocap"))
            gs.bus.publish("mavlink/raw", m.MavlinkRaw(1000.0 + i, "HEARTBEAT", bytes([0xFD, i % 256, 0])))
            gs.bus.publish("link/mavlink", m.LinkHealth(1000.0 + i, "mavlink", True, 0.01, 50.0, i))
            if i == 150:
                r = await c.post("/api/record/marker", json={"text": "pick-up"})
                assert r.status_code == 200 and r.json()["recording"] is True
        assert (await c.post("/api/record/marker", json={"text": ""})).status_code == 422
        assert (await c.post("/api/record/marker", json={"text": "x" * 501})).status_code == 422
        status = (await c.get("/api/record")).json()
        assert status["file"] == str(path) and status["dropped"] == 0
        state = (await c.get("/api/state")).json()
        assert state["record"]["recording"] is True
        stopped = (await c.post("/api/record/stop")).json()
        assert (await c.post("/api/record/stop")).status_code == 409
    assert stopped["recording"] is False and stopped["dropped"] == 0
    assert stopped["bytes"] == path.stat().st_size > 0

    recs = list(LogReader(path).messages())
    atts = [r for r in recs if r.topic == "vehicle/attitude"]
    assert [json.loads(r.data)["t"] for r in atts] == [1000.0 + i for i in range(300)]
    assert atts[0].schema == "groundstation.Attitude"
    raws = [json.loads(r.data) for r in recs if r.topic == "mavlink/raw"]
    assert raws[7]["data"] == base64.b64encode(bytes([0xFD, 7, 0])).decode() and len(raws) == 300
    times = [r.log_ns for r in recs]
    assert times == sorted(times)
    markers = [json.loads(r.data) for r in recs if r.topic == "marker"]
    assert [mk["text"] for mk in markers] == ["pick-up"]
    assert any(r.topic == "cmd/marker" for r in recs)  # the command itself is recorded too
    # the marker sits between the messages published before and after it
    i_marker = next(i for i, r in enumerate(recs) if r.topic == "marker")
    before = [json.loads(r.data)["t"] for r in recs[:i_marker] if r.topic == "vehicle/attitude"]
    assert before[-1] == 1150.0
    assert stopped["messages"] == len([r for r in recs if not r.topic.startswith("/")])

    # the mcap package's own (seeking, summary-based) reader opens it too, schemas included
    with open(path, "rb") as fh:  # noqa: ASYNC230 - a test reading a finished file
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        by_topic = {ch.topic: ch for ch in summary.channels.values()}
        ch = by_topic["/vehicle/attitude"]
        assert ch.message_encoding == "json"
        assert json.loads(summary.schemas[ch.schema_id].data) == m.json_schema(m.Attitude)
        assert summary.schemas[by_topic["/tf"].schema_id].name == "foxglove.FrameTransform"
        assert summary.schemas[by_topic["/pose/uav"].schema_id].name == "foxglove.PoseInFrame"
        assert summary.schemas[by_topic["/log"].schema_id].name == "foxglove.Log"
        n_att = sum(1 for _, c, _ in reader.iter_messages(topics=["/vehicle/attitude"]))
        assert n_att == 300
        tf = [json.loads(msg.data) for _, c, msg in reader.iter_messages(topics=["/tf"])]
    assert tf[5]["parent_frame_id"] == "map" and tf[5]["child_frame_id"] == "base_link"  # REP-105
    assert tf[5]["translation"] == {"x": 1.0, "y": 2.0, "z": 8.0}
    assert abs(sum(v * v for v in tf[5]["rotation"].values()) - 1.0) < 1e-9


def test_file_starts_and_ends_as_the_mcap_spec_says(tmp_path):
    from groundstation.recording.recorder import LogWriter

    path = tmp_path / "x.mcap"
    with LogWriter(path) as w:
        w.write("vehicle/attitude", att(1), 1_000_000_000)
    data = path.read_bytes()
    magic = bytes([0x89, 0x4D, 0x43, 0x41, 0x50, 0x30, 0x0D, 0x0A])  # "\x89MCAP0\r\n"
    # Header record: opcode 0x01, u64 length, then profile and library as u32-prefixed strings
    header = (b"\x01" + struct.pack("<Q", 4 + 13 + 4 + 13)
              + struct.pack("<I", 13) + b"groundstation" + struct.pack("<I", 13) + b"groundstation")
    assert data[:8] == magic and data[8:8 + len(header)] == header
    # Footer: opcode 0x02, length 20 (u64 summary start, u64 summary offset start, u32 crc), magic
    assert data[-8:] == magic
    footer = data[-8 - 29:-8]
    assert footer[0] == 0x02 and struct.unpack("<Q", footer[1:9])[0] == 20
    assert struct.unpack("<Q", footer[9:17])[0] > 0  # there is a summary section


async def test_rotation_by_size_keeps_everything_and_each_part_stands_alone(tmp_path):
    bus = Bus()
    rec = Recorder(bus, RecordSettings(max_bytes=8_000, flush_s=0.02, foxglove=False), {"vehicle": "uav9"})
    bus.publish("vsl/state", m.VslState(1.0, 1.0, 1.0, 4000, 4000, 30.0, False, None, None))
    await rec.start(str(tmp_path))  # a directory: auto-named files
    for i in range(3000):
        bus.publish("vehicle/attitude", att(i))
        if i % 100 == 0:
            await asyncio.sleep(0.03)
    status = await rec.stop()
    assert status["dropped"] == 0 and len(status["files"]) >= 2
    assert Path(status["files"][0]).name.startswith("uav9-")
    assert Path(status["files"][1]).name.endswith("-001.mcap")
    seen = []
    for f in status["files"]:
        r = LogReader(f)
        recs = list(r.messages())
        assert r.complete and r.truncated is None
        assert recs[0].topic == "vsl/state" or any(x.topic == "vsl/state" for x in recs[:3])
        seen += [json.loads(x.data)["t"] for x in recs if x.topic == "vehicle/attitude"]
    # a part repeats the last value of each topic at its start; nothing is missing
    assert sorted(set(seen)) == [1000.0 + i for i in range(3000)]
    assert status["bytes"] == sum(Path(f).stat().st_size for f in status["files"])  # noqa: ASYNC240


async def test_commands_need_the_token_and_bad_paths_are_refused(tmp_path):
    g = GroundStation(Config(http="127.0.0.1:0", token="t" * 20, sections={"record": {"directory": str(tmp_path)}}),
                      services=["groundstation.recording"])
    await g.start()
    try:
        async with client(g) as c:
            r = await c.post("/api/record/start", json={"path": str(tmp_path / "a.mcap")})
            assert r.status_code == 401 and not (tmp_path / "a.mcap").exists()
            assert (await c.get("/api/record")).status_code == 200
            hdr = {"Authorization": "Bearer " + "t" * 20}
            blocker = tmp_path / "file"
            blocker.write_text("x")
            r = await c.post("/api/record/start", json={"path": str(blocker)}, headers=hdr)
            assert r.status_code == 422 and "not a directory" in r.json()["detail"]
            # an existing file is never overwritten
            (tmp_path / "b.mcap").write_bytes(b"keep")
            r = await c.post("/api/record/start", json={"path": str(tmp_path / "b.mcap")}, headers=hdr)
            assert r.status_code == 200 and r.json()["file"] == str(tmp_path / "b-1.mcap")
            await c.post("/api/record/stop", headers=hdr)
        assert (tmp_path / "b.mcap").read_bytes() == b"keep"
    finally:
        await g.stop()


async def test_configured_path_records_from_start_and_stop_finishes_the_file(tmp_path):
    path = tmp_path / "auto.mcap"
    g = GroundStation(Config(http="127.0.0.1:0", record=str(path)), services=["groundstation.recording"])
    await g.start()
    await _until(lambda: path.exists())
    g.bus.publish("vehicle/attitude", att(1))
    await g.stop()
    r = LogReader(path)
    topics = {x.topic for x in r.messages()}
    assert r.complete and "vehicle/attitude" in topics and "task/recorder" in topics


CHILD = textwrap.dedent("""
    import asyncio, sys, time
    from groundstation.core import messages as m
    from groundstation.core.bus import Bus
    from groundstation.recording.recorder import Recorder, RecordSettings

    async def main():
        bus = Bus()
        rec = Recorder(bus, RecordSettings(flush_s=0.5))
        await rec.start(sys.argv[1])
        print("ready", flush=True)
        i = 0
        while True:
            t = time.time()
            bus.publish("vehicle/attitude", m.Attitude(t, 0.0, 0.0, float(i), 0.0, 0.0, 0.0))
            if i % 20 == 0:
                print(i, t, flush=True)
            i += 1
            await asyncio.sleep(0.002)

    asyncio.run(main())
""")


def test_kill_9_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE,
                            text=True, cwd=ROOT)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        start = time.monotonic()
        last_t = 0.0
        while time.monotonic() - start < 2.5:
            parts = proc.stdout.readline().split()
            last_t = float(parts[1])
        t_kill = time.time()  # the loss is measured from here, not from the last line we read
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
    reader = LogReader(path)
    ts = [json.loads(r.data)["t"] for r in reader.messages() if r.topic == "vehicle/attitude"]
    assert reader.truncated is not None and "interrupted" in reader.truncated and not reader.complete
    assert len(ts) > 100
    yaws = [json.loads(r.data)["yaw"] for r in LogReader(path).messages() if r.topic == "vehicle/attitude"]
    assert yaws == [float(i) for i in range(len(yaws))]  # contiguous up to the loss
    assert ts[-1] >= last_t - 1.0  # the child was publishing up to the kill
    lost = t_kill - ts[-1]
    print(f"\nRELIABILITY recorder kill -9: lost the last {lost:.2f} s (flush_s 0.5)")
    assert lost < 1.0, f"lost {lost:.2f} s before the kill"
    # strict mode makes the same file an error that says where
    with pytest.raises(LogError, match=r"at byte \d+"):
        list(LogReader(path, strict=True).messages())
    # the mcap package cannot read a file without a footer; the repaired copy it can
    fixed = tmp_path / "fixed.mcap"
    n, where = repair(path, fixed)
    assert where is not None and n >= len(ts)
    with open(fixed, "rb") as fh:
        got = [json.loads(msg.data)["t"] for _, c, msg in make_reader(fh).iter_messages()
               if c.topic == "/vehicle/attitude"]
    assert got == ts


async def test_an_unencodable_message_is_skipped_and_recording_goes_on(tmp_path):
    bus = Bus()
    rec = Recorder(bus, RecordSettings(flush_s=0.05))
    await rec.start(str(tmp_path / "odd.mcap"))
    bus.publish("marker", m.Marker(1.0, object()))  # type: ignore[arg-type]
    bus.publish("vehicle/attitude", att(1))
    status = await rec.stop()
    assert status["skipped"] == 1 and status["dropped"] == 0 and status["error"] is None
    assert [r.topic for r in LogReader(tmp_path / "odd.mcap").messages()] == ["vehicle/attitude"]


async def test_rotation_by_time(tmp_path):
    bus = Bus()
    rec = Recorder(bus, RecordSettings(max_s=0.2, flush_s=0.05, foxglove=False))
    await rec.start(str(tmp_path / "t.mcap"))
    for i in range(60):
        bus.publish("vehicle/attitude", att(i))
        await asyncio.sleep(0.01)
    status = await rec.stop()
    assert len(status["files"]) >= 2 and Path(status["files"][1]).name == "t-001.mcap"
    got = sorted({json.loads(r.data)["t"] for f in status["files"] for r in LogReader(f).messages()
                  if r.topic == "vehicle/attitude"})
    assert got == [1000.0 + i for i in range(60)]
