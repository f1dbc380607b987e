"""devices/mavlink: MAVLink 2 signing, the serial reconnect over a real pty, `udp:` on an output,
and the Copter mode table from pymavlink."""

from __future__ import annotations

import asyncio
import hashlib
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from groundstation.devices.mavlink.link import (
    COPTER_MODES,
    MavlinkLink,
    load_signing_key,
    mavlink,
    mode_name,
    mode_number,
    passphrase_to_key,
    signing_timestamp,
)
from groundstation.devices.mavlink.transport import SerialTransport
from groundstation.devices.urls import parse_mavlink_url

KEY = passphrase_to_key("long-reach aerial manipulation")


async def wait_for(pred: Callable[[], Any], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


# ------------------------------------------------------------------ flight modes


def test_copter_modes_are_pymavlinks_own_table() -> None:
    from pymavlink import mavutil

    assert COPTER_MODES == mavutil.mode_mapping_bynumber(mavlink.MAV_TYPE_QUADROTOR)
    assert mode_name(29) == "RATE_ACRO" and mode_number("RATE_ACRO") == 29
    assert mode_name(4) == "GUIDED" and mode_number("guided") == 4
    assert mode_name(250) == "MODE(250)" and mode_number("NO_SUCH_MODE") is None


# ------------------------------------------------------------------ udp: direction


def test_udp_listens_on_an_input_and_sends_on_an_output() -> None:
    assert parse_mavlink_url("udp:0.0.0.0:14550").kind == "udpin"  # MAVProxy --master udp:
    assert parse_mavlink_url("udp:127.0.0.1:14551", output=True).kind == "udpout"  # MAVProxy --out udp:
    # the explicit forms stay what they say, wherever they are used
    assert parse_mavlink_url("udpin:0.0.0.0:14551", output=True).kind == "udpin"
    assert parse_mavlink_url("udpout:127.0.0.1:14551").kind == "udpout"


async def test_an_output_udp_url_sends_to_its_address() -> None:
    rx: list[Any] = []
    listener = MavlinkLink("udpin:127.0.0.1:0", on_message=rx.append)
    await listener.start()
    port = listener.local_address[1]  # type: ignore[index]
    out = MavlinkLink(f"udp:127.0.0.1:{port}", output=True, source_system=7)
    await out.start()
    try:
        out.send(out.mav.heartbeat_encode(6, 8, 0, 0, 4))  # sends without having heard anyone
        await wait_for(lambda: rx)
        assert rx[0].get_srcSystem() == 7
    finally:
        await out.stop()
        await listener.stop()


def test_absolute_paths_that_are_not_regular_files_are_serial_devices(tmp_path: Path) -> None:
    ep = parse_mavlink_url(f"{tmp_path}/ttyACM-by-id,57600")  # a udev link, unplugged right now
    assert ep.kind == "serial" and ep.device == f"{tmp_path}/ttyACM-by-id" and ep.baud == 57600
    log = tmp_path / "flight.tlog"
    log.write_bytes(b"")
    with pytest.raises(ValueError, match="not a MAVLink connection string"):
        parse_mavlink_url(str(log))  # a regular file is a log, not a link


# ------------------------------------------------------------------ signing


def test_signing_key_files(tmp_path: Path) -> None:
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(32)))
    assert load_signing_key(raw) == bytes(range(32))
    hexf = tmp_path / "hex.key"
    hexf.write_text(bytes(range(32)).hex() + "\n")
    assert load_signing_key(hexf) == bytes(range(32))
    phrase = tmp_path / "phrase.key"
    phrase.write_text("my secret passphrase\n")
    # MAVProxy's `signing setup PASSPHRASE`: SHA-256 of the passphrase
    assert load_signing_key(phrase) == hashlib.sha256(b"my secret passphrase").digest()
    empty = tmp_path / "empty.key"
    empty.write_text("\n")
    with pytest.raises(ValueError, match="empty"):
        load_signing_key(empty)
    with pytest.raises(ValueError, match="missing.key"):
        load_signing_key(tmp_path / "missing.key")
    assert signing_timestamp(1420070400 + 1.0) == 100000  # 10 us units since 2015


async def _pair(gcs_key: bytes | None, ap_key: bytes | None) -> tuple[MavlinkLink, MavlinkLink, list[Any], list[Any]]:
    gcs_rx: list[Any] = []
    ap_rx: list[Any] = []
    gcs = MavlinkLink("udpin:127.0.0.1:0", on_message=gcs_rx.append)
    if gcs_key is not None:
        gcs.setup_signing(gcs_key)
    await gcs.start()
    ap = MavlinkLink(f"udpout:127.0.0.1:{gcs.local_address[1]}", on_message=ap_rx.append,  # type: ignore[index]
                     source_system=1, source_component=1)
    if ap_key is not None:
        ap.setup_signing(ap_key)
    await ap.start()
    return gcs, ap, gcs_rx, ap_rx


