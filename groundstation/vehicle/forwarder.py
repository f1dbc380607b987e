"""The MAVLink forwarder process: the aircraft link and the `--mavlink-out` outputs, alone.

With `--mavlink-out`, the ground station runs this as `python -m groundstation.vehicle.forwarder
--fd N` (see `forwarder_link.py`), so that a GCS beside us (QGroundControl, MAVProxy) gets the
aircraft's bytes without waiting behind the dashboard, the 3D view or the recorder on main's loop.
It opens the `--mavlink` transport and every output itself (they die with it), and runs a small
asyncio loop with nothing else on it:

    aircraft bytes -> (signing on: the signature checked first) -> every output, as they are
                   -> then a copy to main (tag V), which decodes and acts on it
    output bytes   -> the aircraft, as they are -> then a copy to main (tag O), which reads the
                      rates a GCS asked for and its heartbeats (a system-id conflict)
    main's bytes (tag T: heartbeats, commands, stream requests) -> the aircraft

Bytes are never re-encoded. A datagram link forwards each datagram; a stream link (TCP,
serial) forwards whole frames, so a UDP output never gets half a message.

The channel to main is a Unix `SOCK_SEQPACKET` pair (message boundaries kept, EOF when the peer
dies). Every message starts with a one-byte tag:

| tag | direction | body |
| --- | --- | --- |
| `I` | main -> forwarder | JSON: the init (urls, reply mode, signing key as hex, require_signing, pin_silence_s, parent pid, niceness, log level); first, once |
| `T` | main -> forwarder | bytes for the aircraft |
| `P` | forwarder -> main | JSON `{"pid", "vehicle": [host, port] or null, "outputs": [...]}` once open, or `{"error": text}` |
| `V` | forwarder -> main | bytes from the aircraft, as received |
| `O` | forwarder -> main | one byte (the output's index) + bytes from that output |
| `S` | forwarder -> main | JSON status, 2 Hz: counters and the aircraft transport's state |

A copy for main that does not fit the channel (main stalled for seconds) is dropped and counted
(`to_main_dropped`); forwarding never waits for main. Main gone (EOF): close everything and
exit, freeing the ports; PR_SET_PDEATHSIG is a second guard. Start-up, init and readiness are
the helper kit's (`devices/process.py`: `Helper` in main, `helper_main` here).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import sys
from typing import Any

from groundstation.devices.channel import encode_json, receive
from groundstation.devices.mavlink.link import MavlinkLink
from groundstation.devices.mavlink.transport import open_transport, transport_state
from groundstation.devices.process import helper_failed, helper_main, helper_ready
from groundstation.devices.urls import parse_mavlink_url

log = logging.getLogger("groundstation.vehicle.forwarder")

# and I (the init), P (ready): the helper kit's (devices/process.py)
TO_VEHICLE, FROM_VEHICLE, FROM_OUTPUT, STATUS = b"T", b"V", b"O", b"S"
CHANNEL_BUFFER = 4 * 1024 * 1024  # bytes queued for a stalled main before copies are dropped
STATUS_PERIOD_S = 0.5


class Forwarder:
    """The forwarder's state: the aircraft link, the outputs, the channel to main."""

    def __init__(self, chan: socket.socket, init: dict[str, Any]) -> None:
        self.chan = chan
        self.init = init
        self.vehicle: MavlinkLink | None = None
        self.outputs: list[MavlinkLink] = []
        self.to_main = 0
        self.to_main_dropped = 0
        self.from_main = 0
        self.gone = asyncio.Event()

    def send_main(self, msg: bytes) -> None:
        try:
            self.chan.send(msg)
            self.to_main += 1
        except (BlockingIOError, InterruptedError):
            self.to_main_dropped += 1
        except OSError:
            self.gone.set()

    async def open(self) -> None:
        init = self.init
        url = init["url"]
        datagrams = parse_mavlink_url(url).kind in ("udpin", "udpout")
        key = bytes.fromhex(init["signing_key"]) if init.get("signing_key") else None

        def to_outputs(data: bytes) -> None:
            for out in self.outputs:
                out.send_bytes(data)

        # a datagram link forwards each datagram undecoded; a stream, or signing, needs frames
        silence_s = float(init.get("pin_silence_s", 3.0))
        vehicle = MavlinkLink(url, on_bytes=to_outputs, reply=init.get("reply", "last"),
                              decode=key is not None or not datagrams, pin="vehicle", pin_silence_s=silence_s)
        if key is not None:
            vehicle.setup_signing(key, sign_outgoing=False)
        tr = await open_transport(url, vehicle.data_callback, reply=vehicle.reply)
        vehicle.transport = tr
        vehicle.apply_pin(tr)  # only the vehicle's address is heard, and answered
        link_data = vehicle.data_callback
        send_main = self.send_main

        def on_vehicle(data: bytes) -> None:
            link_data(data)  # the outputs first
            send_main(FROM_VEHICLE + data)

        tr.on_data = on_vehicle
        self.vehicle = vehicle
        require_signing = bool(init.get("require_signing")) and key is not None
        for i, out_url in enumerate(init.get("outputs", [])):
            out_datagrams = parse_mavlink_url(out_url, output=True).kind in ("udpin", "udpout")
            out = MavlinkLink(out_url, on_bytes=vehicle.send_bytes, output=True,
                              decode=require_signing or not out_datagrams, pin="gcs", pin_silence_s=silence_s)
            if require_signing and key is not None:
                # a GCS's frames reach the aircraft only signed with the key (checked, as they are)
                out.setup_signing(key, sign_outgoing=False)
            otr = await open_transport(out_url, out.data_callback, output=True)
            out.transport = otr
            out.apply_pin(otr)  # udpout: only the GCS we send to; udp/udpin: the first GCS
            otr.on_data = self._output_callback(i, out.data_callback)
            self.outputs.append(out)

    def _output_callback(self, index: int, link_data: Any) -> Any:
        tag = FROM_OUTPUT + bytes([index])
        send_main = self.send_main

        def on_output(data: bytes) -> None:
            link_data(data)  # the aircraft first
            send_main(tag + data)
        return on_output

    def ports(self) -> dict[str, Any]:
        v = self.vehicle.local_address if self.vehicle is not None else None
        return {"vehicle": list(v) if v else None,
                "transport": transport_state(self.vehicle.transport if self.vehicle else None),
                "outputs": [list(a) if (a := o.local_address) else None for o in self.outputs]}

    def status(self) -> dict[str, Any]:
        v = self.vehicle
        return {"to_main": self.to_main, "to_main_dropped": self.to_main_dropped,
                "from_main": self.from_main,
                "transport": transport_state(v.transport if v else None),
                "vehicle_tx_bytes": v.transport.tx_bytes if v and v.transport else 0,
                "forwarded_unsigned_dropped": v.stats.unsigned_dropped if v else 0,
                "forwarded_bad_signature": v.stats.bad_signature if v else 0,
                "outputs": [{"tx_bytes": o.transport.tx_bytes if o.transport else 0,
                             "unsigned_dropped": o.stats.unsigned_dropped,
                             "bad_signature": o.stats.bad_signature,
                             **transport_state(o.transport)} for o in self.outputs]}

    def on_readable(self) -> None:
        vehicle = self.vehicle
        for msg in receive(self.chan, 512):
            if not msg:
                self.gone.set()
                return
            if msg[:1] == TO_VEHICLE and vehicle is not None:
                self.from_main += 1
                vehicle.send_bytes(msg[1:])

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        loop.add_reader(self.chan.fileno(), self.on_readable)
        try:
            while not self.gone.is_set():
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self.gone.wait(), STATUS_PERIOD_S)
                self.send_main(encode_json(STATUS, self.status()))
        finally:
            loop.remove_reader(self.chan.fileno())

    async def close(self) -> None:
        if self.vehicle is not None:
            await self.vehicle.stop()
        for out in self.outputs:
            await out.stop()


async def run(chan: socket.socket, init: dict[str, Any]) -> int:
    """Open the links, report them (`helper_ready`), and forward until main goes."""
    fw = Forwarder(chan, init)
    try:
        await fw.open()
    except Exception as exc:
        await fw.close()
        helper_failed(chan, f"MAVLink: cannot open {init['url']!r}: {exc}")
        return 2
    helper_ready(chan, fw.ports(), int(init.get("nice", 0)), "MAVLink forwarder")  # woken by a datagram, it runs first
    try:
        await fw.run()
    finally:
        await fw.close()
    return 0


if __name__ == "__main__":
    sys.exit(helper_main("forwarder", run, prog="python -m groundstation.vehicle.forwarder",
                         description="the MAVLink forwarder process (started by the ground station)"))
