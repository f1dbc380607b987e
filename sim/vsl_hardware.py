"""The simulated VSL actuator: geared DC motor, MD31C driver, Arduino PID, HX711 load cell, serial.

What is simulated, from the frame down (numbers are the parts' data where published, our
estimates where not; all are in `VslHardwareParams`):

- **GB37Y3530-12V-90E** geared DC motor, modelled at the output shaft: 12 V, 90:1, no-load
  110 rpm (11.5 rad/s), stall torque 1.47 N m (15 kg cm), so back-EMF/torque constant
  `k = 12 V / 11.5 rad/s = 1.04 N m/A` and winding resistance `R = k * 12 / 1.47 = 8.5 ohm`;
  reflected inertia 0.024 kg m^2 (rotor ~3e-6 kg m^2 x 90^2), gearbox Coulomb friction 0.04 N m.
  Hall encoder on the motor shaft: 11 pulses per motor revolution, read in quadrature (x4)
  by the Arduino: **11 x 4 x 90 = 3960 counts per output revolution**.
- **Pololu MD31C** driver: PWM -255..255 from the Arduino, output `V = 12 V * pwm / 255`
  (saturates at the supply), a dead band of 6/255 where the H-bridge does not switch.
- **Arduino PID** (500 Hz) on the motor position towards the target: PWM = Kp e + Ki int(e) -
  Kd d(enc)/dt, saturated at +-255; anti-windup by conditional integration (the integrator
  only runs while the output is not saturated and the error is inside a 600-count band) and
  a clamp on its contribution. In-position band +-25 counts (the `moving` flag).
- **The ropes**: normalised twist `x = enc / rigid_counts` (0 flexible, 1 the maximum safe
  twist before the material saturates); sigma = `devices.vsl.serial.sigma_from_twist(x)`
  (a smoothstep: slack first, then the vertebrae lock, then saturation). The twisted ropes
  pull internally with `F_int = 60 N * x^2` (steeper past x = 1); twisting them back-drives
  the motor with `tau = 2.5 mm * (F_int + tension)`, so a payload raises the torque demand a
  little: the transition to 95 % takes ~7.8 s with 0 kg and with 2 kg at the tip.
- **HX711 + 20 kg load cell** between frame and link: 80 samples/s, raw counts
  `offset + scale * (F_int + tension) + noise` (defaults: offset 8750, 10690 counts/N
  (1 mV/V, gain 128), noise 120 counts rms): mostly the link's internal effort to stay
  rigid, plus the payload's pull (`tension_n`, a callable, e.g. `model.link_tension_n`).

Firmware behaviour (docs/vsl-serial-protocol.md): ignores and counts lines with a bad
checksum or syntax; refuses (NAK) a target outside its hard limits; keeps its target across
a serial reconnect (and across `reboot()`, from EEPROM); state lines at 50 Hz.

Serial: `await start()` (or `serve_tcp()`) makes it reachable as the pyserial URL
`socket://127.0.0.1:PORT` (`url`); `serve_pty()` as a pty path. Time: `step(dt)` (steppable,
as fast as the CPU allows) or `start_clock(clock)` (a thread following a clock's `now()`,
real time by default). `await stop()` / `close()` end it.

Never imports `groundstation/`.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import selectors
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from groundstation.devices.vsl import serial as vp

COUNTS_PER_REV = 11 * 4 * 90  # 3960: 11 PPR hall encoder, quadrature x4, 90:1 gearbox
G = 9.81


class Clock(Protocol):
    def now(self) -> float: ...


class _MonotonicClock:
    def now(self) -> float:
        return time.monotonic()


@dataclass
class VslHardwareParams:
    """Every constant of the simulated VSL actuator (defaults documented in the module)."""

    supply_v: float = 12.0
    no_load_rad_s: float = 110.0 * 2 * math.pi / 60.0
    stall_torque_nm: float = 1.47
    inertia: float = 0.024  # kg m^2 at the output shaft
    friction_nm: float = 0.04  # Coulomb, gearbox
    viscous: float = 0.002  # N m s/rad
    deadband_pwm: int = 6
    counts_per_rev: int = COUNTS_PER_REV
    rigid_counts: int = 58000  # maximum safe twist (~14.6 output turns); tuned for ~7.8 s
    limit_min_counts: int = -990  # firmware hard limits (a quarter turn below flexible,
    limit_max_counts: int = 59500  # ~2.6 % past the maximum safe twist)
    kp: float = 0.45  # PWM per count
    ki: float = 1.2  # PWM per count second
    kd: float = 0.012  # PWM per count/s
    i_band_counts: int = 600
    i_max_pwm: float = 120.0
    pid_hz: float = 500.0
    in_position_counts: int = 25
    rope_force_n: float = 60.0  # internal rope tension at the maximum safe twist
    rope_radius_m: float = 0.0025  # torque arm of the twisted ropes on the drum
    link_mass_kg: float = 1.0  # link below the load cell, for the default tension
    hx711_offset: int = 8750
    hx711_scale: float = 10690.0  # counts per N
    hx711_noise: float = 120.0  # counts rms
    hx711_hz: float = 80.0
    state_hz: float = 50.0
    fw: str = "vsl-fw-1.2"


class VslHardware:
    """The simulated VSL actuator and its Arduino firmware.

    Args:
        params: physical and firmware constants.
        tension_n: callable returning the pull of the payload/link on the frame, N (e.g.
            `model.link_tension_n`); default `(payload_kg + link_mass_kg) * g`.
        payload_kg: used by the default tension.
        seed: load-cell noise seed.
        start_counts: the motor position (and EEPROM target) at power-up.
    """

    def __init__(
        self,
        params: VslHardwareParams | None = None,
        tension_n: Callable[[], float] | None = None,
        payload_kg: float = 0.0,
        seed: int = 0,
        start_counts: int = 0,
    ) -> None:
        self.p = params or VslHardwareParams()
        self.tension_fn = tension_n
        self.payload_kg = payload_kg
        self._rng = random.Random(seed)
        self._lock = threading.RLock()
        p = self.p
        self._k = p.supply_v / p.no_load_rad_s
        self._r = self._k * p.supply_v / p.stall_torque_nm
        self.t = 0.0
        self.theta = start_counts * 2 * math.pi / p.counts_per_rev  # output shaft, rad
        self.omega = 0.0
        self.target = start_counts
        self._eeprom_target = start_counts
        self.pwm = 0
        self._integ = 0.0
        self._prev_enc = start_counts
        self._sat_time = 0.0
        self._next_pid = 0.0
        self._next_state = 0.0
        self._next_hx = 0.0
        self._load_raw = p.hx711_offset
        self._load_new = False
        self._bad_since_state = False
        self.bad_lines = 0
        self.lines_ok = 0
        self.refused = 0
        self.last_tension_n = 0.0
        self._rx_lines: deque[bytes] = deque(maxlen=256)
        self._tx: deque[bytes] = deque(maxlen=512)
        # serial plumbing (I/O thread)
        self.on_line: Callable[[bytes], None] | None = None  # called in the I/O thread
        self._sel: selectors.DefaultSelector | None = None
        self._io_thread: threading.Thread | None = None
        self._io_stop = threading.Event()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._pty_master: int | None = None
        self.pty_path: str | None = None
        self._rx_partial = bytearray()
        self.connections = 0
        self.busy_refused = 0
        self._run_thread: threading.Thread | None = None
        self._run_stop = threading.Event()
        self.url: str | None = None  # set by start(): the pyserial URL of the serial port

    # ------------------------------------------------------------ what the dynamics read

    @property
    def encoder(self) -> int:
        return int(math.floor(self.theta * self.p.counts_per_rev / (2 * math.pi) + 0.5))

    @property
    def twist(self) -> float:
        """Normalised twist, 0 flexible .. 1 the maximum safe twist."""
        return self.encoder / self.p.rigid_counts

    @property
    def sigma(self) -> float:
        """Stiffness measured from the encoder, 0..1 (what `model.sigma` takes)."""
        return vp.sigma_from_twist(self.twist)

    @property
    def moving(self) -> bool:
        return abs(self.target - self.encoder) > self.p.in_position_counts

    def rope_force_n(self) -> float:
        x = max(0.0, self.theta * self.p.counts_per_rev / (2 * math.pi) / self.p.rigid_counts)
        f = self.p.rope_force_n * x * x
        if x > 1.0:  # past the safe twist the material saturates: it stiffens fast
            f += 20.0 * self.p.rope_force_n * (x - 1.0)
        return f

    def tension(self) -> float:
        if self.tension_fn is not None:
            try:
                v = float(self.tension_fn())
            except Exception:
                v = math.nan
            return v if math.isfinite(v) else 0.0
        return (self.payload_kg + self.p.link_mass_kg) * G

    # ------------------------------------------------------------ time

    def step(self, dt: float) -> None:
        """Advance the motor, firmware and sensors by `dt` seconds (sub-stepped at 0.5 ms)."""
        with self._lock:
            self._process_rx()
            end = self.t + max(0.0, dt)
            h = 0.0005
            while self.t < end - 1e-12:
                d = min(h, end - self.t)
                self._physics(d)
                self.t += d
                if self.t >= self._next_pid - 1e-12:
                    self._next_pid += 1.0 / self.p.pid_hz
                    self._process_rx()
                    self._pid(1.0 / self.p.pid_hz)
                if self.t >= self._next_hx - 1e-12:
                    self._next_hx += 1.0 / self.p.hx711_hz
                    self._sample_hx711()
                if self.t >= self._next_state - 1e-12:
                    self._next_state += 1.0 / self.p.state_hz
                    self._emit(self.state_line().encode())
        self._kick_io()

    def advance_to(self, t: float) -> None:
        """Step until the hardware's time is `t` (a clock's `now()`)."""
        if t > self.t:
            self.step(t - self.t)

    async def start(self, host: str = "127.0.0.1", port: int = 0) -> str:
        """Serve the serial port on TCP loopback; returns (and sets) `url`, `socket://HOST:PORT`.

        The caller steps the hardware (`step(dt)`), or calls `start_clock()` to let a thread
        follow a clock.
        """
        real = await asyncio.to_thread(self.serve_tcp, host, port)
        self.url = f"socket://{host}:{real}"
        return self.url

    async def stop(self) -> None:
        """Stop the clock thread (if any) and close every serial endpoint."""
        await asyncio.to_thread(self.close)

    def start_clock(self, clock: Clock | None = None, period_s: float = 0.002) -> None:
        """Run in a thread following `clock.now()` (default: real time from now).

        Args:
            clock: anything with `now()` in seconds (sim.clock.RealClock or SteppedClock).
            period_s: how often the thread catches up with the clock.
        """
        if self._run_thread is not None:
            return
        clk: Clock = clock or _MonotonicClock()
        offset = self.t - clk.now()
        self._run_stop.clear()

        def loop() -> None:
            while not self._run_stop.is_set():
                self.advance_to(clk.now() + offset)
                self._run_stop.wait(period_s)

        self._run_thread = threading.Thread(target=loop, name="vsl-hw", daemon=True)
        self._run_thread.start()

    def close(self) -> None:
        """Stop the clock thread and close every serial endpoint (synchronous)."""
        self._run_stop.set()
        if self._run_thread is not None:
            self._run_thread.join(2.0)
            self._run_thread = None
        self.stop_serving()

    def _physics(self, dt: float) -> None:
        p = self.p
        pwm = self.pwm if abs(self.pwm) > p.deadband_pwm else 0
        v = p.supply_v * pwm / 255.0
        i = (v - self._k * self.omega) / self._r
        tau_motor = self._k * i
        tension = self.tension()
        self.last_tension_n = tension
        # the twisted ropes back-drive the drum towards flexible
        tau_rope = p.rope_radius_m * (self.rope_force_n() + max(0.0, tension))
        if self.theta <= 0.0:
            tau_rope *= max(0.0, 1.0 + self.theta * 10.0)  # untwisted: nothing left to pull
        tau = tau_motor - tau_rope - p.viscous * self.omega
        # Coulomb friction with stiction: the drum stays put while |tau| is below it
        if abs(self.omega) < 1e-3 and abs(tau) <= p.friction_nm:
            self.omega = 0.0
            return
        tau -= math.copysign(p.friction_nm, self.omega if abs(self.omega) >= 1e-3 else tau)
        self.omega += tau / p.inertia * dt
        self.theta += self.omega * dt

    def _pid(self, dt: float) -> None:
        p = self.p
        enc = self.encoder
        e = self.target - enc
        d_enc = (enc - self._prev_enc) / dt
        self._prev_enc = enc
        u = p.kp * e + self._integ - p.kd * d_enc
        saturated = abs(u) >= 255.0
        if not saturated and abs(e) < p.i_band_counts:
            self._integ += p.ki * e * dt
            self._integ = max(-p.i_max_pwm, min(p.i_max_pwm, self._integ))
        elif abs(e) >= p.i_band_counts:
            self._integ = 0.0  # a new step: start the integral over
        u = p.kp * e + self._integ - p.kd * d_enc
        self.pwm = int(max(-255, min(255, round(u))))
        if abs(self.pwm) >= 255 and abs(d_enc) < 50:
            self._sat_time += dt
        else:
            self._sat_time = 0.0

    def _sample_hx711(self) -> None:
        p = self.p
        force = self.rope_force_n() + self.last_tension_n
        raw = p.hx711_offset + p.hx711_scale * force + self._rng.gauss(0.0, p.hx711_noise)
        self._load_raw = int(max(-(2**23), min(2**23 - 1, round(raw))))
        self._load_new = True

    def flags(self) -> int:
        f = 0
        if self.moving:
            f |= vp.FLAG_MOVING
        if abs(self.pwm) >= 255:
            f |= vp.FLAG_SATURATED
        if not self._load_new:
            f |= vp.FLAG_LOAD_STALE
        if self._bad_since_state:
            f |= vp.FLAG_BAD_LINE
        if self._sat_time > 2.0:
            f |= vp.FLAG_STALL
        return f

    def state_line(self) -> vp.StateLine:
        ms = int(round(self.t * 1000.0)) & 0xFFFFFFFF
        line = vp.StateLine(ms, self.encoder, self.target, self.pwm, self._load_raw, self.flags())
        self._load_new = False
        self._bad_since_state = False
        return line

    def info_line(self) -> vp.InfoLine:
        p = self.p
        return vp.InfoLine(p.fw, p.counts_per_rev, p.limit_min_counts, p.limit_max_counts,
                           int(p.state_hz), self.bad_lines)

    # ------------------------------------------------------------ firmware: commands

    def reboot(self) -> None:
        """A firmware reset: the PID restarts from the target saved in EEPROM."""
        with self._lock:
            self.target = self._eeprom_target
            self._integ = 0.0
            self.pwm = 0
            self._emit(vp.encode(vp.BOOT, self.p.fw))

    def _process_rx(self) -> None:
        while self._rx_lines:
            self._handle_line(self._rx_lines.popleft())

    def _handle_line(self, raw: bytes) -> None:
        try:
            kind, fields = vp.decode(raw)
            if kind == vp.TGT:
                (counts,) = vp.ints(fields, 1, kind)
            elif kind in (vp.QRY, vp.INF, vp.STOP):
                vp.ints(fields, 0, kind)
            else:
                raise vp.ProtocolError(f"unknown line type {kind}")
        except vp.ProtocolError:
            self.bad_lines += 1
            self._bad_since_state = True
            return
        self.lines_ok += 1
        if kind == vp.TGT:
            if not self.p.limit_min_counts <= counts <= self.p.limit_max_counts:
                self.refused += 1
                self._emit(vp.encode(vp.NAK, vp.TGT, "LIMIT"))
                return
            self.target = counts
            self._eeprom_target = counts
            self._emit(vp.encode(vp.ACK, vp.TGT, counts))
        elif kind == vp.QRY:
            self._emit(vp.encode(vp.CUR, self.target, self.encoder))
        elif kind == vp.INF:
            self._emit(self.info_line().encode())
        elif kind == vp.STOP:
            self.target = self.encoder
            self._eeprom_target = self.target
            self._emit(vp.encode(vp.ACK, vp.STOP, self.target))

    def feed(self, data: bytes) -> None:
        """Bytes from the host, as the UART would receive them (tests may call it directly)."""
        with self._lock:
            self._rx_partial.extend(data)
            while True:
                nl = self._rx_partial.find(b"\n")
                if nl < 0:
                    if len(self._rx_partial) > 4 * vp.MAX_LINE:  # no newline: a firmware drops it
                        self._rx_partial.clear()
                        self.bad_lines += 1
                        self._bad_since_state = True
                    break
                line = bytes(self._rx_partial[: nl + 1])
                del self._rx_partial[: nl + 1]
                if line.strip():
                    self._rx_lines.append(line)
                    cb = self.on_line
                    if cb is not None:
                        cb(line)

    def write_raw(self, data: bytes) -> None:
        """Put raw bytes on the UART (noise, a corrupted line) for tests of the host side."""
        with self._lock:
            self._tx.append(data)
        self._kick_io()

    def take_output(self) -> list[bytes]:
        """Lines the firmware has written and no serial endpoint has taken (tests)."""
        with self._lock:
            out = list(self._tx)
            self._tx.clear()
            return out

    def _emit(self, line: bytes) -> None:
        if self._client is None and self._pty_master is None and self._sel is not None:
            return  # serving, but nobody connected: the UART's bytes are lost
        self._tx.append(line)

    # ------------------------------------------------------------ serial endpoints

    def serve_tcp(self, host: str = "127.0.0.1", port: int = 0) -> int:
        """Listen for one serial client at a time; returns the port (`socket://host:port`).

        Like a serial device, it opens once: a second connection is closed at once while the
        first is open. `drop_client()` or `stop_serving()` simulate the cable being pulled.
        """
        ls = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        ls.bind((host, port))
        ls.listen(2)
        ls.setblocking(False)
        self._ensure_io()
        with self._lock:
            self._listener = ls
        self._call_io(lambda sel: sel.register(ls, selectors.EVENT_READ, "accept"))
        return int(ls.getsockname()[1])

    def serve_pty(self) -> str:
        """Open a pseudo-terminal; returns the path to give pyserial (`/dev/pts/N`)."""
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self.pty_path = os.ttyname(slave)
        self._pty_slave = slave  # kept open so the master never sees EIO between clients
        self._ensure_io()
        with self._lock:
            self._pty_master = master
        self._call_io(lambda sel: sel.register(master, selectors.EVENT_READ, "pty"))
        return self.pty_path

    def drop_client(self) -> None:
        """Close the current serial connection (the cable was pulled); keep listening."""
        def do(sel: selectors.BaseSelector) -> None:
            self._close_client(sel)
        self._call_io(do)

    def stop_serving(self) -> None:
        """Close the listener, the connection and the pty; stop the I/O thread."""
        if self._io_thread is None:
            return
        self._io_stop.set()
        self._kick_io()
        self._io_thread.join(2.0)
        self._io_thread = None

    def _ensure_io(self) -> None:
        if self._io_thread is not None:
            return
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._io_stop.clear()
        self._io_calls: deque[Callable[[selectors.BaseSelector], Any]] = deque()
        self._io_thread = threading.Thread(target=self._io_loop, name="vsl-serial", daemon=True)
        self._io_thread.start()

    def _call_io(self, fn: Callable[[selectors.BaseSelector], Any]) -> None:
        done = threading.Event()

        def wrapped(sel: selectors.BaseSelector) -> None:
            try:
                fn(sel)
            finally:
                done.set()

        self._io_calls.append(wrapped)
        self._kick_io()
        done.wait(2.0)

    def _kick_io(self) -> None:
        if self._io_thread is not None:
            try:
                self._wake_w.send(b"x")
            except OSError:
                pass

    def _close_client(self, sel: selectors.BaseSelector) -> None:
        c = self._client
        if c is not None:
            try:
                sel.unregister(c)
            except (KeyError, ValueError):
                pass
            c.close()
            with self._lock:
                self._client = None
                self._tx.clear()

    def _io_loop(self) -> None:
        sel = self._sel
        assert sel is not None
        try:
            while not self._io_stop.is_set():
                while self._io_calls:
                    self._io_calls.popleft()(sel)
                self._flush_tx()
                for key, _ in sel.select(timeout=0.05):
                    tag = key.data
                    if tag == "wake":
                        try:
                            while self._wake_r.recv(4096):
                                pass
                        except BlockingIOError:
                            pass
                    elif tag == "accept":
                        self._accept(sel)
                    elif tag == "client":
                        self._read_client(sel)
                    elif tag == "pty":
                        self._read_pty()
        finally:
            self._close_client(sel)
            if self._listener is not None:
                self._listener.close()
                self._listener = None
            if self._pty_master is not None:
                os.close(self._pty_master)
                os.close(self._pty_slave)
                self._pty_master = None
            sel.close()
            self._sel = None

    def _accept(self, sel: selectors.BaseSelector) -> None:
        assert self._listener is not None
        try:
            conn, _ = self._listener.accept()
        except BlockingIOError:
            return
        if self._client is not None:
            # a serial port opens once: a second opener is refused while the first holds it
            # (and on a shared machine a stray client reusing our port cannot steal it)
            self.busy_refused += 1
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        with self._lock:
            self._client = conn
            self._rx_partial.clear()
            self.connections += 1
        sel.register(conn, selectors.EVENT_READ, "client")

    def _read_client(self, sel: selectors.BaseSelector) -> None:
        c = self._client
        if c is None:
            return
        try:
            data = c.recv(4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._close_client(sel)
            return
        self.feed(data)

    def _read_pty(self) -> None:
        assert self._pty_master is not None
        try:
            data = os.read(self._pty_master, 4096)
        except (BlockingIOError, OSError):
            return
        if data:
            self.feed(data)

    def _flush_tx(self) -> None:
        with self._lock:
            if not self._tx:
                return
            data = b"".join(self._tx)
            self._tx.clear()
            client, master = self._client, self._pty_master
        if client is not None:
            try:
                client.sendall(data)  # small lines on loopback: the kernel buffer takes them
            except OSError:
                pass
        elif master is not None:
            try:
                os.write(master, data)
            except OSError:
                pass  # nobody reads the pty: the UART's bytes are lost
