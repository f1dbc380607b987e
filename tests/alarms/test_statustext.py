"""STATUSTEXT by severity and the reassembly of MAVLink 2 chunks (devices/mavlink/statustext.py,
vehicle/statuslog.py), with frames written byte by byte from the MAVLink 2 spec, not our encoder.

The wire format (mavlink.io/en/guide/serialization.html): STX 0xFD, payload length, incompat
flags, compat flags, sequence, system id, component id, 3-byte little-endian message id, the
payload with its trailing zero bytes cut, then the CRC-16/MCRF4XX (X.25) of everything after STX
plus the message's CRC_EXTRA byte. STATUSTEXT (id 253, CRC_EXTRA 83): severity uint8, text
char[50], then the extensions id uint16 and chunk_seq uint8. HEARTBEAT (id 0, CRC_EXTRA 50):
custom_mode uint32, type, autopilot, base_mode, system_status, mavlink_version.
"""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import StatusText
from groundstation.devices.mavlink.statustext import StatusTextAssembler
from tests.support.waiting import wait_until_async

EMERGENCY, ALERT, CRITICAL, ERROR, WARNING, NOTICE, INFO, DEBUG = range(8)


def x25(data: bytes) -> int:
    """CRC-16/MCRF4XX as the MAVLink spec writes it (crc_accumulate)."""
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame(seq: int, msgid: int, crc_extra: int, payload: bytes, sysid: int = 1, compid: int = 1) -> bytes:
    payload = payload.rstrip(b"\x00") or b"\x00"  # MAVLink 2 payload truncation
    body = bytes([len(payload), 0, 0, seq & 0xFF, sysid, compid]) + msgid.to_bytes(3, "little") + payload
    return b"\xfd" + body + struct.pack("<H", x25(body + bytes([crc_extra])))


def heartbeat(seq: int) -> bytes:
    # QUADROTOR (2), ARDUPILOTMEGA (3), base_mode 81 (custom mode, stabilize, safety), STANDBY (3)
    return frame(seq, 0, 50, struct.pack("<IBBBBB", 0, 2, 3, 81, 3, 3))


def statustext(seq: int, severity: int, text: bytes, text_id: int = 0, chunk_seq: int = 0) -> bytes:
    assert len(text) <= 50
    return frame(seq, 253, 83, struct.pack("<B50sHB", severity, text, text_id, chunk_seq))


def test_the_frames_are_the_spec_s() -> None:
    # the spec's check value for CRC-16/MCRF4XX ("123456789" -> 0x6F91)
    assert x25(b"123456789") == 0x6F91
    # a frame's layout: the payload after the 10-byte header, cut at its last non-zero byte
    f = statustext(7, INFO, b"Hi")
    assert f[:10] == bytes([0xFD, 3, 0, 0, 7, 1, 1, 253, 0, 0]) and f[10:13] == b"\x06Hi"
    # the extension fields sit after the 50 text bytes, little-endian
    f = statustext(0, INFO, b"x" * 50, text_id=0x0102, chunk_seq=3)
    assert f[1] == 54 and f[10 + 51:10 + 54] == bytes([0x02, 0x01, 3])


# ------------------------------------------------------------------ the assembler


def test_chunks_are_reassembled_in_any_order() -> None:
    a = StatusTextAssembler(timeout_s=1.0)
    first, second = b"A" * 50, b"B" * 50
    assert a.feed(CRITICAL, second.decode(), 5, 1, now=0.0) == []
    assert a.feed(CRITICAL, "tail", 5, 2, now=0.1) == []  # last (shorter than 50), chunk 0 missing
    out = a.feed(CRITICAL, first.decode(), 5, 0, now=0.2)
    assert [(t.severity, t.text, t.chunks, t.complete) for t in out] == [
        (CRITICAL, "A" * 50 + "B" * 50 + "tail", 3, True)]
    # id 0: whole at once, even at exactly 50 characters
    assert [t.text for t in a.feed(INFO, "C" * 50, 0, 0, now=0.3)] == ["C" * 50]


