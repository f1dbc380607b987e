"""Our physics as ArduPilot SITL's JSON backend: the real ArduCopter flies `FullModel`.

SITL started with `--model JSON:127.0.0.1` sends one servo frame per physics step to UDP
`json_port(instance)` (9002 + 10 x instance) from an ephemeral port: `<HHI16H>` = magic 18458,
frame rate (Hz), frame count, 16 PWM values in microseconds (magic 29569: 32 PWM values). The
physics answers each frame, to the address it came from, with one compact JSON line (ArduPilot's
parser rejects spaces):

    {"timestamp":s,"imu":{"gyro":[p,q,r],"accel_body":[x,y,z]},"position":[n,e,d],
     "velocity":[vn,ve,vd],"attitude":[roll,pitch,yaw]}

gyro and accel_body (specific force) in the body FRD frame, position and velocity NED, attitude
the FRD-in-NED Euler angles. SITL steps in lock-step with the answers, so this sets the pace:
`speedup` x real time (or as fast as it can with `speedup=0`).

Each frame: the PWM go through the motor model (`sim.motors.Quad`) into `FullModel.set_external`
(control "external"), `before_step(dt)` lets the world step the rest (the VSL hardware, the
LiCAS' centre of mass), the model advances 1 / frame_rate, and the answer is sent. A repeated
frame (SITL resends when an answer is late) is answered again without stepping.

With `rc_port`, it also plays the pilot's transmitter at ~50 Hz of simulated time: throttle low
while the motors are stopped (ArduCopter refuses to arm otherwise: "Throttle (RC3) is not
neutral"), sticks centred once they spin (throttle mid-stick: hold altitude), so LOITER and
POSHOLD hold position as on the aircraft (SITL's own RC input keeps the throttle low, and those
modes then descend).
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import struct
import time
from collections.abc import Callable
from typing import Any

from groundstation.devices import frames
from groundstation.sim.motors import Quad

log = logging.getLogger(__name__)

MAGIC_16 = 18458
MAGIC_32 = 29569
FRAME_16 = struct.Struct("<HHI16H")
FRAME_32 = struct.Struct("<HHI32H")
RC_HZ = 50.0
# sticks centred, throttle mid (or low); channels 5-8 at SITL's own defaults (no mode-switch change)
RC_CENTRED = struct.pack("<16H", 1500, 1500, 1500, 1500, 1800, 1000, 1000, 1800, *([1500] * 8))
RC_THROTTLE_LOW = struct.pack("<16H", 1500, 1500, 1000, 1500, 1800, 1000, 1000, 1800, *([1500] * 8))
SPINNING_PWM = 1050  # above this on any motor output the autopilot is armed (MOT_SPIN_ARM 0.10)


def parse_frame(data: bytes) -> tuple[int, int, tuple[int, ...]] | None:
    """(frame_rate, frame_count, pwm) of a SITL servo frame, or None if it is not one."""
    if len(data) == FRAME_16.size:
        magic, rate, count, *pwm = FRAME_16.unpack(data)
        return (rate, count, tuple(pwm)) if magic == MAGIC_16 else None
    if len(data) == FRAME_32.size:
        magic, rate, count, *pwm = FRAME_32.unpack(data)
        return (rate, count, tuple(pwm)) if magic == MAGIC_32 else None
    return None


def specific_force_frd(acc_enu: tuple[float, float, float], roll: float, pitch: float, yaw: float,
                       g: float) -> tuple[float, float, float]:
    """What an accelerometer reads (body FRD) for a world acceleration (ENU) and attitude (FLU/ENU)."""
    fx, fy, fz = frames.world_to_body((acc_enu[0], acc_enu[1], acc_enu[2] + g), roll, pitch, yaw)
    return fx, -fy, -fz  # FLU -> FRD


def sensor_json(model: Any, t: float, acc_enu: tuple[float, float, float]) -> bytes:
    """The JSON answer for the model's state (ENU/FLU converted to NED/FRD here)."""
    x, y, z = (float(v) for v in model.position)
    vx, vy, vz = (float(v) for v in model.velocity)
    roll, pitch, yaw = (float(v) for v in model.attitude)
    p, q, r = (float(v) for v in model.rates)
    f = specific_force_frd(acc_enu, roll, pitch, yaw, model.params.g)
    yaw_ned = math.atan2(math.sin(math.pi / 2 - yaw), math.cos(math.pi / 2 - yaw))
    msg = {
        "timestamp": t,
        "imu": {"gyro": [p, -q, -r], "accel_body": list(f)},
        "position": [y, x, -z],
        "velocity": [vy, vx, -vz],
        "attitude": [roll, -pitch, yaw_ned],
    }
    return (json.dumps(msg, separators=(",", ":")) + "\n").encode()