async def test_a_signed_link_works_both_ways_and_drops_unsigned_and_forged_messages() -> None:
    gcs, ap, gcs_rx, ap_rx = await _pair(KEY, KEY)
    forwarded: list[bytes] = []
    gcs.on_bytes = forwarded.append
    intruder = MavlinkLink(f"udpout:127.0.0.1:{gcs.local_address[1]}", source_system=1,  # type: ignore[index]
                           source_component=1)
    forger = MavlinkLink(f"udpout:127.0.0.1:{gcs.local_address[1]}", source_system=1,  # type: ignore[index]
                         source_component=1)
    forger.setup_signing(passphrase_to_key("a different key"))
    await intruder.start()
    await forger.start()
    try:
        sent = ap.send(ap.mav.heartbeat_encode(2, 3, 81, 4, 3))
        assert sent[2] & 0x01 and len(sent) == 12 + 9 + 13  # the signed flag and the 13-byte signature
        await wait_for(lambda: len(gcs_rx) == 1)
        assert gcs_rx[0].get_type() == "HEARTBEAT"
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0))
        await wait_for(lambda: len(ap_rx) == 1)  # our signed command is accepted by the signed peer
        for _ in range(3):
            intruder.send(intruder.mav.heartbeat_encode(2, 3, 81, 9, 3))  # unsigned
        forger.send(forger.mav.heartbeat_encode(2, 3, 81, 9, 3))  # signed with the wrong key
        # a SiK radio's own RADIO_STATUS is unsigned and still accepted, as MAVProxy does
        intruder.send(intruder.mav.radio_status_encode(200, 190, 100, 10, 10, 0, 0))
        await wait_for(lambda: gcs.stats.unsigned_dropped == 3 and gcs.stats.bad_signature == 1
                       and any(m.get_type() == "RADIO_STATUS" for m in gcs_rx))
        ap.send(ap.mav.heartbeat_encode(2, 3, 81, 5, 3))
        await wait_for(lambda: len([m for m in gcs_rx if m.get_type() == "HEARTBEAT"]) == 2)
        assert all(m.custom_mode != 9 for m in gcs_rx if m.get_type() == "HEARTBEAT")
        assert gcs.stats.bad_data == 0  # rejections by signing are counted as such, not as garbage
        # what signing drops is not forwarded either
        assert len(forwarded) == 3 and all(b[2] & 0x01 or b[7] == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
                                           for b in forwarded)
    finally:
        for link in (intruder, forger, ap, gcs):
            await link.stop()


async def test_a_replayed_signed_message_is_dropped() -> None:
    gcs, ap, gcs_rx, _ = await _pair(KEY, KEY)
    replay = MavlinkLink(f"udpout:127.0.0.1:{gcs.local_address[1]}")  # type: ignore[index]
    await replay.start()
    try:
        data = ap.send(ap.mav.heartbeat_encode(2, 3, 81, 4, 3))
        await wait_for(lambda: len(gcs_rx) == 1)
        replay.send_bytes(data)  # the same signed bytes again: an old timestamp
        await wait_for(lambda: gcs.stats.bad_signature == 1)
        assert len(gcs_rx) == 1
    finally:
        for link in (replay, ap, gcs):
            await link.stop()


async def test_signing_over_a_stream_link_counts_unsigned_frames() -> None:
    rx: list[Any] = []
    link = MavlinkLink("tcp:127.0.0.1:1", on_message=rx.append)  # stream framing; fed by hand
    link.setup_signing(KEY)
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = KEY
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = signing_timestamp()
    plain = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = signer.heartbeat_encode(2, 3, 81, 4, 3).pack(signer)
    bad = plain.heartbeat_encode(2, 3, 81, 4, 3).pack(plain)
    stream = good + bad
    link.feed(stream[:7])
    link.feed(stream[7:])
    assert len(rx) == 1 and link.stats.unsigned_dropped == 1 and link.stats.bad_data == 0


# ------------------------------------------------------------------ serial: a pty that goes and comes back


class FakeSerialDevice:
    """A pty whose slave end is reached through a symlink: unplug removes both, plug makes new ones."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.master: int | None = None

    def plug(self) -> None:
        master, slave = os.openpty()
        name = os.ttyname(slave)
        os.close(slave)  # pyserial opens it by name; the master keeps the pty alive
        self.master = master
        self.path.symlink_to(name)

    def unplug(self) -> None:
        self.path.unlink()
        if self.master is not None:
            os.close(self.master)  # the slave's reader now gets EIO: the device is gone
            self.master = None

    def write(self, data: bytes) -> None:
        assert self.master is not None
        os.write(self.master, data)


async def test_a_serial_link_reconnects_after_the_device_goes_away(tmp_path: Path) -> None:
    dev = FakeSerialDevice(tmp_path / "ttyACM-autopilot")
    dev.plug()
    rx: list[Any] = []
    link = MavlinkLink(f"{dev.path},115200", on_message=rx.append)
    await link.start()
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tr = link.transport
    assert isinstance(tr, SerialTransport)
    tr.max_backoff_s = 0.2  # keep the test short; the default backs off to 2 s
    try:
        dev.write(ap.heartbeat_encode(2, 3, 81, 4, 3).pack(ap))
        await wait_for(lambda: len(rx) == 1)
        dev.unplug()
        await wait_for(lambda: not tr.connected)
        assert tr.disconnects == 1 and tr.last_error
        await asyncio.sleep(0.5)  # a few failed reopen attempts while it is gone
        assert not tr.connected
        dev.plug()
        await wait_for(lambda: tr.connected, timeout_s=10)
        assert tr.connects == 2 and tr.last_error is None
        for _ in range(50):  # the reader may be a moment from its first read of the new device
            dev.write(ap.heartbeat_encode(2, 3, 81, 5, 3).pack(ap))
            await asyncio.sleep(0.02)
            if len(rx) > 1:
                break
        assert rx[-1].custom_mode == 5
        # and what we send reaches the new device
        link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 4))
        assert dev.master is not None
        got = await asyncio.wait_for(asyncio.get_running_loop().run_in_executor(None, os.read, dev.master, 256), 5)
        assert got[0] == 0xFD
    finally:
        await link.stop()
        if dev.master is not None:
            dev.unplug()