def test_a_lost_chunk_gives_the_text_as_far_as_it_got() -> None:
    a = StatusTextAssembler(timeout_s=1.0)
    assert a.feed(WARNING, "D" * 50, 9, 0, now=0.0) == []
    assert a.expire(0.5) == []
    out = a.expire(1.0)
    assert len(out) == 1 and out[0].text == "D" * 50 + "..." and not out[0].complete
    # a middle chunk lost: its place is marked
    a.feed(WARNING, "E" * 50, 10, 0, now=2.0)
    a.feed(WARNING, "end", 10, 2, now=2.0)
    out = a.expire(3.0)
    assert out[0].text == "E" * 50 + "...end"


def test_bad_chunks_are_counted_and_change_nothing() -> None:
    a = StatusTextAssembler(timeout_s=1.0, max_pending=2)
    a.feed(ERROR, "F" * 50, 1, 0, now=0.0)
    assert a.feed(ERROR, "G" * 50, 1, 0, now=0.0) == [] and a.dropped == 1  # a duplicate
    assert a.feed(ERROR, "x", 1, 200, now=0.0) == [] and a.dropped == 2  # past MAX_CHUNKS
    assert a.feed("not a number", "x", 1, 1) == [] and a.dropped == 3  # type: ignore[arg-type]
    out = a.feed(ERROR, "end", 1, 1, now=0.1)
    assert [t.text for t in out] == ["F" * 50 + "end"]
    # more texts in flight than it keeps: the oldest is let out, not lost
    a.feed(INFO, "H" * 50, 2, 0, now=1.0)
    a.feed(INFO, "I" * 50, 3, 0, now=1.1)
    out = a.feed(INFO, "J" * 50, 4, 0, now=1.2)
    assert [t.text for t in out] == ["H" * 50 + "..."]


# ------------------------------------------------------------------ through the ground station


