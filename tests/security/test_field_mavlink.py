"""MAVLink field attacks (issue 21): the reply target pinned to the vehicle, the outputs' sources
pinned to their GCS, `[mavlink] require_signing`.

The unit tests drive the pinned transport over loopback UDP; the slow ones attack a real
`groundstation run` (its forwarder process) flying a real `groundstation sim`, with the real
MAVProxy as the legitimate GCS on an output, and check the aircraft's armed state and mode did
not move, beside a positive control that does move them.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from groundstation.devices.mavlink.link import MavlinkLink, mavlink, passphrase_to_key
from groundstation.devices.mavlink.transport import UdpTransport, pin_state
from tests.support.ports import free_udp_port
from tests.support.procs import GsProcess, Ports, Process, sim_args
from tests.support.waiting import wait_for, wait_until, wait_until_async

MAVPROXY = shutil.which("mavproxy.py")
FORCE = 21196.0


def frame(sysid: int, msg: Any, key: bytes | None = None) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    return bytes(msg.pack(mav))


def heartbeat(sysid: int, key: bytes | None = None, kind: int = mavlink.MAV_TYPE_QUADROTOR) -> bytes:
    ap = mavlink.MAV_AUTOPILOT_INVALID if kind == mavlink.MAV_TYPE_GCS else mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    return frame(sysid, mavlink.MAVLink_heartbeat_message(kind, ap, 81, 4, 3, 3), key)


def arm_frame(sysid: int = 255) -> bytes:
    return frame(sysid, mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE, 0, 0, 0, 0, 0))


def land_frames(sysid: int = 255) -> list[bytes]:
    land = 9  # ArduCopter LAND
    return [frame(sysid, mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, land)),
            frame(sysid, mavlink.MAVLink_command_long_message(
                1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, land, 0, 0, 0, 0, 0))]


class Sock:
    """A plain UDP socket: the vehicle, a GCS, or a stranger."""

    def __init__(self) -> None:
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.bind(("127.0.0.1", 0))
        self.s.setblocking(False)

    @property
    def addr(self) -> list[Any]:
        return list(self.s.getsockname())

    def send(self, data: bytes, port: int) -> None:
        self.s.sendto(data, ("127.0.0.1", port))

    def received(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.s.recv(65536))
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.s.close()


# ------------------------------------------------------------------ the pinned transport (unit)


async def _pinned_link(pin: str = "vehicle", silence_s: float = 0.5, key: bytes | None = None,
                       url: str = "udpin:127.0.0.1:0") -> tuple[MavlinkLink, list[Any]]:
    got: list[Any] = []
    link = MavlinkLink(url, on_message=got.append, pin=pin, pin_silence_s=silence_s, output=pin == "gcs")
    if key is not None:
        link.setup_signing(key)
    await link.start()
    return link, got


async def test_garbage_bad_crc_and_other_sysids_never_move_the_reply_target() -> None:
    link, got = await _pinned_link()
    tr = link.transport
    assert isinstance(tr, UdpTransport)
    port = link.local_address[1]  # type: ignore[index]
    vehicle, stranger = Sock(), Sock()
    try:
        # before the vehicle: a stranger's garbage, bad CRC, a GCS and a companion prove nothing
        bad = bytearray(heartbeat(1))
        bad[-1] ^= 0xFF
        for d in (b"\x00garbage" * 10, bytes(bad), heartbeat(1, kind=mavlink.MAV_TYPE_GCS),
                  heartbeat(1, kind=mavlink.MAV_TYPE_ONBOARD_CONTROLLER)):
            stranger.send(d, port)
        await wait_until_async(lambda: sum(tr.refused.values()) == 4, 5, "4 refusals")
        assert tr.refused == {"bad_frame": 2, "not_a_vehicle": 2}
        assert tr.last_peer is None and got == []
        assert tr.alarming == 0  # no vehicle yet: nothing to be foreign to (judged at the pin)
        link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 4))
        assert tr.tx_bytes == 0  # nobody proved itself: nothing is sent anywhere
        # the vehicle proves itself with its heartbeat: pinned, answered
        vehicle.send(heartbeat(1), port)
        await wait_until_async(lambda: tr.last_peer is not None, 5, "the pin")
        assert list(tr.last_peer or ()) == vehicle.addr and link.vehicle_sysid == 1
        # the stranger's two heartbeats were from another address than the vehicle's: alarming now
        assert tr.alarming == 2 and tr.last_alarming is not None and tr.last_alarming["from"] == stranger.addr
        # a stranger with the vehicle's own sysid, another sysid, garbage: refused, unmoved;
        # its valid frames alarm, its garbage is only counted
        for d in (heartbeat(1), heartbeat(7), b"junk", arm_frame()):
            stranger.send(d, port)
        await wait_until_async(lambda: tr.refused.get("foreign_source", 0) == 3 and tr.refused["bad_frame"] == 3,
                               5, "foreign refusals")
        assert tr.alarming == 5
        link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await wait_until_async(lambda: len(vehicle.received()) == 1, 5, "our heartbeat at the vehicle")
        assert stranger.received() == [] and list(tr.last_peer or ()) == vehicle.addr
        assert [m.get_srcSystem() for m in got] == [1]
        assert pin_state(tr)["peer"] == vehicle.addr  # type: ignore[index]
        # the vehicle goes silent for the link timeout: another sysid still cannot take it...
        await asyncio.sleep(0.6)
        stranger.send(heartbeat(7), port)
        stranger.send(b"\xfd\x01garbage", port)
        await wait_until_async(lambda: tr.refused.get("other_sysid", 0) == 1 and tr.refused["bad_frame"] == 4, 5)
        assert tr.alarming == 5  # no live peer: held, judged when an address proves itself
        assert list(tr.last_peer or ()) == vehicle.addr and tr.peer_changes == 0
        # ...the vehicle's sysid from a new address does (a radio that came back on a new port)
        stranger.send(heartbeat(1), port)
        await wait_until_async(lambda: tr.peer_changes == 1, 5, "the new peer")
        ch = tr.last_peer_change
        assert ch is not None and ch["from"] == vehicle.addr and ch["to"] == stranger.addr
        assert ch["silent_s"] >= 0.5
        assert tr.alarming == 5  # its other sysid came from the address that then proved itself
    finally:
        vehicle.close()
        stranger.close()
        await link.stop()


async def test_with_signing_only_a_signed_frame_moves_the_reply_target() -> None:
    key = passphrase_to_key("field test")
    link, got = await _pinned_link(key=key)
    tr = link.transport
    assert isinstance(tr, UdpTransport)
    port = link.local_address[1]  # type: ignore[index]
    rogue, vehicle = Sock(), Sock()
    try:
        rogue.send(heartbeat(1), port)  # unsigned
        rogue.send(heartbeat(1, key=passphrase_to_key("wrong")), port)  # badly signed
        await wait_until_async(lambda: tr.refused.get("unsigned", 0) == 2, 5, "unsigned refusals")
        assert tr.last_peer is None
        vehicle.send(heartbeat(1, key=key), port)
        await wait_until_async(lambda: tr.last_peer is not None, 5)
        assert list(tr.last_peer or ()) == vehicle.addr
        await wait_until_async(lambda: len(got) == 1, 5)  # the link's own check took it too
    finally:
        rogue.close()
        vehicle.close()
        await link.stop()


async def test_a_udpout_output_takes_datagrams_only_from_where_it_sends() -> None:
    gcs, stranger = Sock(), Sock()
    link, got = await _pinned_link(pin="gcs", url=f"udpout:127.0.0.1:{gcs.addr[1]}")
    tr = link.transport
    assert isinstance(tr, UdpTransport)
    try:
        link.send_bytes(heartbeat(1))
        await wait_until_async(lambda: len(gcs.received()) == 1, 5)
        port = link.local_address[1]  # type: ignore[index]
        stranger.send(arm_frame(), port)
        gcs.send(arm_frame(), port)
        await wait_until_async(lambda: len(got) == 1, 5, "the GCS's command")
        assert tr.refused == {"foreign_source": 1}
        assert tr.last_refused is not None and tr.last_refused["from"] == stranger.addr
    finally:
        gcs.close()
        stranger.close()
        await link.stop()


async def test_a_listening_output_locks_to_its_first_gcs() -> None:
    link, got = await _pinned_link(pin="gcs", url="udpin:127.0.0.1:0", silence_s=5.0)
    tr = link.transport
    assert isinstance(tr, UdpTransport)
    port = link.local_address[1]  # type: ignore[index]
    first, second = Sock(), Sock()
    try:
        first.send(heartbeat(255, kind=mavlink.MAV_TYPE_GCS), port)
        await wait_until_async(lambda: tr.last_peer is not None, 5)
        second.send(heartbeat(250, kind=mavlink.MAV_TYPE_GCS), port)
        second.send(arm_frame(250), port)
        first.send(arm_frame(255), port)
        await wait_until_async(lambda: len(got) == 2, 5)
        assert [m.get_type() for m in got] == ["HEARTBEAT", "COMMAND_LONG"]
        assert all(m.get_srcSystem() == 255 for m in got)
        assert tr.refused == {"foreign_source": 2} and list(tr.last_peer or ()) == first.addr
    finally:
        first.close()
        second.close()
        await link.stop()


# ------------------------------------------------------------------ real processes


class MavProxy:
    """The real MAVProxy as the pilot's GCS, listening where an output sends (its console in a file)."""

    def __init__(self, port: int, home: Path) -> None:
        home.mkdir(parents=True, exist_ok=True)
        self.log = home / "mavproxy.log"
        assert MAVPROXY is not None
        with open(self.log, "wb") as fh:
            self.proc = subprocess.Popen(
                [sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--no-state", "--nowait",
                 "--source-system=255", "--default-modules=mode,cmdlong"],
                stdin=subprocess.PIPE, stdout=fh, stderr=subprocess.STDOUT, cwd=home,
                env={**os.environ, "HOME": str(home)})  # no user's ~/.mavproxy start-up scripts

    def saw(self, text: str) -> bool:
        return text in self.log.read_text(errors="replace")

    def command(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line.encode() + b"\n")
        self.proc.stdin.flush()

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


