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

import logging
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from devices.mavlink.transport import DataCallback, Transport, open_transport, parse_url

__all__ = ["MavlinkLink", "LinkStats", "mavlink", "parse_url", "mode_number", "mode_name",
           "COPTER_MODES"]

log = logging.getLogger(__name__)

MessageCallback = Callable[[Any], None]

# ArduPilot Copter custom_mode numbers (ArduCopter/mode.h), as pymavlink's mode_mapping_acm has them.
COPTER_MODES: dict[int, str] = {
    0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
    7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
    17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL",
    22: "FLOWHOLD", 23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL",
    28: "TURTLE",
}
_MODE_NUMBERS = {v: k for k, v in COPTER_MODES.items()}


def mode_name(custom_mode: int) -> str:
    """ArduPilot Copter mode name of a custom_mode number ("MODE(n)" if unknown)."""
    return COPTER_MODES.get(int(custom_mode), f"MODE({int(custom_mode)})")


def mode_number(name: str) -> int | None:
    """custom_mode number of an ArduPilot Copter mode name, or None if unknown."""
    return _MODE_NUMBERS.get(str(name).strip().upper())


class LinkStats:
    """Counters of one link: messages, bytes, bad data, per-type counts."""

    def __init__(self) -> None:
        self.rx_messages = 0
        self.rx_bytes = 0
        self.bad_data = 0
        self.tx_messages = 0
        self.handler_errors = 0
        self.by_type: dict[str, int] = {}

    def as_dict(self) -> dict[str, Any]:
        return {"rx_messages": self.rx_messages, "rx_bytes": self.rx_bytes,
                "bad_data": self.bad_data, "tx_messages": self.tx_messages,
                "handler_errors": self.handler_errors,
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
    """

    def __init__(
        self,
        url: str,
        on_message: MessageCallback | None = None,
        on_bytes: DataCallback | None = None,
        source_system: int = 255,
        source_component: int = 190,
        transport: Transport | None = None,
        reply: str = "last",
        decode: bool = True,
    ) -> None:
        parse_url(url)  # fail early with a clear message
        self.url = url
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
        # UDP carries whole frames per datagram; streams (TCP, serial) may split them anywhere.
        self._datagrams = parse_url(url).kind in ("udpin", "udpout")

    async def start(self) -> None:
        """Open the transport (unless one was injected)."""
        if self.transport is None:
            self.transport = await open_transport(self.url, self._on_data, reply=self.reply)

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
        if self._datagrams and self.on_bytes is not None:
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
        fwd = None if self._datagrams else self.on_bytes
        for m in msgs:
            name = m._type
            if name == "BAD_DATA":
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
