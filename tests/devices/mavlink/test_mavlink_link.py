"""devices/mavlink_link.py and devices/mavlink_transport.py over real loopback sockets."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

import pytest

from groundstation.devices.mavlink.link import MavlinkLink, mavlink, mode_name, mode_number

# ------------------------------------------------------------------ hand-built frames (MAVLink 2 spec)


def crc_x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX as the MAVLink spec gives it (crc_accumulate)."""
    for b in data:
        tmp = (b ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def frame_v2(msg_id: int, payload: bytes, crc_extra: int, seq: int = 0, sysid: int = 1,
             compid: int = 1) -> bytes:
    header = bytes([0xFD, len(payload), 0, 0, seq, sysid, compid]) + struct.pack("<I", msg_id)[:3]
    crc = crc_x25(header[1:] + payload + bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc)


# HEARTBEAT (id 0, CRC_EXTRA 50): custom_mode u32, type, autopilot, base_mode, system_status,
# mavlink_version (u8 each). GUIDED (4), quadrotor (2), ArduPilot (3), armed + custom (209), active (4).
HB_PAYLOAD = struct.pack("<IBBBBB", 4, 2, 3, 209, 4, 3)
HB_FRAME = frame_v2(0, HB_PAYLOAD, 50)
# ATTITUDE (id 30, CRC_EXTRA 39): time_boot_ms u32, roll, pitch, yaw, p, q, r f32
ATT_FRAME = frame_v2(30, struct.pack("<I6f", 1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03), 39, seq=1)


async def wait_for(pred: Callable[[], Any], timeout_s: float = 3.0) -> None:
    """Wait until `pred()` holds (checked every 5 ms), or fail the test."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


# ------------------------------------------------------------------ parsing connection strings


def test_mode_names() -> None:
    assert mode_name(4) == "GUIDED" and mode_name(16) == "POSHOLD" and mode_name(17) == "BRAKE"
    assert mode_name(99) == "MODE(99)"
    assert mode_number("loiter") == 5 and mode_number("NOPE") is None


# ------------------------------------------------------------------ codec against hand-built bytes


def test_decodes_hand_built_frames_and_keeps_raw_bytes() -> None:
    got: list[Any] = []
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append)
    link.feed(HB_FRAME + ATT_FRAME)
    assert [m.get_type() for m in got] == ["HEARTBEAT", "ATTITUDE"]
    hb, att = got
    assert (hb.custom_mode, hb.type, hb.autopilot, hb.base_mode) == (4, 2, 3, 209)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert math.isclose(att.pitch, -0.2, rel_tol=1e-6) and att.time_boot_ms == 1000
    assert bytes(hb.get_msgbuf()) == HB_FRAME  # raw bytes as received, for the recorder
    assert bytes(att.get_msgbuf()) == ATT_FRAME
    assert link.stats.rx_messages == 2 and link.stats.by_type == {"HEARTBEAT": 1, "ATTITUDE": 1}
    assert link.stats.rx_bytes == len(HB_FRAME) + len(ATT_FRAME)
    # one frame per datagram (the fast path) keeps its raw bytes too
    link.feed(ATT_FRAME)
    assert bytes(got[-1].get_msgbuf()) == ATT_FRAME and got[-1].roll == pytest.approx(0.1)
    assert got[-1].get_srcSystem() == 1 and got[-1].get_seq() == 1
    corrupt = bytearray(ATT_FRAME)
    corrupt[-1] ^= 0x01
    link.feed(bytes(corrupt))
    assert len(got) == 3 and link.stats.bad_data == 1
    flagged = bytearray(ATT_FRAME)
    flagged[2] = 0x02  # an unknown incompat flag: refused, as pymavlink does
    link.feed(bytes(flagged))
    assert len(got) == 3 and link.stats.bad_data == 2


def test_encodes_the_hand_built_bytes() -> None:
    link = MavlinkLink("udpout:127.0.0.1:9", source_system=1, source_component=1)
    data = link.send(link.mav.heartbeat_encode(2, 3, 209, 4, 4))
    assert data == HB_FRAME
    data2 = link.send(link.mav.heartbeat_encode(2, 3, 209, 4, 4))
    assert data2[4] == 1  # the sequence number advances


def test_bad_crc_and_garbage_are_counted_not_fatal() -> None:
    got: list[Any] = []
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append)
    corrupt = bytearray(HB_FRAME)
    corrupt[-1] ^= 0xFF
    link.feed(b"\x00\x01garbage\x02")
    link.feed(bytes(corrupt))
    assert got == [] and link.stats.bad_data >= 2
    link.feed(HB_FRAME)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert link.stats.rx_messages == 1


def test_a_stream_may_split_frames_a_datagram_may_not() -> None:
    got: list[Any] = []
    stream = MavlinkLink("tcp:127.0.0.1:9", on_message=got.append)
    stream.feed(HB_FRAME[:5])  # serial/TCP split mid-frame: the parser waits for the rest
    assert got == []
    stream.feed(HB_FRAME[5:])
    assert len(got) == 1
    forwarded: list[bytes] = []
    stream.on_bytes = forwarded.append
    stream.feed(ATT_FRAME[:3])
    stream.feed(ATT_FRAME[3:] + HB_FRAME[:7])
    stream.feed(HB_FRAME[7:])
    assert forwarded == [ATT_FRAME, HB_FRAME]  # whole frames, never a chunk's half message
    udp = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append)
    udp.feed(b"\xfd\xff" + b"\x00" * 40)  # claims 255 bytes: must not swallow what follows
    udp.feed(HB_FRAME)
    assert len(got) == 4 and udp.stats.bad_data == 1


# ------------------------------------------------------------------ transports on loopback


async def test_udpin_replies_to_last_sender_udpout_gets_replies() -> None:
    server_rx: list[Any] = []
    client_rx: list[Any] = []
    server = MavlinkLink("udpin:127.0.0.1:0", on_message=server_rx.append, source_system=255)
    await server.start()
    port = server.local_address[1]  # type: ignore[index]
    client = MavlinkLink(f"udpout:127.0.0.1:{port}", on_message=client_rx.append, source_system=1)
    await client.start()
    try:
        server.send(server.mav.heartbeat_encode(6, 8, 0, 0, 4))  # nobody heard yet: goes nowhere
        client.send(client.mav.heartbeat_encode(2, 3, 81, 0, 3))
        await wait_for(lambda: server_rx)
        assert server_rx[0].get_srcSystem() == 1
        server.send(server.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await wait_for(lambda: client_rx)
        assert client_rx[0].type == 6 and client_rx[0].get_srcSystem() == 255
        assert len(client_rx) == 1
    finally:
        await client.stop()
        await server.stop()


async def test_udp_garbage_datagrams_do_not_stop_the_link() -> None:
    got: list[Any] = []
    raw: list[bytes] = []
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append, on_bytes=raw.append)
    await link.start()
    port = link.local_address[1]  # type: ignore[index]
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        corrupt = bytearray(HB_FRAME)
        corrupt[12] ^= 0x55
        for d in (b"\xff" * 300, bytes(corrupt), b"", HB_FRAME):
            s.sendto(d, ("127.0.0.1", port))
        await wait_for(lambda: got)
        assert link.stats.bad_data >= 2
        assert got[0].custom_mode == 4
        assert HB_FRAME in raw  # raw datagrams handed over before decoding
    finally:
        s.close()
        await link.stop()


async def test_tcp_client_reconnects_to_tcpin_server() -> None:
    srv_rx: list[Any] = []
    cli_rx: list[Any] = []
    server = MavlinkLink("tcpin:127.0.0.1:0", on_message=srv_rx.append, source_system=1)
    await server.start()
    port = server.local_address[1]  # type: ignore[index]
    client = MavlinkLink(f"tcp:127.0.0.1:{port}", on_message=cli_rx.append)
    await client.start()
    try:
        await wait_for(lambda: client.transport is not None and client.transport.connected)
        client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await wait_for(lambda: srv_rx)
        server.send(server.mav.heartbeat_encode(2, 3, 81, 0, 3))
        await wait_for(lambda: cli_rx)
        # the server goes away and comes back on the same port: the client reconnects by itself
        await server.stop()
        await wait_for(lambda: not client.transport.connected)  # type: ignore[union-attr]
        server2 = MavlinkLink(f"tcpin:127.0.0.1:{port}", on_message=srv_rx.append)
        await server2.start()
        try:
            await wait_for(lambda: client.transport.connected, timeout_s=5.0)  # type: ignore[union-attr]
            n = len(srv_rx)
            client.send(client.mav.heartbeat_encode(6, 8, 0, 0, 4))
            await wait_for(lambda: len(srv_rx) > n)
        finally:
            await server2.stop()
    finally:
        await client.stop()


async def test_serial_loopback_url() -> None:
    got: list[Any] = []
    link = MavlinkLink("loop://,57600", on_message=got.append, source_system=7)
    await link.start()
    try:
        link.send(link.mav.heartbeat_encode(2, 3, 81, 5, 3))  # loop:// echoes what is written
        await wait_for(lambda: got)
        assert got[0].get_srcSystem() == 7 and got[0].custom_mode == 5
    finally:
        await link.stop()


def test_dialect_is_ardupilotmega_v2() -> None:
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    assert mavlink.MAV_CMD_DO_SET_MODE == 176


def test_a_failing_consumer_is_counted_and_the_link_goes_on() -> None:
    seen: list[Any] = []

    def consumer(m: Any) -> None:
        seen.append(m)
        if len(seen) == 1:
            raise ValueError("cannot convert float NaN to integer")

    link = MavlinkLink("udpin:127.0.0.1:0", on_message=consumer)
    link.feed(HB_FRAME)
    link.feed(ATT_FRAME)
    assert len(seen) == 2 and link.stats.handler_errors == 1 and link.stats.rx_messages == 2


def test_mavlink1_frames_decode_too() -> None:
    # MAVLink 1: 0xFE, len, seq, sysid, compid, msgid u8, payload, CRC (over len..payload + extra)
    header = bytes([0xFE, len(HB_PAYLOAD), 3, 1, 1, 0])
    crc = crc_x25(header[1:] + HB_PAYLOAD + bytes([50]))
    v1 = header + HB_PAYLOAD + struct.pack("<H", crc)
    got: list[Any] = []
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append)
    link.feed(v1)
    assert len(got) == 1 and got[0].custom_mode == 4 and got[0].get_seq() == 3
    assert bytes(got[0].get_msgbuf()) == v1


async def test_an_injected_transport_feeds_the_link() -> None:
    from groundstation.devices.mavlink.transport import UdpTransport

    tr = UdpTransport(lambda d: None, listen=True, host="127.0.0.1", port=0)
    await tr.start()
    got: list[Any] = []
    link = MavlinkLink("udpin:127.0.0.1:0", on_message=got.append, transport=tr)
    await link.start()  # uses the injected transport, opens nothing of its own
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(HB_FRAME, tr.local_address)  # type: ignore[arg-type]
        await wait_for(lambda: got)
        assert link.transport is tr and got[0].custom_mode == 4
    finally:
        s.close()
        await link.stop()