def _mav(gs: GsProcess) -> dict[str, Any]:
    return gs.state()["mavlink"]  # type: ignore[no-any-return]


def _alarm(gs: GsProcess, alarm_id: str) -> dict[str, Any] | None:
    return next((a for a in gs.state()["alarms"] if a["id"] == alarm_id), None)


@pytest.mark.slow
@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed (pip install MAVProxy)")
def test_strangers_cannot_arm_or_change_mode_past_the_pins_but_the_pilots_can(tmp_path: Path) -> None:
    p = Ports()
    mp_port, listen_port = free_udp_port(), free_udp_port()
    v = "pin"
    gs = GsProcess(p, tmp_path, vehicle=v, extra=[
        "--mavlink-out", f"udpout:127.0.0.1:{mp_port}", "--mavlink-out", f"udpin:127.0.0.1:{listen_port}"]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none", "--start", "ground"]),
                  tmp_path / "sim.log").start()
    stranger, pilot = Sock(), Sock()
    mavproxy: MavProxy | None = None
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle")
        # the forwarder process holds the pin and reports it twice a second
        vehicle_peer = wait_for(lambda: (_mav(gs)["transport"].get("pin") or {}).get("peer"), 10, "the pin")
        start = gs.state()["vehicle"]
        assert start["armed"] is False
        mode0 = start["mode"]
        mavproxy = MavProxy(mp_port, tmp_path / "mavproxy")
        wait_until(lambda: mavproxy.saw("Detected vehicle 1:1"), 90, "MAVProxy sees the vehicle")
        pilot.send(heartbeat(250, kind=mavlink.MAV_TYPE_GCS), listen_port)  # the first GCS locks it
        wait_until(lambda: _mav(gs)["outputs"][1]["pin"]["peer"] == pilot.addr, 20, "the listening output's GCS")
        out0_local = _mav(gs)["outputs"][0]["local"]
        assert out0_local is not None

        # the attacks: the vehicle port, the udpout output's own port, the listening output
        bad = bytearray(heartbeat(1))
        bad[-1] ^= 0xFF
        for d in (b"\x00garbage" * 10, bytes(bad), heartbeat(1), arm_frame(), *land_frames()):
            stranger.send(d, p.mav)
        for d in (arm_frame(), *land_frames()):
            stranger.send(d, out0_local[1])
            stranger.send(d, listen_port)

        def refused(where: dict[str, Any]) -> int:
            return sum((where.get("pin") or {}).get("refused", {}).values())

        wait_until(lambda: refused(_mav(gs)["transport"]) >= 6 and refused(_mav(gs)["outputs"][0]) >= 3
                   and refused(_mav(gs)["outputs"][1]) >= 3, 20, "every stranger's datagram refused")
        st = _mav(gs)
        assert st["transport"]["pin"]["peer"] == vehicle_peer and st["transport"]["pin"]["peer_changes"] == 0
        assert st["outputs"][1]["pin"]["peer"] == pilot.addr
        alarm = wait_for(lambda: _alarm(gs, "mavlink.foreign_source"), 10, "the alarm")
        assert alarm["active"] and "refused" in alarm["text"]
        # the aircraft's heartbeat after the attacks: still disarmed, still in its mode
        hb_before = gs.state()["links"]["mavlink"]["rx"]
        wait_until(lambda: gs.state()["links"]["mavlink"]["rx"] > hb_before + 20, 20, "fresh telemetry")
        now = gs.state()["vehicle"]
        assert now["armed"] is False and now["mode"] == mode0

        # positive controls: MAVProxy's mode change, and the listening output's GCS arms
        mavproxy.command("mode LOITER")
        wait_until(lambda: gs.state()["vehicle"]["mode"] == "LOITER", 30, "MAVProxy's LOITER")
        pilot.send(arm_frame(250), listen_port)
        wait_until(lambda: gs.state()["vehicle"]["armed"], 30, "the pinned GCS's arm")
        assert _mav(gs)["transport"]["pin"]["peer"] == vehicle_peer
    finally:
        if mavproxy is not None:
            mavproxy.stop()
        stranger.close()
        pilot.close()
        sim.stop()
        gs.stop()


