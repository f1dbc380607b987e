"""The `.tlog` beside each `.mcap` (issue 22): every MAVLink packet received from the vehicle,
in MAVProxy's format (big-endian u64 microseconds, then the packet), cut and closed with its
`.mcap`, and read back by pymavlink's own `mavutil.mavlink_connection(FILE.tlog)`."""

from __future__ import annotations

import asyncio
import json
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.core import messages as m
from groundstation.core.bus import Bus
from groundstation.recording.export import to_tlog
from groundstation.recording.reader import LogReader
from groundstation.recording.recorder import Recorder, RecordSettings
from groundstation.recording.tlog import tlog_beside
from tests.e2e.harness import GsProcess, Ports, Process, sim_args, wait_until


def encoder(sysid: int = 1, compid: int = 1) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    return mav


def packets(n: int) -> list[tuple[str, bytes]]:
    """`n` real MAVLink 2 packets of several types, as an autopilot sends them."""
    mav = encoder()
    out = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            msg = mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 4, 4)
        elif kind == 1:
            msg = mav.attitude_encode(i, 0.001 * i, -0.002 * i, 0.5, 0.0, 0.0, 0.0)
        else:
            msg = mav.statustext_encode(6, f"packet {i}".encode())
        out.append((msg.get_type(), msg.pack(mav)))
    return out


def read_tlog(path: str | Path) -> list[Any]:
    """Every message pymavlink reads from a tlog (BAD_DATA included, so a test sees them)."""
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    got = []
    while True:
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        got.append(msg)
    conn.close()
    return got


