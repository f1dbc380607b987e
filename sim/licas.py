"""The simulated LiCAS control program (the A1 dual arm at the VSL tip), over the real ECI UDP.

It listens for control references (ECI, mode 1 joint position) and op-codes, moves its arms with
the playTime interpolation and second-order servos (speed-limited, within the A1 joint limits),
and sends feedback at 100 Hz. Like the real program it stops when the ground station's keep-alive
(op-code 0) has been missing for 1.5 s, and recovers when it returns; op-code -1 terminates it.

Kinematic convention (also docs/teleop.md). Manipulator base frame = the heading frame, FLU
(x forward, y left, z up), origin at the arms' base centre (the VSL tip); the left shoulder is at
(0, +0.14, 0), the right at (0, -0.14, 0). With all joints at 0 an arm hangs straight down. With
`P(a)` the rotation about +y that takes (0, 0, -1) to (sin a, 0, -cos a) (positive = forward),
`Rx` and `Rz` the usual right-handed rotations, the tool tip w.r.t. its shoulder is

    p = P(q1) [ (0, 0, -0.04) + Rx(q2) Rz(q3) ( (0, 0, -0.143) + P(q4) (0, 0, -0.132) ) ]

q1 shoulder pitch (forward +), q2 shoulder roll (+ towards +y: outward for the left arm, inward
for the right one, hence the mirrored q2 limits), q3 upper-arm yaw, q4 elbow (forward +).

Usable on its own in users' tests:

    sim = LicasSim(ref_addr=("127.0.0.1", 0), opcode_addr=("127.0.0.1", 0), feedback_to=(...))
    await sim.start(); ... sim.ref_port ...; await sim.stop()
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from groundstation.devices.licas.codec import (
    FEEDBACK,
    MODE_JOINT_POSITION,
    OPCODE_KEEPALIVE,
    OPCODE_TERMINATE,
    LicasDecodeError,
    decode_opcode,
    unpack_reference,
)
from groundstation.devices.udp import bound_port, open_receiver, open_sender, send_quietly

log = logging.getLogger(__name__)

SHOULDER_Y = 0.14
SEGMENTS = (0.04, 0.143, 0.132)
DEG = math.pi / 180.0
# LiCAS A1 joint limits, rad, [left q1..q4, right q1..q4]
Q_MIN = np.array([-90, -20, -90, -150, -90, -90, -90, -150], dtype=float) * DEG
Q_MAX = np.array([90, 90, 90, 150, 90, 20, 90, 150], dtype=float) * DEG
KEEPALIVE_TIMEOUT_S = 1.5
# the servos' integration step (`_advance`): exact for a held setpoint, so it can be coarse;
# a reference integrates the arms up to its arrival first only if they are a step behind
SERVO_STEP_S = 0.005


def _p(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def arm_points(q: tuple[float, ...] | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shoulder-relative (roll joint, elbow, tool tip) of one arm, base-frame FLU metres.

    Args:
        q: the arm's 4 joints, rad.
    """
    l0, l1, l2 = SEGMENTS
    down = np.array([0.0, 0.0, -1.0])
    r1 = _p(float(q[0]))
    r2 = r1 @ _rx(float(q[1])) @ _rz(float(q[2]))
    roll = r1 @ (l0 * down)
    elbow = roll + r2 @ (l1 * down)
    tip = elbow + r2 @ _p(float(q[3])) @ (l2 * down)
    return roll, elbow, tip


def forward_kinematics(q: tuple[float, ...] | np.ndarray) -> tuple[float, float, float]:
    """The tool tip w.r.t. the shoulder (the feedback's pL / pR), m.

    Args:
        q: the arm's 4 joints, rad.
    """
    tip = arm_points(q)[2]
    return float(tip[0]), float(tip[1]), float(tip[2])