@pytest.mark.slow
def test_require_signing_refuses_an_outputs_unsigned_arm_and_takes_its_signed_one(tmp_path: Path) -> None:
    key_file = tmp_path / "signing.key"
    key_file.write_text("field protocols passphrase\n")
    key = passphrase_to_key("field protocols passphrase")
    p = Ports()
    listen_port = free_udp_port()
    v = "sig"
    gs = GsProcess(p, tmp_path, vehicle=v, config="[mavlink]\nrequire_signing = true\n", extra=[
        "--mavlink-signing-key", str(key_file), "--mavlink-out", f"udpin:127.0.0.1:{listen_port}"]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, [
        "--leader", "none", "--start", "ground", "--mavlink-signing-key", str(key_file)]), tmp_path / "sim.log").start()
    pilot = Sock()
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle (signed)")
        # an unsigned heartbeat does not even lock the output; a signed one does
        pilot.send(heartbeat(250, kind=mavlink.MAV_TYPE_GCS), listen_port)
        wait_until(lambda: (_mav(gs)["outputs"][0]["pin"] or {}).get("refused", {}).get("unsigned", 0) >= 1, 20,
                   "the unsigned heartbeat refused")
        pilot.send(heartbeat(250, kind=mavlink.MAV_TYPE_GCS, key=key), listen_port)
        wait_until(lambda: (_mav(gs)["outputs"][0]["pin"] or {}).get("peer") == pilot.addr, 20, "the signed GCS")
        # the pinned GCS's unsigned arm: dropped, counted, the aircraft stays disarmed
        pilot.send(arm_frame(250), listen_port)
        wait_until(lambda: _mav(gs)["outputs"][0]["unsigned_dropped"] >= 1
                   and _mav(gs)["forwarder"]["outputs"][0]["unsigned_dropped"] >= 1, 20,
                   "the unsigned arm dropped by the forwarder, never sent to the aircraft")
        rx = gs.state()["links"]["mavlink"]["rx"]
        wait_until(lambda: gs.state()["links"]["mavlink"]["rx"] > rx + 20, 20, "fresh telemetry")
        assert gs.state()["vehicle"]["armed"] is False
        # positive control: the same command, signed, arms it
        pilot.send(frame(250, mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, FORCE, 0, 0, 0, 0, 0), key), listen_port)
        wait_until(lambda: gs.state()["vehicle"]["armed"], 30, "the signed arm")
    finally:
        pilot.close()
        sim.stop()
        gs.stop()