class SitlBackend(asyncio.DatagramProtocol):
    """The JSON physics server for one SITL instance.

    Args:
        model: a `sim.dynamics.FullModel`; it is put in control "external".
        port: UDP port to listen on (`sim.sitl.json_port(instance)`).
        speedup: simulated seconds per wall second (0: as fast as possible).
        before_step: called with dt before each model step (the world's other devices).
        motors: the motor model (default: the paper's quad, `Quad.for_sim`).
        rc_port: SITL's RC input port (`sim.sitl.rc_port(instance)`): send centred sticks there.
    """

    def __init__(self, model: Any, port: int, speedup: float = 1.0,
                 before_step: Callable[[float], None] | None = None, motors: Quad | None = None,
                 rc_port: int | None = None) -> None:
        self.model = model
        self.port = port
        self.speedup = speedup
        self.before_step = before_step
        self.motors = motors or Quad.for_sim(model.params)
        self.transport: asyncio.DatagramTransport | None = None
        self.rc_port = rc_port
        self._next_rc = 0.0
        self.frames = 0
        self.rejected = 0
        self.duplicates = 0
        self.pwm: tuple[int, ...] = ()
        self.t = 0.0  # simulated time of the answers, s
        self.connected = asyncio.Event()
        self._last_count: int | None = None
        self._last_answer = b""
        self._wall0: float | None = None
        self._sim0 = 0.0
        model.control = "external"

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", self.port))

    async def stop(self) -> None:
        if self.transport is not None:
            self.transport.close()
            self.transport = None

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:  # type: ignore[override]
        frame = parse_frame(data)
        if frame is None:
            self.rejected += 1
            return
        rate, count, pwm = frame
        if rate <= 0:
            self.rejected += 1
            return
        if count == self._last_count and self._last_answer:
            self.duplicates += 1
            self._send(self._last_answer, addr)
            return
        if self._last_count is not None and count < self._last_count:
            log.info("sitl: frame count went back (%d -> %d): SITL restarted", self._last_count, count)
            self._wall0 = None
        self._last_count = count
        try:
            answer = self._step(1.0 / rate, pwm)
        except Exception:  # a bad step must not silence the autopilot's sensors
            log.exception("sitl: physics step failed")
            self.rejected += 1
            return
        self._last_answer = answer
        self.frames += 1
        if self.rc_port is not None and self.t >= self._next_rc:
            self._next_rc = self.t + 1.0 / RC_HZ
            spinning = any(p > SPINNING_PWM for p in self.pwm[:4])
            self._send(RC_CENTRED if spinning else RC_THROTTLE_LOW, ("127.0.0.1", self.rc_port))
        self._paced_send(answer, addr)
        if not self.connected.is_set():
            self.connected.set()

    def _step(self, dt: float, pwm: tuple[int, ...]) -> bytes:
        m = self.model
        self.pwm = pwm
        thrust, torque = self.motors.step(pwm[:4], dt)
        spinning = thrust > 0.0
        if spinning != m.armed:
            m.armed = spinning
        m.set_external(thrust, torque)
        if self.before_step is not None:
            self.before_step(dt)
        v0 = m.velocity
        m.step(dt)
        v1 = m.velocity
        acc = ((v1[0] - v0[0]) / dt, (v1[1] - v0[1]) / dt, (v1[2] - v0[2]) / dt)
        self.t += dt
        return sensor_json(m, self.t, (float(acc[0]), float(acc[1]), float(acc[2])))

    def _paced_send(self, answer: bytes, addr: tuple[str, int]) -> None:
        if self.speedup <= 0:
            self._send(answer, addr)
            return
        now = time.monotonic()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, self.t
        ahead = (self.t - self._sim0) / self.speedup - (now - self._wall0)
        if ahead > 0.001:
            asyncio.get_running_loop().call_later(ahead, self._send, answer, addr)
        else:
            if ahead < -0.5:  # far behind (a busy machine): do not race to catch up
                self._wall0, self._sim0 = now, self.t
            self._send(answer, addr)

    def _send(self, data: bytes, addr: tuple[str, int]) -> None:
        if self.transport is not None:
            self.transport.sendto(data, addr)