class LicasSim:
    """The LiCAS control program.

    Args:
        ref_addr: where control references are received (port 0: ephemeral, see `ref_port`).
        opcode_addr: where op-codes and the keep-alive are received.
        feedback_to: where feedback is sent (None: nowhere until `set_feedback_to`).
        feedback_hz: feedback rate.
        wn: servo natural frequency, rad/s (critically damped second order).
        max_speed: joint speed limit, rad/s.
        payload_kg: total mass at the VSL tip (the arms included), for `com_offset`.
        upper_arm_kg: moving mass of each upper arm (at its middle).
        forearm_kg: moving mass of each forearm with its tool (at 2/3 of its length).
        record: keep every applied reference in `history` as (monotonic t, playTime, q[8]).
        clock: monotonic seconds; a test can pass its own and drive `step_to` by hand.
    """

    def __init__(
        self,
        ref_addr: tuple[str, int] = ("127.0.0.1", 23000),
        opcode_addr: tuple[str, int] = ("127.0.0.1", 22000),
        feedback_to: tuple[str, int] | None = ("127.0.0.1", 24003),
        feedback_hz: float = 100.0,
        wn: float = 40.0,
        max_speed: float = 6.0,
        payload_kg: float = 2.0,
        upper_arm_kg: float = 0.25,
        forearm_kg: float = 0.2,
        record: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._clock = clock
        self.ref_addr = ref_addr
        self.opcode_addr = opcode_addr
        self.feedback_to = feedback_to
        self.feedback_hz = feedback_hz
        self.wn = wn
        self.max_speed = max_speed
        self.payload_kg = payload_kg
        self.upper_arm_kg = upper_arm_kg
        self.forearm_kg = forearm_kg
        self.q = np.zeros(8)
        self.dq = np.zeros(8)
        self.tau = np.zeros(8)
        self._seg_t0 = 0.0
        self._seg_T = 0.0
        self._seg_from = np.zeros(8)
        self._seg_to = np.zeros(8)
        self.status = "idle"  # "running", "stopped" (keep-alive lost), "terminated"
        self.last_keepalive: float | None = None
        self.refs_applied = 0
        self.refs_ignored = 0
        self.rejected: dict[str, int] = {}
        self.opcodes: list[int] = []
        self.keepalives = 0
        self.feedback_sent = 0
        self.last_ref: np.ndarray | None = None
        self.record = record
        self.history: list[tuple[float, float, tuple[float, ...]]] = []
        self._packet_id = 0
        self._com: tuple[float, float] | None = None  # com_offset() cache, reset when the arms move
        self._com_q: np.ndarray | None = None
        self._t = 0.0
        self._transports: list[Any] = []
        self._fb_sock: Any = None
        self._task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------ lifecycle

    @property
    def stopped(self) -> bool:
        """True while references are ignored (keep-alive lost or terminated)."""
        return self.status in ("stopped", "terminated")

    @property
    def ref_port(self) -> int:
        return bound_port(self._transports[0])

    @property
    def opcode_port(self) -> int:
        return bound_port(self._transports[1])

    async def start(self) -> None:
        """Bind the sockets and start the control loop (the keep-alive grace starts now)."""
        t_ref, _ = await open_receiver(self.ref_addr, self._on_reference)
        t_op, _ = await open_receiver(self.opcode_addr, self._on_opcode)
        self._transports = [t_ref, t_op]
        if self.feedback_to is not None:
            self._fb_sock = open_sender(self.feedback_to)
        now = self._clock()
        self._t = now
        self.last_keepalive = now
        self._seg_t0 = now
        self._seg_from = self.q.copy()
        self._seg_to = self.q.copy()
        self.status = "running"
        self._task = asyncio.get_running_loop().create_task(self._run(), name="licas-sim")

    def set_feedback_to(self, addr: tuple[str, int]) -> None:
        """Send feedback to another address from now on (e.g. a ground station bound to port 0)."""
        self.feedback_to = addr
        if self._fb_sock is not None:
            self._fb_sock.close()
        self._fb_sock = open_sender(addr)

    async def stop(self) -> None:
        """Stop the loop and close the sockets."""
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        for t in self._transports:
            t.close()
        if self._fb_sock is not None:
            self._fb_sock.close()
            self._fb_sock = None

    async def __aenter__(self) -> LicasSim:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------ inputs

    def _count(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def _on_reference(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            v = unpack_reference(data)
        except LicasDecodeError as exc:
            self._count(exc.reason)
            return
        if v[0] != MODE_JOINT_POSITION:
            self._count("unsupported_mode")  # the simulator implements joint position only
            return
        if self.stopped:
            self.refs_ignored += 1
            return
        now = self._clock()
        if now - self._t >= SERVO_STEP_S:  # (within that, the new segment starts where the old one is)
            self._advance(now)
        target = np.clip(np.array(v[8:16]), Q_MIN, Q_MAX)
        self._seg_from = self._setpoint(now)
        self._seg_to = target
        self._seg_t0 = now
        self._seg_T = max(float(v[1]), 0.0)
        self.last_ref = target
        self.refs_applied += 1
        if self.record:
            self.history.append((now, float(v[1]), tuple(v[8:16])))

    def _on_opcode(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            op = decode_opcode(data)
        except LicasDecodeError as exc:
            self._count("opcode_" + exc.reason)
            return
        if self.status == "terminated":
            return
        self.opcodes.append(op.code)
        if op.code == OPCODE_KEEPALIVE:
            self.keepalives += 1
            self.last_keepalive = self._clock()
            if self.status == "stopped":
                self.status = "running"
                self._hold_here(self._clock())
                log.warning("LiCAS sim: keep-alive back: running, references accepted again")
        elif op.code == OPCODE_TERMINATE:
            self.status = "terminated"
            log.warning("LiCAS sim: terminate (-1) received: control program stopped")
        else:
            log.info("LiCAS sim: task op-code %d received", op.code)

    # ------------------------------------------------------------ dynamics

    def _setpoint(self, t: float) -> np.ndarray:
        if self._seg_T <= 0.0 or t >= self._seg_t0 + self._seg_T:
            return self._seg_to.copy()
        a = max(0.0, (t - self._seg_t0) / self._seg_T)
        return self._seg_from + a * (self._seg_to - self._seg_from)

    def _hold_here(self, t: float) -> None:
        self._seg_from = self.q.copy()
        self._seg_to = self.q.copy()
        self._seg_t0 = t
        self._seg_T = 0.0

    def _advance(self, t: float, max_dt: float = SERVO_STEP_S) -> None:
        """Integrate the servos up to time `t` in steps of at most `max_dt`.

        Each step solves the critically damped servo exactly for the setpoint at the step's
        end (x = q - s: x(h) = (x0 + (v0 + wn x0) h) e^(-wn h)), then applies the speed limit
        and the joint limits: exact at any step for a held setpoint, so 5 ms steps (two per
        feedback period) do what 1 ms Euler steps did at a fifth of the cost (the simulator's
        event loop also paces ArduCopter SITL's 800 Hz physics).
        """
        total = t - self._t
        if total <= 0:
            return
        if total > 0.5:  # a stalled loop: do not integrate a huge gap
            self._t = t - 0.5
            total = 0.5
        n = max(1, math.ceil(total / max_dt))
        h = total / n
        wn = self.wn
        decay = math.exp(-wn * h)
        for k in range(1, n + 1):
            s = self._setpoint(self._t + k * h)
            x0 = self.q - s
            c = self.dq + wn * x0
            dq = (self.dq - (wn * h) * c) * decay
            fast = np.abs(dq) > self.max_speed
            if fast.any():  # at the speed limit the joint moves at exactly that speed
                dq = np.clip(dq, -self.max_speed, self.max_speed)
                q = np.where(fast, self.q + h * dq, s + (x0 + c * h) * decay)
            else:
                q = s + (x0 + c * h) * decay
            at_limit = (q < Q_MIN) | (q > Q_MAX)
            self.q = np.clip(q, Q_MIN, Q_MAX)
            dq[at_limit] = 0.0
            self.dq = dq
            self.tau = np.clip(2.0 * (s - self.q), -3.0, 3.0)
        self._t = t
        self._com = None

    def step_to(self, t: float) -> None:
        """Advance the arms to monotonic time `t` (the control loop does this at feedback rate)."""
        if self.status == "running" and self.last_keepalive is not None and \
                t - self.last_keepalive > KEEPALIVE_TIMEOUT_S:
            self._advance(t)
            self.status = "stopped"
            self._hold_here(t)
            log.warning("LiCAS sim: no keep-alive for %.1f s: arms stopped, references ignored",
                        t - self.last_keepalive)
        self._advance(t)

    def feedback_datagram(self) -> bytes:
        """The 153-byte feedback of the current state."""
        pl = forward_kinematics(self.q[:4])
        pr = forward_kinematics(self.q[4:])
        self._packet_id = (self._packet_id + 1) & 0xFF
        return FEEDBACK.pack(self._packet_id, *pl, *pr, *self.q.tolist(), *self.dq.tolist(),
                             *self.tau.tolist(), *(self.tau / 3.0).tolist())

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.feedback_hz
        next_t = loop.time()
        while self.status != "terminated":
            self.step_to(self._clock())
            if self._fb_sock is not None and send_quietly(self._fb_sock, self.feedback_datagram()):
                self.feedback_sent += 1
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:
                next_t = loop.time()
            await asyncio.sleep(max(delay, 0.0))

    # ------------------------------------------------------------ what others read

    def com_offset(self) -> tuple[float, float]:
        """Horizontal shift of the payload CoM from the arms' pose, heading frame (dx, dy), m.

        The moving masses (each upper arm at its middle, each forearm at 2/3 of its length) are
        taken about the base centre and divided by the whole payload mass; both arms hanging
        straight down give (0, 0). Feed it to `FullModel.payload_com_offset`. Cached between
        servo steps (the physics may ask at 400 Hz).
        """
        if self._com is not None and self._com_q is not None and np.array_equal(self._com_q, self.q):
            return self._com
        moment = np.zeros(2)
        for side, sign in ((0, 1.0), (4, -1.0)):
            roll, elbow, tip = arm_points(self.q[side:side + 4])
            shoulder = np.array([0.0, sign * SHOULDER_Y, 0.0])
            upper = shoulder + 0.5 * (roll + elbow)
            fore = shoulder + elbow + (2.0 / 3.0) * (tip - elbow)
            moment += self.upper_arm_kg * upper[:2] + self.forearm_kg * fore[:2]
        dx, dy = moment / self.payload_kg
        self._com = (float(dx), float(dy))
        self._com_q = self.q.copy()
        return self._com