async def test_a_new_vehicle_address_after_the_link_timeout_raises_the_alarm_naming_both() -> None:
    from tests.vehicle.test_vehicle import Peer, config, start_gs
    from tests.vehicle.test_vehicle import wait_for as until

    gs, svc, port = await start_gs(config())  # link_timeout_s 0.5
    first = await Peer(port).start()
    second: Peer | None = None
    stranger = Sock()
    try:
        await until(lambda: svc.connected)
        old = pin_state(svc.link.transport)["peer"]  # type: ignore[index]
        # while the vehicle talks, a stranger's forged heartbeat is refused: the foreign alarm
        stranger.send(heartbeat(1), port)
        await until(lambda: gs.alarms.is_active("mavlink.foreign_source"))
        alarm = next(a for a in gs.alarms.listed() if a.id == "mavlink.foreign_source")
        assert f"{stranger.addr[0]}:{stranger.addr[1]}" in alarm.text and "foreign_source" in alarm.text
        assert pin_state(svc.link.transport)["peer"] == old  # type: ignore[index]
        # the vehicle goes silent past the link timeout and comes back from a new port
        await first.stop()
        await until(lambda: not svc.connected, 5)
        second = await Peer(port).start()
        await until(lambda: svc.connected, 5)
        new = pin_state(svc.link.transport)["peer"]  # type: ignore[index]
        assert new != old
        await until(lambda: any(a.id == "mavlink.peer_changed" for a in gs.alarms.listed()), 5)
        changed = next(a for a in gs.alarms.listed() if a.id == "mavlink.peer_changed")
        assert f"{old[0]}:{old[1]}" in changed.text and f"{new[0]}:{new[1]}" in changed.text
    finally:
        stranger.close()
        if second is not None:
            await second.stop()
        await gs.stop()


