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
        link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 4))
        assert tr.tx_bytes == 0  # nobody proved itself: nothing is sent anywhere
        # the vehicle proves itself with its heartbeat: pinned, answered
        vehicle.send(heartbeat(1), port)
        await wait_until_async(lambda: tr.last_peer is not None, 5, "the pin")
        assert list(tr.last_peer or ()) == vehicle.addr and link.vehicle_sysid == 1
        # a stranger with the vehicle's own sysid, another sysid, garbage: refused, unmoved
        for d in (heartbeat(1), heartbeat(7), b"junk", arm_frame()):
            stranger.send(d, port)
        await wait_until_async(lambda: tr.refused.get("foreign_source", 0) == 4, 5, "foreign refusals")
        link.send(link.mav.heartbeat_encode(6, 8, 0, 0, 4))
        await wait_until_async(lambda: len(vehicle.received()) == 1, 5, "our heartbeat at the vehicle")
        assert stranger.received() == [] and list(tr.last_peer or ()) == vehicle.addr
        assert [m.get_srcSystem() for m in got] == [1]
        assert pin_state(tr)["peer"] == vehicle.addr  # type: ignore[index]
        # the vehicle goes silent for the link timeout: another sysid still cannot take it...
        await asyncio.sleep(0.6)
        stranger.send(heartbeat(7), port)
        stranger.send(b"\xfd\x01garbage", port)
        await wait_until_async(lambda: tr.refused.get("other_sysid", 0) == 1 and tr.refused["bad_frame"] == 3, 5)
        assert list(tr.last_peer or ()) == vehicle.addr and tr.peer_changes == 0
        # ...the vehicle's sysid from a new address does (a radio that came back on a new port)
        stranger.send(heartbeat(1), port)
        await wait_until_async(lambda: tr.peer_changes == 1, 5, "the new peer")
        ch = tr.last_peer_change
        assert ch is not None and ch["from"] == vehicle.addr and ch["to"] == stranger.addr
        assert ch["silent_s"] >= 0.5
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
