"""The onboard VSL node: the VSL Arduino's serial line protocol <-> MQTT (docs/interfaces.md, "VSL over MQTT").

`VslNode(serial_url, mqtt_url, vehicle, options)` bridges:

- serial (any pyserial URL: `/dev/ttyACM0`, `socket://HOST:PORT`, a pty path), read in a
  thread so the event loop never blocks, written with `asyncio.to_thread`;
- MQTT: `vsl/{vehicle}/cmd` (QoS 1) in; `vsl/{vehicle}/state` (retained, `state_rate_hz`)
  and `vsl/{vehicle}/status` (`"online"`, retained; `"offline"` is the last will) out.

Safety: a command becomes a motor target only through the calibration, clipped to
`[flexible_counts, max_safe_counts]`; invalid commands change nothing and set `fault` until an
accepted command on a healthy device clears it. On (re)connecting to the Arduino the node asks
for its current target (`QRY`) instead of sending one, so a restarted node never moves the link.
Both links reconnect with exponential backoff, jittered (`devices/backoff.py`). The same code
runs on the aircraft, in the simulator and in tests: only the URLs differ.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
import time
from dataclasses import dataclass
from typing import Annotated, Any

import aiomqtt
from pydantic import Field

from groundstation.devices import tables
from groundstation.devices.backoff import Backoff
from groundstation.devices.mqtt import offline_will, run_session
from groundstation.devices.tables import Positive
from groundstation.devices.vsl import payloads
from groundstation.devices.vsl import serial as vp
from groundstation.devices.vsl.payloads import VslState

log = logging.getLogger(__name__)
# the serial reader thread hands the loop what it has at each newline, or at this many bytes
HANDOFF_BYTES = 512



async def _cancel_all(tasks: list[asyncio.Task[Any]]) -> None:
    """Cancel until every task is done: Python 3.11's wait_for (inside aiomqtt's publish) can
    swallow one cancellation, and a TaskGroup cancels its children only once."""
    while any(not t.done() for t in tasks):
        for t in tasks:
            if not t.done():
                t.cancel()
        await asyncio.wait(tasks, timeout=0.1)
    for t in tasks:
        if not t.cancelled():
            t.exception()  # mark it retrieved: the caller decides what to report


async def run_together(*coros: Any) -> None:
    """Run coroutines as tasks until one ends (its exception re-raised) or we are cancelled."""
    tasks = [asyncio.get_running_loop().create_task(c) for c in coros]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        await _cancel_all(tasks)
    # every task's outcome is read (no "exception never retrieved"); the first error is raised
    errors = [t.exception() for t in tasks if not t.cancelled() and t.exception() is not None]
    if errors:
        raise errors[0]  # type: ignore[misc]


@dataclass
class VslNodeSettings:
    """Calibration and tunables of the node (the `[vsl_node]` table of `--config FILE`).

    Args:
        flexible_counts: encoder counts of the flexible link (minimal twist).
        rigid_counts: encoder counts of the rigid link (sigma = 1).
        max_safe_counts: the maximum safe twist; no target beyond it is ever sent.
        load_offset: HX711 raw counts at zero force.
        load_scale: HX711 counts per newton.
        state_rate_hz: `vsl/{vehicle}/state` rate (>= 20, docs/interfaces.md).
        baudrate: serial speed (ignored by socket:// URLs).
        stale_s: no state line from the Arduino for this long is a fault.
        reconnect_min_s: first reconnect delay (serial and broker), doubled up to
            reconnect_max_s.
        max_command_age_s: a command whose `t` is older than this, or this far in the future,
            is ignored (counted in `commands_ignored`); the two clocks must agree to within it
            (NTP/chrony). A command without `t` (an older ground station) is taken.
    """

    flexible_counts: int = 0
    rigid_counts: int = 58000
    max_safe_counts: int = 58000
    load_offset: Annotated[float, Field(allow_inf_nan=False)] = 8750.0
    load_scale: Annotated[float, Field(allow_inf_nan=False)] = 10690.0
    state_rate_hz: Annotated[float, Field(ge=1.0, le=200.0)] = 25.0
    baudrate: Annotated[int, Field(gt=0)] = 115200
    stale_s: Positive = 0.5
    reconnect_min_s: Positive = 0.2
    reconnect_max_s: Positive = 5.0
    max_command_age_s: Positive = 5.0

    def __post_init__(self) -> None:
        """The rules across fields (pydantic runs this too, after the fields' own limits)."""
        span = self.rigid_counts - self.flexible_counts
        if span == 0:
            raise ValueError("rigid_counts must differ from flexible_counts")
        safe = self.max_safe_counts - self.flexible_counts
        if safe * span <= 0 or abs(safe) < abs(span):
            raise ValueError(
                "max_safe_counts must lie beyond (or at) rigid_counts, on the same side "
                f"of flexible_counts: flexible={self.flexible_counts} rigid={self.rigid_counts} "
                f"max_safe={self.max_safe_counts}"
            )
        if self.load_scale == 0:
            raise ValueError("load_scale must be a non-zero number of counts per newton")

    # -------------------------------------------------------------- calibration maps

    def counts_for_sigma(self, sigma: float) -> int:
        """The motor target for a stiffness, never beyond the safe twist."""
        x = vp.twist_from_sigma(sigma)
        counts = round(self.flexible_counts + x * (self.rigid_counts - self.flexible_counts))
        lo, hi = sorted((self.flexible_counts, self.max_safe_counts))
        return int(min(hi, max(lo, counts)))

    def sigma_for_counts(self, counts: int) -> float:
        x = (counts - self.flexible_counts) / (self.rigid_counts - self.flexible_counts)
        return vp.sigma_from_twist(x)

    def load_n(self, raw: int) -> float:
        return (raw - self.load_offset) / self.load_scale


class _SerialPort:
    """One open pyserial port, read by a daemon thread that hands chunks to the loop."""

    def __init__(self, ser: Any, loop: asyncio.AbstractEventLoop, queue: asyncio.Queue[bytes | None]):
        self.ser = ser
        self._loop = loop
        self._queue = queue
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="vsl-node-serial", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        # Hand the loop whole lines, not each read: a `socket://` port (the simulator's
        # Arduino) reports at most one byte waiting, and a wake-up of the loop per byte cost
        # more than everything else the simulator's loop does (docs/model.md, "Real time under ArduCopter SITL").
        pending = bytearray()
        try:
            while not self._stop.is_set():
                data = self.ser.read(max(1, getattr(self.ser, "in_waiting", 0) or 1))
                if data:
                    pending += data
                    if b"\n" not in data and len(pending) < HANDOFF_BYTES:
                        continue
                elif not pending:
                    continue  # the read timed out with nothing held
                self._loop.call_soon_threadsafe(self._queue.put_nowait, bytes(pending))
                pending.clear()
        except Exception as exc:  # the port vanished (EOF, USB unplugged): tell the loop
            log.info("serial read ended: %s", exc)
        finally:
            if not self._stop.is_set():
                try:
                    self._loop.call_soon_threadsafe(self._queue.put_nowait, None)
                except RuntimeError:
                    pass  # the loop is closed: nobody to tell

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        try:
            self.ser.close()
        except Exception:
            pass


class VslNode:
    """The VSL serial <-> MQTT bridge. `await node.run()` until cancelled.

    Args:
        serial_url: pyserial URL of the Arduino (`/dev/ttyACM0`, `socket://127.0.0.1:PORT`).
        mqtt_url: `mqtt://HOST:PORT`, `mqtts://...`, with optional `user:password@`.
        vehicle: the id in the MQTT topics.
        options: calibration and tunables.
        overrides: `VslNodeSettings` fields by name (e.g. `rigid_counts=58000`), applied over
            `options`.
    """

    def __init__(self, serial_url: str, mqtt_url: str, vehicle: str,
                 options: VslNodeSettings | None = None, **overrides: Any) -> None:
        self.serial_url = serial_url
        self.mqtt_url = mqtt_url
        self.vehicle = vehicle
        self.opt = tables.revalidate(options or VslNodeSettings(), "[vsl_node]", **overrides)
        self._task: asyncio.Task[None] | None = None
        self.topic_cmd = f"vsl/{vehicle}/cmd"
        self.topic_state = f"vsl/{vehicle}/state"
        self.topic_status = f"vsl/{vehicle}/status"
        # what the Arduino said last
        self.last_st: vp.StateLine | None = None
        self.last_st_mono: float | None = None
        self.info: vp.InfoLine | None = None
        self.target_counts: int | None = None  # the Arduino's target, read back or commanded
        self._pending: tuple[int, float] | None = None  # sent TGT awaiting ACK/NAK
        self.sigma_target: float | None = None
        self.last_cmd_id: str | None = None
        self.cmd_fault: str | None = None
        self.commands_ignored: dict[str, int] = {}  # retained, old, future: never applied
        self.serial_fault: str | None = "serial not connected yet"
        # counters
        self.bad_lines = 0
        self.lines_ok = 0
        self.serial_connects = 0
        self.mqtt_connects = 0
        self.commands_ok = 0
        self.commands_refused = 0
        self.states_published = 0
        self.tgt_sent = 0
        self.serial_up = False
        self.mqtt_up = False
        self.readback = asyncio.Event()  # set when the Arduino's target was read back
        self._need_query = False
        self._port: _SerialPort | None = None
        self._write_lock = asyncio.Lock()
        self._client: aiomqtt.Client | None = None

    # ------------------------------------------------------------ running

    async def start(self) -> None:
        """Run the node in a task of its own (`stop()` ends it); for embedding in a program."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self.run(), name="vsl-node")

    async def stop(self) -> None:
        """Publish "offline", close both links and end the task started by `start()`."""
        task, self._task = self._task, None
        if task is not None:
            await _cancel_all([task])

    async def run(self) -> None:
        """Run both links until cancelled (then publish "offline" and close)."""
        await run_together(self._serial_loop(), self._mqtt_loop())

    # ------------------------------------------------------------ serial

    async def _serial_loop(self) -> None:
        import serial  # pyserial

        backoff = Backoff(self.opt.reconnect_min_s, max(self.opt.reconnect_min_s, self.opt.reconnect_max_s))
        loop = asyncio.get_running_loop()
        while True:
            queue: asyncio.Queue[bytes | None] = asyncio.Queue()
            try:
                ser = await asyncio.to_thread(
                    serial.serial_for_url, self.serial_url, baudrate=self.opt.baudrate, timeout=0.05
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                self.serial_fault = f"serial {self.serial_url}: {exc}"
                self.serial_up = False
                await asyncio.sleep(backoff.next())
                continue
            self._port = _SerialPort(ser, loop, queue)
            self.serial_up = True
            self.serial_connects += 1
            self.serial_fault = None
            self.readback.clear()
            self._pending = None
            log.info("serial connected: %s", self.serial_url)
            try:
                # read the Arduino's own target back: a restarted node must not move the link
                await self._write(vp.encode(vp.INF) + vp.encode(vp.QRY))
                await self._read_lines(queue)
                backoff.reset()  # it worked: the next loss starts the backoff over
            except (serial.SerialException, OSError) as exc:
                log.info("serial write failed: %s", exc)
            finally:
                self.serial_up = False
                self.serial_fault = f"serial {self.serial_url}: disconnected"
                port, self._port = self._port, None
                if port is not None:
                    await asyncio.to_thread(port.close)
            await asyncio.sleep(backoff.next())

    async def _read_lines(self, queue: asyncio.Queue[bytes | None]) -> None:
        buf = bytearray()
        while True:
            chunk = await queue.get()
            if chunk is None:
                return
            buf.extend(chunk)
            while True:
                nl = buf.find(b"\n")
                if nl < 0:
                    if len(buf) > 4 * vp.MAX_LINE:  # a line that never ends is garbage
                        buf.clear()
                        self.bad_lines += 1
                    break
                line = bytes(buf[: nl + 1])
                del buf[: nl + 1]
                if line.strip():
                    self.on_serial_line(line)
                if self._need_query:
                    self._need_query = False
                    await self._write(vp.encode(vp.QRY))

    def on_serial_line(self, line: bytes) -> None:
        """Handle one line from the Arduino (bad ones are counted and skipped)."""
        try:
            kind, fields = vp.decode(line)
            if kind == vp.ST:
                st = vp.StateLine.parse(fields)
                self.last_st, self.last_st_mono = st, time.monotonic()
                if self._pending is None or time.monotonic() - self._pending[1] > 0.5:
                    self._pending = None
                    self._set_target(st.tgt)
            elif kind == vp.CUR:
                tgt, _enc = vp.ints(fields, 2, kind)
                self._set_target(tgt)
                self.readback.set()
            elif kind == vp.ACK:
                if fields and fields[0] == vp.TGT:
                    (_k, tgt) = (fields[0], vp.ints(fields[1:], 1, kind)[0])
                    self._pending = None
                    self._set_target(tgt)
            elif kind == vp.NAK:
                self._pending = None
                reason = fields[1] if len(fields) > 1 else "?"
                self.cmd_fault = f"the VSL controller refused the target ({reason})"
            elif kind == vp.INF:
                self.info = vp.InfoLine.parse(fields)
            elif kind == vp.BOOT:
                log.warning("VSL controller rebooted (%s); reading its target back", fields)
                self.readback.clear()
                self._need_query = True
            else:
                raise vp.ProtocolError(f"unknown line type {kind}")
        except vp.ProtocolError as exc:
            self.bad_lines += 1
            log.debug("bad serial line %r: %s", line[:40], exc)
            return
        self.lines_ok += 1

    def _set_target(self, counts: int) -> None:
        self.target_counts = counts
        self.sigma_target = self.opt.sigma_for_counts(counts)

    async def _write(self, data: bytes) -> None:
        port = self._port
        if port is None:
            raise OSError("serial not connected")
        async with self._write_lock:
            await asyncio.to_thread(port.ser.write, data)

    # ------------------------------------------------------------ commands

    def healthy(self) -> bool:
        return self.serial_up and self.device_fault() is None

    def device_fault(self) -> str | None:
        if self.serial_fault:
            return self.serial_fault
        if self.last_st_mono is None:
            return "no state from the VSL controller yet"
        if time.monotonic() - self.last_st_mono > self.opt.stale_s:
            return f"no state from the VSL controller for {time.monotonic() - self.last_st_mono:.1f} s"
        if self.last_st is not None and self.last_st.flags & vp.FLAG_STALL:
            return "motor stalled (saturated without moving)"
        return None

    async def handle_command(self, payload: bytes | str, retained: bool = False) -> bool:
        """Apply one `cmd` payload; False (and `fault` set) if refused. Never raises.

        Args:
            payload: the `vsl/{vehicle}/cmd` payload.
            retained: the broker delivered it as retained (left on the broker by someone, not
                sent now by the ground station): ignored and counted, never applied.
        """
        if retained:
            return self._ignore("retained", "a retained command (left on the broker) was ignored")
        try:
            (sigma, cmd_id), sent = payloads.decode_command_sent(payload)
        except payloads.CommandError as exc:
            self.commands_refused += 1
            self.cmd_fault = f"command refused: {exc}"
            return False
        if sent is not None:
            age = time.time() - sent
            if age > self.opt.max_command_age_s:
                return self._ignore("old", f"command {cmd_id or ''} ignored: sent {age:.1f} s ago")
            if age < -self.opt.max_command_age_s:
                return self._ignore("future", f"command {cmd_id or ''} ignored: dated {-age:.1f} s ahead")
        if not self.healthy() or not self.readback.is_set():
            self.commands_refused += 1
            why = self.device_fault() or "the controller's target was not read back yet"
            self.cmd_fault = f"command {cmd_id or ''} not applied: {why}".replace("  ", " ")
            return False
        counts = self.opt.counts_for_sigma(sigma)
        if self.info is not None and not self.info.min_counts <= counts <= self.info.max_counts:
            self.commands_refused += 1
            self.cmd_fault = f"target {counts} is outside the controller's limits"
            return False
        try:
            await self._write(vp.encode(vp.TGT, counts))
        except OSError as exc:
            self.commands_refused += 1
            self.cmd_fault = f"command not applied: serial write failed: {exc}"
            return False
        self.tgt_sent += 1
        self._pending = (counts, time.monotonic())
        self.target_counts = counts
        self.sigma_target = sigma
        self.last_cmd_id = cmd_id
        self.cmd_fault = None
        self.commands_ok += 1
        return True

    def _ignore(self, reason: str, text: str) -> bool:
        self.commands_ignored[reason] = self.commands_ignored.get(reason, 0) + 1
        log.warning("%s", text.replace("  ", " "))
        return False

    # ------------------------------------------------------------ state

    def state(self) -> dict[str, Any] | None:
        """The `vsl/{vehicle}/state` payload as an object, or None before the Arduino was heard."""
        parts = self._state()
        return payloads.state_object(*parts) if parts is not None else None

    def _state(self) -> tuple[VslState, dict[str, Any]] | None:
        st = self.last_st
        if st is None:
            return None
        tgt = self.target_counts if self.target_counts is not None else st.tgt
        state = VslState(
            t=round(time.time(), 4),
            sigma_target=round(self.sigma_target if self.sigma_target is not None
                               else self.opt.sigma_for_counts(tgt), 5),
            sigma=round(self.opt.sigma_for_counts(st.enc), 5),
            encoder=st.enc,
            motor_target=tgt,
            load_n=round(self.opt.load_n(st.load_raw), 3),
            moving=bool(st.flags & vp.FLAG_MOVING) or tgt != st.tgt,
            fault=self.device_fault() or self.cmd_fault,
            last_cmd_id=self.last_cmd_id,
        )
        return state, {"serial": self.serial_up, "pwm": st.pwm, "flags": st.flags,
                       "bad_lines": self.bad_lines, "commands_ignored": dict(self.commands_ignored)}

    # ------------------------------------------------------------ MQTT

    async def _mqtt_loop(self) -> None:
        offline = payloads.encode_status(False)

        async def on_connect(client: aiomqtt.Client) -> None:
            self._client = client
            self.mqtt_up = True
            self.mqtt_connects += 1
            await client.subscribe(self.topic_cmd, qos=1)
            await client.publish(self.topic_status, payloads.encode_status(True), qos=1, retain=True)
            log.info("MQTT connected: %s", self.mqtt_url)

        async def serve(client: aiomqtt.Client) -> None:
            await run_together(self._publish_states(client), self._receive(client))

        async def goodbye(client: aiomqtt.Client) -> None:
            # a clean stop: say so (the will covers a crash)
            await client.publish(self.topic_status, offline, qos=1, retain=True)

        def on_disconnect(exc: BaseException | None) -> None:
            self._client = None
            self.mqtt_up = False

        await run_session(
            self.mqtt_url, serve,
            identifier=f"vsl-node-{self.vehicle}-{os.getpid()}-{id(self) & 0xFFFF:x}",
            will=offline_will(self.topic_status, offline),
            on_connect=on_connect, on_disconnect=on_disconnect, goodbye=goodbye,
            backoff_min_s=self.opt.reconnect_min_s, backoff_max_s=self.opt.reconnect_max_s,
            name="vsl-node", logger=log, keepalive=5, timeout=3.0)

    async def _receive(self, client: aiomqtt.Client) -> None:
        async for msg in client.messages:
            if not msg.topic.matches(self.topic_cmd):
                continue  # a broker that shares sessions (amqtt, empty client ids) may send more
            payload = msg.payload if isinstance(msg.payload, bytes | str) else b""
            await self.handle_command(payload, retained=bool(msg.retain))
            await self._publish_state(client)  # answer at once, not at the next tick

    async def _publish_states(self, client: aiomqtt.Client) -> None:
        period = 1.0 / self.opt.state_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            await self._publish_state(client)
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))

    async def _publish_state(self, client: aiomqtt.Client) -> None:
        parts = self._state()
        if parts is None:
            return
        await client.publish(self.topic_state, payloads.encode_state(*parts), qos=0, retain=True)
        self.states_published += 1
