"""An asyncio MAVLink link: pymavlink's parser/encoder over an injected byte transport.

Received bytes are fed to a `MAVLink` object's `parse_buffer` (never `recv_match`); each decoded
message keeps its raw bytes (`msg.get_msgbuf()`), so the recorder and forwarding never re-encode.
Bad CRCs and garbage come back from pymavlink's robust parser as `BAD_DATA` and are counted,
never fatal. A UDP link hands every datagram to `on_bytes` before decoding, which is where a
forwarder does its work (fast, no decode); a stream link hands it each whole frame.

    link = MavlinkLink("udpin:0.0.0.0:14550", on_message=handle)
    await link.start()
    link.send(link.mav.heartbeat_encode(...))
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.devices.mavlink.transport import DataCallback, Transport, open_transport
from groundstation.devices.urls import parse_mavlink_url

__all__ = ["MavlinkLink", "LinkStats", "mavlink", "mode_number", "mode_name", "mode_table",
           "COPTER_MODES", "load_signing_key", "passphrase_to_key", "signing_timestamp",
           "ALLOW_UNSIGNED", "GCS_SYSID", "GCS_COMPID", "NOT_A_VEHICLE", "is_autopilot_heartbeat"]

log = logging.getLogger(__name__)

MessageCallback = Callable[[Any], None]

# Our default GCS system id. Not 255 (QGroundControl, MAVProxy, Mission Planner, pymavlink's
# mavutil), not 245 (MAVSDK's ground-station default): run beside any of them without sharing an id.
GCS_SYSID = 254
GCS_COMPID = 190  # MAV_COMP_ID_MISSIONPLANNER, what GCSs use


def _mavutil() -> Any:
    """pymavlink's mavutil, imported with the ardupilotmega v2 dialect.

    mavutil picks its dialect from the environment when first imported (the huge "all" dialect by
    default); point it at the ardupilotmega v2 dialect we use anyway for that import, and put
    the environment back as it was.
    """
    import os

    saved = {k: os.environ.get(k) for k in ("MAVLINK_DIALECT", "MAVLINK20")}
    os.environ.setdefault("MAVLINK_DIALECT", "ardupilotmega")
    os.environ.setdefault("MAVLINK20", "1")
    try:
        from pymavlink import mavutil
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return mavutil


_MODE_TABLES: dict[int, dict[int, str]] = {}


def mode_table(mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> dict[int, str]:
    """ArduPilot's custom_mode numbers -> names for a vehicle type (the heartbeat's MAV_TYPE),
    pymavlink's own table (`mavutil.mode_mapping_bynumber`: Copter for multirotors and
    helicopters, Plane, Rover and boats, Sub, Tracker); Copter's for a type it has none for.
    Not a copy: a new ArduPilot mode arrives with a pymavlink upgrade."""
    table = _MODE_TABLES.get(mav_type)
    if table is None:
        mavutil = _mavutil()
        raw = mavutil.mode_mapping_bynumber(mav_type) or mavutil.mode_mapping_acm
        table = _MODE_TABLES[mav_type] = {int(k): str(v) for k, v in raw.items()}
    return table


# ArduPilot Copter custom_mode numbers -> names (the simulator flies a Copter).
COPTER_MODES: dict[int, str] = mode_table(mavlink.MAV_TYPE_QUADROTOR)


def mode_name(custom_mode: int, mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> str:
    """The ArduPilot mode name of a custom_mode number for the vehicle type ("MODE(n)" if unknown)."""
    return mode_table(mav_type).get(int(custom_mode), f"MODE({int(custom_mode)})")


def mode_number(name: str, mav_type: int = mavlink.MAV_TYPE_QUADROTOR) -> int | None:
    """The custom_mode number of an ArduPilot mode name for the vehicle type, or None if unknown."""
    want = str(name).strip().upper()
    for number, mode in mode_table(mav_type).items():
        if mode == want:
            return number
    return None


# Heartbeat types that are never the vehicle, even with an autopilot field set.
NOT_A_VEHICLE = frozenset({
    mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_TYPE_GIMBAL,
    mavlink.MAV_TYPE_ADSB, mavlink.MAV_TYPE_CAMERA, mavlink.MAV_TYPE_CHARGING_STATION,
    mavlink.MAV_TYPE_FLARM, mavlink.MAV_TYPE_SERVO, mavlink.MAV_TYPE_ODID,
    mavlink.MAV_TYPE_BATTERY, mavlink.MAV_TYPE_PARACHUTE, mavlink.MAV_TYPE_LOG,
    mavlink.MAV_TYPE_OSD, mavlink.MAV_TYPE_IMU, mavlink.MAV_TYPE_GPS, mavlink.MAV_TYPE_WINCH,
    mavlink.MAV_TYPE_ANTENNA_TRACKER, mavlink.MAV_TYPE_ILLUMINATOR, mavlink.MAV_TYPE_GRIPPER,
})


def is_autopilot_heartbeat(m: Any) -> bool:
    """A HEARTBEAT from an autopilot (a companion's, a gimbal's or a GCS's never is)."""
    return bool(m.autopilot != mavlink.MAV_AUTOPILOT_INVALID and m.type not in NOT_A_VEHICLE)


def holds_frame(data: bytes) -> bool:
    """Does a datagram hold valid MAVLink: a frame with a good CRC, frames laid end to end from
    its first byte (as autopilots and GCSs send them)? Cheap, no parser state: what a pinned
    transport asks of a stranger's datagram to tell a forged frame (alarming) from garbage."""
    i, n = 0, len(data)
    while i + 8 <= n:
        magic = data[i]
        if magic == 0xFD:
            size = data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
            head, msgid = 10, data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        elif magic == 0xFE:
            size, head, msgid = data[i + 1] + 8, 6, data[i + 5]
        else:
            return False
        end = i + size
        info = mavlink.mavlink_map.get(msgid)
        if end > n:
            return False
        if info is not None:
            body_end = i + head + data[i + 1]
            crc = mavlink.x25crc(data[i + 1:body_end])
            crc.accumulate(bytes([info.crc_extra]))
            if crc.crc == data[body_end] | data[body_end + 1] << 8:
                return True
        i = end
    return False


# ------------------------------------------------------------------ MAVLink 2 signing

SIGNING_EPOCH = 1420070400  # 2015-01-01 00:00 UTC: signing timestamps count 10 us units from it
# Unsigned messages accepted on a signed link: what a SiK radio injects itself (as MAVProxy does).
ALLOW_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})