@pytest.fixture
async def station() -> AsyncIterator[tuple[GroundStation, int]]:
    cfg = Config(mavlink="udpin:127.0.0.1:0", http="127.0.0.1:0",
                 sections={"mavlink": {"link_timeout_s": 2.0}, "links": {"grace_s": 0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 5)
    yield gs, svc.link.local_address[1]
    await gs.stop()


def _autopilot_texts(gs: GroundStation) -> list[str]:
    return [a.text for a in gs.alarms.listed() if a.source == "autopilot"]


async def test_statustext_by_severity_from_spec_bytes(station: tuple[GroundStation, int]) -> None:
    gs, port = station
    texts: list[StatusText] = []
    gs.bus.listen("vehicle/statustext", lambda t, m: texts.append(m))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(heartbeat(0), ("127.0.0.1", port))
        await wait_until_async(lambda: gs.services["vehicle"].connected, 5, "the autopilot found")
        long = (b"PreArm: Battery 1 below minimum arming voltage and this sentence runs on past fifty "
                b"characters")
        sent = [
            statustext(1, INFO, b"EKF3 IMU0 is using GPS"),
            statustext(2, NOTICE, b"GPS 1: detected u-blox"),
            statustext(3, DEBUG, b"debug: loop 400 Hz"),
            statustext(4, CRITICAL, long[:50], text_id=42, chunk_seq=0),
            statustext(5, CRITICAL, long[50:], text_id=42, chunk_seq=1),
            statustext(6, WARNING, b"Crash: Disarming"),
            statustext(7, EMERGENCY, b"Potential Thrust Loss (3)"),
        ]
        for f in sent:
            sock.sendto(f, ("127.0.0.1", port))
        await wait_until_async(lambda: len(texts) == 6, 5, "six whole texts")
    finally:
        sock.close()
    assert [(t.severity, t.text) for t in texts] == [
        (INFO, "EKF3 IMU0 is using GPS"), (NOTICE, "GPS 1: detected u-blox"),
        (DEBUG, "debug: loop 400 Hz"), (CRITICAL, long.decode()), (WARNING, "Crash: Disarming"),
        (EMERGENCY, "Potential Thrust Loss (3)")]
    alarms = {a.text: a.severity for a in gs.alarms.listed() if a.source == "autopilot"}
    # WARNING and worse are alarms, the chunked one as one alarm with its whole text
    assert alarms == {long.decode(): "critical", "Crash: Disarming": "warning",
                      "Potential Thrust Loss (3)": "critical"}
    # NOTICE and INFO go to the log panel (with the alarm-level texts); DEBUG does not
    log = gs.extras["autopilot_log"]()
    assert [(e["level"], e["text"]) for e in log["entries"]] == [
        ("info", "EKF3 IMU0 is using GPS"), ("notice", "GPS 1: detected u-blox"),
        ("critical", long.decode()), ("warning", "Crash: Disarming"),
        ("emergency", "Potential Thrust Loss (3)")]
    assert log["counts"]["debug"] == 1 and log["seq"] == 5
    # the same in /api/state, as the dashboard reads it
    import httpx
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
        state = (await c.get("/api/state")).json()
    assert [e["text"] for e in state["autopilot_log"]["entries"]][:2] == [
        "EKF3 IMU0 is using GPS", "GPS 1: detected u-blox"]
    assert not any("EKF3" in a["text"] or "u-blox" in a["text"] for a in state["alarms"])


async def test_a_statustext_with_a_lost_chunk_still_arrives(station: tuple[GroundStation, int]) -> None:
    gs, port = station
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(heartbeat(0), ("127.0.0.1", port))
        await wait_until_async(lambda: gs.services["vehicle"].connected, 5, "the autopilot found")
        sock.sendto(statustext(1, ERROR, b"K" * 50, text_id=3, chunk_seq=0), ("127.0.0.1", port))
        # chunk 1 never comes: after the assembler's timeout, the text is raised as far as it got
        await wait_until_async(lambda: any(t.startswith("K" * 50) for t in _autopilot_texts(gs)),
                               5, "the partial text as an alarm")
    finally:
        sock.close()
    assert _autopilot_texts(gs) == ["K" * 50 + "..."]


def test_the_recording_keeps_every_level_with_foxglove_log_levels(tmp_path: Any) -> None:
    from groundstation.recording.reader import LogReader
    from groundstation.recording.recorder import LogWriter

    path = tmp_path / "x.mcap"
    with LogWriter(path) as w:
        for sev in range(8):
            w.write("vehicle/statustext", StatusText(1000.0 + sev, sev, f"text {sev}"), 1_000_000_000 + sev)
    logs = [json.loads(r.data) for r in LogReader(path).messages() if r.topic == "/log"]
    # foxglove.Log: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
    assert [(lg["message"], lg["level"]) for lg in logs] == [
        ("text 0", 5), ("text 1", 5), ("text 2", 5), ("text 3", 4), ("text 4", 3), ("text 5", 2),
        ("text 6", 2), ("text 7", 1)]
    raw = [json.loads(r.data) for r in LogReader(path).messages() if r.topic == "vehicle/statustext"]
    assert [r["severity"] for r in raw] == list(range(8))  # DEBUG kept in the recording


async def test_prearm_failures_are_alarms_only_while_the_autopilot_repeats_them(
        station: tuple[GroundStation, int]) -> None:
    gs, port = station
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(heartbeat(0), ("127.0.0.1", port))
        await wait_until_async(lambda: gs.services["vehicle"].connected, 5, "the autopilot found")
        sock.sendto(statustext(1, CRITICAL, b"PreArm: EKF attitude is bad"), ("127.0.0.1", port))
        sock.sendto(statustext(2, CRITICAL, b"PreArm: Gyros inconsistent"), ("127.0.0.1", port))
        await wait_until_async(lambda: len(_autopilot_texts(gs)) == 2, 5, "two pre-arm alarms")
        assert all(a.active for a in gs.alarms.listed() if a.source == "autopilot")
        log = gs.services["autopilot_log"]
        # the gyros are fine again: only the EKF's text comes again
        key_gyro = next(a.id for a in gs.alarms.listed() if "Gyros" in a.text)
        log.prearm[key_gyro] -= 60.0
        sock.sendto(statustext(3, CRITICAL, b"PreArm: EKF attitude is bad"), ("127.0.0.1", port))
        sock.sendto(heartbeat(4), ("127.0.0.1", port))
        await wait_until_async(lambda: _autopilot_texts(gs) == ["PreArm: EKF attitude is bad"], 5,
                               "the gyro alarm put away, the EKF's still listed")
        log.expire(time.monotonic(), armed=True)  # armed: no pre-arm reason holds
        assert _autopilot_texts(gs) == []
    finally:
        sock.close()