def check_part(mcap: str, tlog: str, exported: Path) -> list[Any]:
    """One part's .tlog against its .mcap: pymavlink reads it whole, each record's time is the
    MCAP's log time of the packet (microseconds), and it is `export --tlog` of the part less the
    state repeated at the part's start. Returns its messages."""
    msgs = read_tlog(tlog)  # may be empty: a part cut after the last packet
    assert not [x for x in msgs if x.get_type() == "BAD_DATA"]
    raw_in = [r for r in LogReader(mcap).messages(["mavlink/raw"]) if json.loads(r.data)["direction"] == "in"]
    blob = Path(tlog).read_bytes()
    assert not blob or struct.unpack(">Q", blob[:8])[0] in [r.log_ns // 1000 for r in raw_in]
    n = to_tlog(mcap, str(exported))
    assert exported.read_bytes().endswith(blob) and n - len(msgs) <= 1, (n, len(msgs))
    return msgs


async def test_a_tlog_beside_each_mcap_holds_every_received_packet_once(tmp_path: Path) -> None:
    bus = Bus()
    # received before the recording: the state at the start of the .mcap, not in the .tlog
    before = packets(1)[0]
    bus.publish("mavlink/raw", m.MavlinkRaw(time.time(), before[0], before[1]))
    rec = Recorder(bus, RecordSettings(max_s=0.3, flush_s=0.05, foxglove=False), {"vehicle": "tl"})
    status = await rec.start(str(tmp_path / "flight.mcap"))
    assert status["tlogs"] == [str(tmp_path / "flight.tlog")]
    sent = packets(300)
    out = encoder(254, 190)
    for i, (kind, data) in enumerate(sent):
        bus.publish("mavlink/raw", m.MavlinkRaw(time.time(), kind, data))
        if i % 10 == 0:
            # what we send the vehicle ("out") is in the .mcap, not in the .tlog of received packets
            cmd = out.command_long_encode(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 1, 0, 0, 0, 0, 0, 0)
            bus.publish("mavlink/raw", m.MavlinkRaw(time.time(), "COMMAND_LONG", cmd.pack(out), "out"))
            await asyncio.sleep(0.02)
    status = await rec.stop()
    files, tlogs = status["files"], status["tlogs"]
    assert len(files) >= 2, status  # cut by max_s: each part has its own .tlog
    assert tlogs == [str(tlog_beside(f)) for f in files]
    assert Path(tlogs[1]).name == "flight-001.tlog"

    got: list[Any] = []
    for mcap, tlog in zip(files, tlogs, strict=True):
        got += check_part(mcap, tlog, tmp_path / "exported.tlog")
    assert len(got) == len(sent), (len(got), len(sent))
    assert [x.get_msgbuf() for x in got] == [d for _, d in sent]
    assert [x.get_type() for x in got] == [k for k, _ in sent]
    assert all(x.get_srcSystem() == 1 for x in got)
    stamps = [x._timestamp for x in got]
    assert stamps == sorted(stamps) and stamps[0] > 1.7e9  # Unix seconds, in order


async def test_off_in_the_config_and_a_tlog_never_overwritten(tmp_path: Path) -> None:
    bus = Bus()
    rec = Recorder(bus, RecordSettings(tlog=False, flush_s=0.05))
    status = await rec.start(str(tmp_path / "a.mcap"))
    bus.publish("mavlink/raw", m.MavlinkRaw(time.time(), *packets(1)[0]))
    status = await rec.stop()
    assert status["tlogs"] == [] and not (tmp_path / "a.tlog").exists()
    # a .tlog already there (an export, another tool's log) keeps its contents: a new name is chosen
    (tmp_path / "b.tlog").write_bytes(b"theirs")
    rec = Recorder(bus, RecordSettings(flush_s=0.05))
    status = await rec.start(str(tmp_path / "b.mcap"))
    await rec.stop()
    assert status["file"] == str(tmp_path / "b-1.mcap") and status["tlogs"] == [str(tmp_path / "b-1.tlog")]
    assert (tmp_path / "b.tlog").read_bytes() == b"theirs"


def test_a_tlog_cut_mid_packet_reads_up_to_the_cut(tmp_path: Path) -> None:
    # the format has no index: a flight cut short (kill -9, power) loses only the torn packet
    blob = b"".join(struct.pack(">Q", 1_800_000_000_000_000 + i) + d for i, (_, d) in enumerate(packets(10)))
    path = tmp_path / "cut.tlog"
    path.write_bytes(blob[:-5])
    msgs = [x for x in read_tlog(path) if x.get_type() != "BAD_DATA"]
    assert len(msgs) == 9


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_run_record_writes_a_tlog_pymavlink_reads_whole(tmp_path: Path) -> None:
    p = Ports()
    v = "tlg"
    rec_dir = tmp_path / "rec"
    gs = GsProcess(p, tmp_path, vehicle=v, extra=["--record", str(rec_dir)]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none"]), tmp_path / "sim.log").start()
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle")
        wait_until(lambda: gs.state()["record"]["messages"] > 2000, 60, "a few seconds of flight recorded")
        files = gs.state()["record"]
    finally:
        sim.stop()
        assert gs.stop() == 0, gs.output()[-3000:]
    mcap, tlog = Path(files["files"][0]), Path(files["tlogs"][0])
    assert tlog == mcap.with_suffix(".tlog") and tlog.parent == rec_dir
    msgs = read_tlog(tlog)
    assert not [x for x in msgs if x.get_type() == "BAD_DATA"]
    received = [r for r in LogReader(mcap).messages(["mavlink/raw"]) if json.loads(r.data)["direction"] == "in"]
    # every packet the ground station received while recording (the .mcap's, less the one it
    # repeated as the state at the start), in the order received
    assert len(msgs) in (len(received), len(received) - 1), (len(msgs), len(received))
    assert len(msgs) > 200
    kinds = {x.get_type() for x in msgs}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT", "VFR_HUD"} <= kinds, kinds
    assert [x.get_msgbuf() for x in msgs] == [_packet(r) for r in received][-len(msgs):]
    # and pymavlink's own command-line tool, as a MAVLink user runs it on a tlog
    dump = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "ATTITUDE",
                           "--format", "json", str(tlog)], capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0, dump.stderr[-2000:]
    rows = [json.loads(line) for line in dump.stdout.splitlines() if line.startswith("{")]
    assert len(rows) == sum(1 for x in msgs if x.get_type() == "ATTITUDE") > 50
    assert all(r["meta"]["type"] == "ATTITUDE" and r["meta"]["timestamp"] > 1.7e9 for r in rows)


def _packet(rec: Any) -> bytes:
    d = json.loads(rec.data)
    return m.decode_bytes(d["data"], "base64")