# ------------------------------------------------------------------ what alarms, what does not


def radio_status(sysid: int = 51, compid: int = 68) -> bytes:
    """A SiK radio's own RADIO_STATUS (its ids: 51 '3', 68 'D'), as it injects it into the link."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return bytes(mavlink.MAVLink_radio_status_message(180, 170, 100, 45, 48, 0, 0).pack(mav))


# ArduCopter SITL's boot console on SERIAL0, written as datagrams before any MAVLink
SITL_CONSOLE = [b"Init ArduCopter V4.5.7 (2a3dc4b7)\n\nFree RAM: 8192\n", b"Init Gyro**\n",
                b"----------------------------------------\n"]


async def _vehicle_gs() -> tuple[Any, Any, int]:
    from tests.vehicle.test_vehicle import config, start_gs
    return await start_gs(config())  # link_timeout_s 0.5


def _foreign(gs: Any) -> Any:
    return next((a for a in gs.alarms.listed() if a.id == "mavlink.foreign_source" and a.active), None)


async def test_the_vehicles_boot_text_radio_and_companion_before_its_heartbeat_raise_no_alarm() -> None:
    """The false alarms of issue 28: the vehicle's own address before it proves itself (SITL's
    console text, its radio's RADIO_STATUS, a companion's heartbeat) is counted, not alarmed, and
    the pin is then taken; after it, the radio's sysid 51 from that address is part of the link.
    Positive control: a stranger's forged heartbeat still raises mavlink.foreign_source, its
    garbage is only counted, and neither moves the pin."""
    gs, svc, port = await _vehicle_gs()
    tr = svc.link.transport
    vehicle, stranger = Sock(), Sock()
    try:
        for text in SITL_CONSOLE:
            vehicle.send(text, port)
        vehicle.send(radio_status(), port)
        vehicle.send(frame(1, mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)), port)
        await wait_until_async(lambda: sum(tr.refused.values()) == 5, 5, "the boot text refused")
        assert tr.refused == {"bad_frame": 3, "unproven": 1, "not_a_vehicle": 1}
        assert tr.last_peer is None  # none of it proved anything
        vehicle.send(heartbeat(1), port)
        await wait_until_async(lambda: svc.connected, 5, "the vehicle")
        assert pin_state(tr)["peer"] == vehicle.addr  # type: ignore[index]
        vehicle.send(radio_status(), port)  # the radio, from the pinned address: taken, not refused
        vehicle.send(heartbeat(1), port)
        await wait_until_async(lambda: svc.link.stats.by_type.get("RADIO_STATUS", 0) >= 1, 5, "the radio's status")
        svc._watch_pins()  # the alarm watch, now (it also runs every 0.1 s)
        assert tr.alarming == 0 and sum(tr.refused.values()) == 5
        assert _foreign(gs) is None, [a.text for a in gs.alarms.listed()]
        # a stranger's garbage: counted, still no alarm (it cannot command anything)
        stranger.send(b"Init Gyro**\n", port)
        stranger.send(b"\xfd\x09" + bytes(20), port)  # a MAVLink magic, a bad CRC
        await wait_until_async(lambda: tr.refused["bad_frame"] == 5, 5, "the stranger's garbage")
        svc._watch_pins()
        assert _foreign(gs) is None and tr.alarming == 0
        # positive control: the stranger's forged heartbeat and arm command alarm, naming it (as
        # MAVLink 1, and signed with some key, too: valid frames all)
        v1 = bytes(mavlink.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3).pack(
            mavlink.MAVLink(None, srcSystem=1, srcComponent=1), force_mavlink1=True))
        for d in (heartbeat(1), arm_frame(), v1, heartbeat(1, key=passphrase_to_key("any"))):
            stranger.send(d, port)
        await wait_until_async(lambda: _foreign(gs) is not None, 5, "mavlink.foreign_source")
        text = _foreign(gs).text
        assert f"{stranger.addr[0]}:{stranger.addr[1]}" in text and "foreign_source" in text
        await wait_until_async(lambda: tr.refused["foreign_source"] == 4, 5, "4 forged frames")
        assert tr.alarming == 4 and tr.refused["bad_frame"] == 5
        assert pin_state(tr)["peer"] == vehicle.addr  # type: ignore[index]
        assert tuple(stranger.addr) not in tr.peers and tr.peer_changes == 0
    finally:
        vehicle.close()
        stranger.close()
        await gs.stop()


async def test_a_strangers_frames_before_the_vehicle_alarm_once_the_vehicle_proves_itself_elsewhere() -> None:
    """Refusals before any vehicle are held, not dropped: a stranger's valid MAVLink (a forged
    GCS heartbeat, an arm command) alarms as soon as the vehicle proves itself from another
    address; the stranger's garbage in the same window does not."""
    gs, svc, port = await _vehicle_gs()
    tr = svc.link.transport
    vehicle, stranger = Sock(), Sock()
    try:
        stranger.send(SITL_CONSOLE[0], port)
        stranger.send(heartbeat(9, kind=mavlink.MAV_TYPE_GCS), port)
        stranger.send(arm_frame(), port)
        await wait_until_async(lambda: sum(tr.refused.values()) == 3, 5, "the stranger refused")
        svc._watch_pins()
        assert tr.alarming == 0 and _foreign(gs) is None  # nothing to be foreign to yet
        vehicle.send(heartbeat(1), port)
        await wait_until_async(lambda: _foreign(gs) is not None, 5, "mavlink.foreign_source")
        assert f"{stranger.addr[0]}:{stranger.addr[1]}" in _foreign(gs).text
        assert tr.alarming == 2 and pin_state(tr)["peer"] == vehicle.addr  # type: ignore[index]
    finally:
        vehicle.close()
        stranger.close()
        await gs.stop()