def signing_timestamp(now: float | None = None) -> int:
    """The signing timestamp of wall time `now`: 10 us units since 2015-01-01 (MAVProxy's rule)."""
    t = time.time() if now is None else now
    return int((max(t, SIGNING_EPOCH) - SIGNING_EPOCH) * 1e5)


def passphrase_to_key(passphrase: str) -> bytes:
    """A 32-byte key from a passphrase: SHA-256 of its bytes, as MAVProxy's `signing setup` does."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a signing key file.

    The file holds exactly 32 raw bytes, or 64 hex digits, or else a passphrase (one line,
    hashed with SHA-256 like MAVProxy's `signing setup PASSPHRASE`, so both ends agree).

    Raises:
        ValueError: the file is missing or empty, naming the path.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"signing key {str(p)!r}: {exc.strerror or exc}") from None
    if len(data) == 32:
        return data
    text = data.decode("utf-8", "replace").strip()
    if not text:
        raise ValueError(f"signing key {str(p)!r} is empty; put 32 bytes, 64 hex digits or a passphrase in it")
    if len(text) == 64:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return passphrase_to_key(text)


class LinkStats:
    """Counters of one link: messages, bytes, bad data, per-type counts."""

    def __init__(self) -> None:
        self.rx_messages = 0
        self.rx_bytes = 0
        self.bad_data = 0
        self.tx_messages = 0
        self.handler_errors = 0
        self.unsigned_dropped = 0  # signing on: unsigned messages dropped
        self.bad_signature = 0  # signing on: wrong key, replayed or stale timestamp, dropped
        self.by_type: dict[str, int] = {}

    def as_dict(self) -> dict[str, Any]:
        return {"rx_messages": self.rx_messages, "rx_bytes": self.rx_bytes,
                "bad_data": self.bad_data, "tx_messages": self.tx_messages,
                "handler_errors": self.handler_errors,
                "unsigned_dropped": self.unsigned_dropped, "bad_signature": self.bad_signature,
                "by_type": dict(self.by_type)}


class MavlinkLink:
    """One MAVLink connection.

    Args:
        url: pymavlink connection string (`udpin:`, `udpout:`, `udp:`, `tcp:`, `tcpin:`, serial).
        on_message: called with each decoded message (not BAD_DATA), on the event loop.
        on_bytes: forwarding hook. Datagram links (UDP) call it with each datagram *before*
            decoding; stream links (TCP, serial) with each whole frame's bytes as received.
        source_system, source_component: our ids in what we encode and send.
        transport: an already started transport to use instead of opening `url` (tests, bridges).
        reply: udpin only: "last" sender (like pymavlink) or "all" peers heard (several GCS).
        decode: False to only count/forward bytes (a pure relay).
        output: this link is an output to another GCS (`udp:` then sends, like MAVProxy's `--out`).
        pin: pin a UDP transport's peer (`UdpTransport.set_pinning`): "vehicle" (a listening link
            takes the address whose valid frames carry the vehicle's sysid, first proved by an
            autopilot HEARTBEAT; signed ones when signing is on) or "gcs" (any valid frame, the
            first GCS); a `udpout:` takes only the address it sends to. None: no pinning.
        pin_silence_s: a pinned peer silent this long may be replaced (with `peer_changes` counted).
    """

    def __init__(
        self,
        url: str,
        on_message: MessageCallback | None = None,
        on_bytes: DataCallback | None = None,
        source_system: int = GCS_SYSID,
        source_component: int = GCS_COMPID,
        transport: Transport | None = None,
        reply: str = "last",
        decode: bool = True,
        output: bool = False,
        pin: str | None = None,
        pin_silence_s: float = 3.0,
    ) -> None:
        ep = parse_mavlink_url(url, output=output)  # fail early with a clear message
        if pin not in (None, "vehicle", "gcs"):
            raise ValueError(f"pin: {pin!r} is not 'vehicle', 'gcs' or None")
        self.pin = pin
        self.pin_silence_s = pin_silence_s
        self.vehicle_sysid: int | None = None  # learned from the first proving heartbeat
        self._prover: Any = None
        self.url = url
        self.output = output
        self.on_message = on_message
        self.on_bytes = on_bytes
        self.reply = reply
        self.decode = decode
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True  # bad CRC / garbage -> BAD_DATA messages, not exceptions
        self.stats = LinkStats()
        self.transport: Transport | None = transport
        if transport is not None:
            transport.on_data = self._on_data  # an injected transport now feeds this link
            self.apply_pin(transport)
        # UDP carries whole frames per datagram; streams (TCP, serial) may split them anywhere.
        self._datagrams = ep.kind in ("udpin", "udpout")
        # Datagrams are forwarded before decoding, unless signing needs them checked first.
        self._fwd_early = self._datagrams
        self.signing = False
        self._sig_rejected = False
        self._badsig_seen = 0
        self._allowed_unsigned: frozenset[int] = ALLOW_UNSIGNED

    def setup_signing(self, key: bytes, link_id: int = 0, sign_outgoing: bool = True,
                      allow_unsigned: Iterable[int] = ALLOW_UNSIGNED) -> None:
        """Turn on MAVLink 2 signing: sign what we send, drop (and count) unsigned messages.

        Args:
            key: the 32-byte secret key (`load_signing_key`, `passphrase_to_key`).
            link_id: this link's id in our signatures (one per link, 0..255).
            sign_outgoing: sign what `send` encodes.
            allow_unsigned: message ids accepted unsigned (a SiK radio's RADIO_STATUS).

        With signing on, datagrams are forwarded to `on_bytes` after their signature is checked
        (a message that would be dropped here is not forwarded either).
        """
        if len(key) != 32:
            raise ValueError(f"a MAVLink signing key is 32 bytes, not {len(key)}")
        sg = self.mav.signing
        sg.secret_key = bytes(key)
        sg.link_id = int(link_id) & 0xFF
        sg.timestamp = signing_timestamp()
        sg.sign_outgoing = sign_outgoing
        sg.allow_unsigned_callback = self._allow_unsigned
        # pymavlink's check_signature moves the stream's timestamp forward before it checks the
        # signature, so one forged packet with a future timestamp would make every genuine one
        # after it "old". Ours checks the signature first.
        self.mav.check_signature = self._check_signature  # type: ignore[method-assign]
        self._allowed_unsigned = frozenset(int(i) for i in allow_unsigned)
        self._badsig_seen = sg.badsig_count
        self.signing = True
        self._fwd_early = self._datagrams and not self.decode
        self._prover = None  # rebuilt with the key: only signed frames prove a peer now

    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        sg = self.mav.signing
        key = sg.secret_key
        if key is None or len(msgbuf) < 13:
            return False
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        stream = (msgbuf[-13], src_system, src_component)
        last = sg.stream_timestamps.get(stream)
        if last is not None:
            if timestamp <= last:
                return False  # replayed or reordered
        elif timestamp + 6000 * 1000 < sg.timestamp:
            return False  # a new stream more than a minute behind our clock
        sg.stream_timestamps[stream] = timestamp
        sg.timestamp = max(sg.timestamp, timestamp)
        return True

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        # pymavlink calls this for every message that fails the signature check: unsigned, or
        # signed with a bad signature (it has just counted that in badsig_count).
        sg = mav.signing
        bad_sig = sg.badsig_count != self._badsig_seen
        self._badsig_seen = sg.badsig_count
        if msg_id in self._allowed_unsigned:
            return True
        if bad_sig:
            self.stats.bad_signature += 1
        else:
            self.stats.unsigned_dropped += 1
        self._sig_rejected = True
        return False

    async def start(self) -> None:
        """Open the transport (unless one was injected)."""
        if self.transport is None:
            self.transport = await open_transport(self.url, self._on_data, reply=self.reply,
                                                  output=self.output)
            self.apply_pin(self.transport)

    # ------------------------------------------------------------ peer pinning

    def apply_pin(self, transport: Transport) -> None:
        """Pin `transport`'s peer as `pin` says (a UDP transport; the others have no source to pin)."""
        set_pinning = getattr(transport, "set_pinning", None)
        if self.pin is not None and set_pinning is not None:
            set_pinning(self.prove, self.pin_silence_s, sniff=holds_frame)

    def prove(self, data: bytes) -> str | None:
        """Does this datagram prove its sender is our peer? None if so, else the reason not.

        Decodes with a parser of its own (the link's framing and signing state are untouched):
        at least one frame with a good CRC (and, signing on, a good signature newer than the
        stream's last); for `pin="vehicle"` from the vehicle's sysid, the first time an autopilot
        HEARTBEAT (which sets `vehicle_sysid`): before it, other messages are "unproven" (the
        vehicle's own telemetry usually comes first) and other heartbeats "not_a_vehicle".
        """
        p = self._prover
        if p is None:
            p = self._prover = mavlink.MAVLink(None)
            p.robust_parsing = True
            if self.signing:
                p.signing.secret_key = self.mav.signing.secret_key
                p.check_signature = self._signature_fresh  # type: ignore[method-assign]
        try:
            msgs = p.parse_buffer(data) or []
        except Exception:
            msgs = []
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        reason = "bad_frame"
        for m in msgs:
            if m._type == "BAD_DATA":
                if "signature" in str(getattr(m, "reason", "")):
                    reason = "unsigned"
                continue
            if self.pin != "vehicle":
                return None
            sysid = m.get_srcSystem()
            if self.vehicle_sysid is None:
                if m._type != "HEARTBEAT":
                    reason = "unproven"  # the vehicle's own telemetry before its first heartbeat, often
                elif is_autopilot_heartbeat(m):
                    self.vehicle_sysid = sysid
                    return None
                else:
                    reason = "not_a_vehicle"
            elif sysid == self.vehicle_sysid:
                return None
            else:
                reason = "other_sysid"
        return reason

    def _signature_fresh(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """The signature is good and newer than the link's last on its stream (no state moved)."""
        key = self.mav.signing.secret_key
        if key is None or len(msgbuf) < 13:
            return False
        if hashlib.sha256(key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        timestamp = int.from_bytes(msgbuf[-12:-6], "little")
        last = self.mav.signing.stream_timestamps.get((msgbuf[-13], src_system, src_component))
        return (timestamp > last) if last is not None else timestamp + 6000 * 1000 >= self.mav.signing.timestamp

    async def stop(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    async def __aenter__(self) -> MavlinkLink:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    @property
    def local_address(self) -> tuple[str, int] | None:
        return self.transport.local_address if self.transport else None

    @property
    def data_callback(self) -> DataCallback:
        """The function to feed received bytes to (for an injected transport)."""
        return self._on_data

    # ------------------------------------------------------------ receive

    def _on_data(self, data: bytes) -> None:
        if self._fwd_early and self.on_bytes is not None:
            self.on_bytes(data)  # forwarding first: before any decoding work
        self.stats.rx_bytes += len(data)
        if not self.decode:
            return
        mav = self.mav
        n = len(data)
        if self._datagrams and n >= 12 and mav.buf_index >= len(mav.buf):
            # Fast path: a datagram holding exactly one whole frame (what autopilots send) goes
            # straight to decode(), which checks the CRC; no byte-by-byte framing needed.
            magic = data[0]
            if magic == 0xFD:
                flags = data[2]
                # unknown incompat flags: the slow path rejects them like pymavlink does
                size = -1 if flags & ~1 else data[1] + 12 + (13 if flags & 1 else 0)
            elif magic == 0xFE:
                size = data[1] + 8
            else:
                size = -1
            if size == n:
                try:
                    m = mav.decode(bytearray(data))
                except Exception:  # bad CRC, unknown id, bad signature: counted, never fatal
                    if self._sig_rejected:
                        self._sig_rejected = False  # counted by the signing check
                    else:
                        self.stats.bad_data += 1
                    return
                mav.total_packets_received += 1
                self._deliver((m,))
                return
        try:
            # parse_buffer's loop, without its extra empty parse_char call after the last frame:
            # a datagram usually holds exactly one message, so that call is a third of the work.
            m = mav.parse_char(data)
            msgs = [] if m is None else [m]
            while m is not None and len(mav.buf) > mav.buf_index:
                m = mav.parse_char(b"")
                if m is not None:
                    msgs.append(m)
        except Exception:  # pymavlink should not raise in robust mode; if it does, count and go on
            self.stats.bad_data += 1
            self._reset_parser()
            return
        if self._datagrams and len(mav.buf) > mav.buf_index:
            # A datagram holds whole frames: a partial one left over (a corrupt length byte, a
            # truncated packet) must not swallow the next datagrams while it "waits for more".
            self.stats.bad_data += 1
            self._reset_parser()
        if msgs:
            self._deliver(msgs)

    def _deliver(self, msgs: list[Any] | tuple[Any, ...]) -> None:
        stats = self.stats
        by_type = stats.by_type
        cb = self.on_message
        # A stream (serial, TCP) arrives in arbitrary chunks: forward whole frames, as received,
        # so a UDP output never gets half a message.
        fwd = None if self._fwd_early else self.on_bytes
        for m in msgs:
            name = m._type
            if name == "BAD_DATA":
                if self._sig_rejected:
                    self._sig_rejected = False  # counted by the signing check
                else:
                    stats.bad_data += 1
                continue
            if fwd is not None:
                fwd(bytes(m._msgbuf))
            stats.rx_messages += 1
            # an id with no definition here (often line noise that looks like a frame): one
            # counter for all, so a flood of random ids cannot grow this dict without bound
            key = "UNKNOWN" if name.startswith("UNKNOWN_") else name
            by_type[key] = by_type.get(key, 0) + 1
            if cb is not None:
                try:
                    cb(m)
                except Exception:  # a consumer's bug (or a NaN it chokes on) must not stop the link
                    stats.handler_errors += 1
                    log.debug("mavlink on_message failed on %s", name, exc_info=True)

    def _reset_parser(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def feed(self, data: bytes) -> None:
        """Feed received bytes by hand (a transport of one's own, a log replay)."""
        self._on_data(data)

    # ------------------------------------------------------------ send

    def send(self, msg: Any) -> bytes:
        """Encode (with our sysid/compid and sequence) and send a pymavlink message; returns the bytes."""
        data: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.mav.total_packets_sent += 1
        self.mav.total_bytes_sent += len(data)
        self.send_bytes(data)
        self.stats.tx_messages += 1
        return data

    def send_bytes(self, data: bytes) -> None:
        """Send raw bytes as they are (forwarding: no re-encode)."""
        if self.transport is not None:
            self.transport.send(data)
