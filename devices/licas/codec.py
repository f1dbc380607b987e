"""LiCAS External Control Interface (ECI) over UDP: the three packets, little-endian, packed.

From the LiCAS authors' LiCAS_ECI_UDP and GCS-LiCAS (the wire formats in docs/interfaces.md):

| packet | bytes | struct | fields |
| --- | --- | --- | --- |
| control reference | 65 | `<Bf3f3f4f4ff` | mode, playTime, refLTCP[3], refRTCP[3], refLJ[4], refRJ[4], timeStamp |
| feedback | 153 | `<B38f` | packetID, pL[3], pR[3], qL[4], qR[4], dqL[4], dqR[4], tauL[4], tauR[4], pwmL[4], pwmR[4] |
| op-code | 7 | `<3si` | b"GCS", code (0 keep-alive, -1 terminate, > 0 a task) |

Decoders raise `LicasDecodeError` whose `reason` is a short stable code (`size`, `mode`,
`unsupported_mode`, `non_finite`, `magic`) that callers use as a counter key. The relay's hot path uses
`unpack_reference` / `unpack_feedback` (validated flat tuples, no object built), read through the
named slices below (`REF_Q`, `REF_TIMESTAMP`, `FB_Q`, ...), and `pack_joint_reference` (no checks:
for values the relay has validated); everything else uses the dataclasses.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Joints4 = tuple[float, float, float, float]

REFERENCE = struct.Struct("<Bf3f3f4f4ff")
FEEDBACK = struct.Struct("<B38f")
OPCODE = struct.Struct("<3si")
REFERENCE_SIZE = REFERENCE.size  # 65
FEEDBACK_SIZE = FEEDBACK.size  # 153
OPCODE_SIZE = OPCODE.size  # 7
OPCODE_MAGIC = b"GCS"

MODE_JOINT_POSITION = 1
JOINT_MODES = frozenset({1, 2, 3})  # the modes that use refLJ/refRJ and not refLTCP/refRTCP
MODES: dict[int, str] = {
    1: "joint_position",
    2: "joint_speed",
    3: "joint_torque",
    101: "tcp_position",
    102: "tcp_velocity",
    103: "tcp_force",
}

OPCODE_KEEPALIVE = 0
OPCODE_TERMINATE = -1

# reference fields in the flat tuple order of REFERENCE
REFERENCE_FIELDS = (
    ["mode", "playTime"] + [f"refLTCP[{i}]" for i in range(3)] + [f"refRTCP[{i}]" for i in range(3)]
    + [f"refLJ[{i}]" for i in range(4)] + [f"refRJ[{i}]" for i in range(4)] + ["timeStamp"]
)
FEEDBACK_FIELDS = ["packetID"] + [
    f"{name}[{i}]"
    for name, n in (("pL", 3), ("pR", 3), ("qL", 4), ("qR", 4), ("dqL", 4), ("dqR", 4),
                    ("tauL", 4), ("tauR", 4), ("pwmL", 4), ("pwmR", 4))
    for i in range(n)
]

# named positions in the flat tuples of `unpack_reference` / `unpack_feedback` (a slice of a
# tuple costs the same whether it is written `v[8:16]` or `v[REF_Q]`)
REF_MODE = 0
REF_PLAY_TIME = 1
REF_Q = slice(8, 16)  # refLJ[4] + refRJ[4]
REF_Q_LEFT = slice(8, 12)
REF_Q_RIGHT = slice(12, 16)
REF_TIMESTAMP = 16
FB_PACKET_ID = 0
FB_Q = slice(7, 15)  # qL[4] + qR[4]

_INT32 = (-(2**31), 2**31 - 1)


class LicasDecodeError(ValueError):
    """A datagram that is not a valid LiCAS packet.

    Args:
        reason: stable counter key: `size`, `mode` (unknown), `unsupported_mode`,
            `non_finite` or `magic`.
        detail: human-readable explanation.
    """

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True, slots=True)
class ControlReference:
    """An ECI control reference (ground station -> LiCAS; also the AC1 leader's stream)."""

    mode: int
    play_time: float  # s, time to reach the reference
    tcp_left: Vec3  # m (TCP modes)
    tcp_right: Vec3
    q_left: Joints4  # rad (joint modes)
    q_right: Joints4
    timestamp: float  # s, the sender's clock


@dataclass(frozen=True, slots=True)
class Feedback:
    """LiCAS control program -> ground station, its arms' state."""

    packet_id: int
    p_left: Vec3  # m, tool tip w.r.t. the shoulder base
    p_right: Vec3
    q_left: Joints4  # rad
    q_right: Joints4
    dq_left: Joints4  # rad/s
    dq_right: Joints4
    tau_left: Joints4  # N m
    tau_right: Joints4
    pwm_left: Joints4  # [-1, 1]
    pwm_right: Joints4


@dataclass(frozen=True, slots=True)
class Opcode:
    """An op-code for the control program: 0 keep-alive, -1 terminate, > 0 a task."""

    code: int


# ------------------------------------------------------------------ control reference


def _first_non_finite(values: tuple[float, ...], names: list[str], offset: int) -> str:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            return f"{names[i + offset]} is {v}"
    return "?"


_TCP_ZEROS = (0.0,) * 6


def unpack_reference(data: bytes, modes: frozenset[int] | None = None,
                     unused_non_finite: list[int] | None = None) -> tuple[float, ...]:
    """The validated flat tuple (mode, playTime, 3+3 TCP, 4+4 joints, timeStamp) of a reference.

    Only what the mode uses is validated. The authors' own client (LiCAS_ECI_UDP's
    `sendJointPositionRef`) never sets the TCP fields of a joint-mode packet, so they carry
    whatever was on its stack, NaN and Inf included: in a joint mode they are ignored (returned
    as zeros) and, when not finite, counted in `unused_non_finite[0]`.

    Args:
        data: the datagram.
        modes: accepted modes (default: every ECI mode); a known mode outside it is
            `unsupported_mode`.
        unused_non_finite: a one-element counter of joint-mode packets whose unused TCP fields
            were not finite.
    Raises:
        LicasDecodeError: `size`, `mode` (unknown), `unsupported_mode` or `non_finite` (in a
            field the mode uses).
    """
    if len(data) != REFERENCE_SIZE:
        raise LicasDecodeError("size", f"{len(data)} bytes, a control reference has {REFERENCE_SIZE}")
    vals = REFERENCE.unpack(data)
    mode = vals[0]
    if mode not in MODES:
        raise LicasDecodeError("mode", f"unknown control mode {mode}")
    if modes is not None and mode not in modes:
        raise LicasDecodeError("unsupported_mode", f"mode {mode} ({MODES[mode]}) is not accepted here")
    # a sum of float32 values cannot overflow a double, so it is non-finite iff one value is
    if not math.isfinite(sum(vals[1:])):
        if mode in JOINT_MODES and math.isfinite(vals[1] + sum(vals[8:])):
            if unused_non_finite is not None:
                unused_non_finite[0] += 1
            return vals[:2] + _TCP_ZEROS + vals[8:]
        raise LicasDecodeError("non_finite", _first_non_finite(vals[1:], REFERENCE_FIELDS, 1))
    return vals


def decode_reference(data: bytes, modes: frozenset[int] | None = None) -> ControlReference:
    """A control reference from a datagram.

    Args:
        data: exactly 65 bytes.
        modes: accepted modes (default: all ECI modes).
    Raises:
        LicasDecodeError: `size`, `mode`, `unsupported_mode` or `non_finite`.
    """
    v = unpack_reference(data, modes)
    return ControlReference(
        int(v[0]), v[1], (v[2], v[3], v[4]), (v[5], v[6], v[7]),
        (v[8], v[9], v[10], v[11]), (v[12], v[13], v[14], v[15]), v[16],
    )


def pack_reference(
    mode: int, play_time: float, q_left: tuple[float, ...], q_right: tuple[float, ...],
    timestamp: float = 0.0, tcp_left: tuple[float, ...] = (0.0, 0.0, 0.0),
    tcp_right: tuple[float, ...] = (0.0, 0.0, 0.0),
) -> bytes:
    """The 65-byte datagram of a reference, from plain values (the relay's fast path).

    Args:
        mode: ECI mode (1 joint position, ...).
        play_time: s to reach the reference.
        q_left: 4 joint values of the left arm (rad, or rad/s, N m by mode).
        q_right: 4 of the right arm.
        timestamp: the sender's clock, s.
        tcp_left: 3 TCP values of the left arm (TCP modes).
        tcp_right: 3 of the right arm.
    Raises:
        ValueError: unknown mode, wrong lengths, a non-finite value or one beyond float32.
    """
    if mode not in MODES:
        raise ValueError(f"unknown control mode {mode}")
    if len(q_left) != 4 or len(q_right) != 4 or len(tcp_left) != 3 or len(tcp_right) != 3:
        raise ValueError("a reference has 4 joints and 3 TCP coordinates per arm")
    floats = (play_time, *tcp_left, *tcp_right, *q_left, *q_right, timestamp)
    if not math.isfinite(sum(floats)):
        raise ValueError("a reference value is not finite")
    try:
        return REFERENCE.pack(mode, *floats)
    except (OverflowError, struct.error) as exc:
        raise ValueError(f"a reference value does not fit a float32: {exc}") from None


_ZERO_TCP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_pack = REFERENCE.pack


def pack_joint_reference(play_time: float, q: list[float] | tuple[float, ...], timestamp: float) -> bytes:
    """The 65-byte mode-1 (joint position) datagram, TCP fields zero, WITHOUT checks.

    The relay's fast path, for values it has already validated (finite, within the joint limits):
    use `pack_reference` for anything else.

    Args:
        play_time: s to reach the reference.
        q: 8 joint positions, rad: left q1..q4 then right q1..q4.
        timestamp: the sender's clock, s (the leader's, passed through).
    """
    return _pack(MODE_JOINT_POSITION, play_time, *_ZERO_TCP, *q, timestamp)


def encode_reference(ref: ControlReference) -> bytes:
    """The 65-byte datagram of a `ControlReference` (ValueError if it cannot be encoded)."""
    return pack_reference(ref.mode, ref.play_time, ref.q_left, ref.q_right, ref.timestamp,
                          ref.tcp_left, ref.tcp_right)


# ------------------------------------------------------------------ feedback


def unpack_feedback(data: bytes) -> tuple[float, ...]:
    """The validated flat tuple (packetID, pL, pR, qL, qR, dqL, dqR, tauL, tauR, pwmL, pwmR).

    Raises:
        LicasDecodeError: `size` or `non_finite`.
    """
    if len(data) != FEEDBACK_SIZE:
        raise LicasDecodeError("size", f"{len(data)} bytes, a feedback packet has {FEEDBACK_SIZE}")
    v = FEEDBACK.unpack(data)
    if not math.isfinite(sum(v[1:])):
        raise LicasDecodeError("non_finite", _first_non_finite(v[1:], FEEDBACK_FIELDS, 1))
    return v


def decode_feedback(data: bytes) -> Feedback:
    """LiCAS feedback from a datagram.

    Args:
        data: exactly 153 bytes.
    Raises:
        LicasDecodeError: `size` or `non_finite`.
    """
    v = unpack_feedback(data)
    return Feedback(
        int(v[0]), (v[1], v[2], v[3]), (v[4], v[5], v[6]),
        (v[7], v[8], v[9], v[10]), (v[11], v[12], v[13], v[14]),
        (v[15], v[16], v[17], v[18]), (v[19], v[20], v[21], v[22]),
        (v[23], v[24], v[25], v[26]), (v[27], v[28], v[29], v[30]),
        (v[31], v[32], v[33], v[34]), (v[35], v[36], v[37], v[38]),
    )


def encode_feedback(fb: Feedback) -> bytes:
    """The 153-byte datagram of a `Feedback` (ValueError if a value cannot be encoded)."""
    floats = (*fb.p_left, *fb.p_right, *fb.q_left, *fb.q_right, *fb.dq_left, *fb.dq_right,
              *fb.tau_left, *fb.tau_right, *fb.pwm_left, *fb.pwm_right)
    if len(floats) != 38:
        raise ValueError("feedback has 3+3 positions and 8 x 4 joint values")
    if not math.isfinite(sum(floats)):
        raise ValueError("a feedback value is not finite")
    try:
        return FEEDBACK.pack(fb.packet_id & 0xFF, *floats)
    except (OverflowError, struct.error) as exc:
        raise ValueError(f"a feedback value does not fit a float32: {exc}") from None


# ------------------------------------------------------------------ op-codes


def encode_opcode(code: int) -> bytes:
    """The 7-byte op-code datagram `b"GCS" + int32`.

    Args:
        code: 0 keep-alive, -1 terminate, > 0 a task of the control program.
    Raises:
        ValueError: outside int32.
    """
    if isinstance(code, bool) or not isinstance(code, int) or not _INT32[0] <= code <= _INT32[1]:
        raise ValueError(f"op-code {code!r} is not a 32-bit integer")
    return OPCODE.pack(OPCODE_MAGIC, code)


KEEPALIVE_DATAGRAM = OPCODE.pack(OPCODE_MAGIC, OPCODE_KEEPALIVE)


def decode_opcode(data: bytes) -> Opcode:
    """An op-code from a datagram.

    Raises:
        LicasDecodeError: `size` or `magic`.
    """
    if len(data) != OPCODE_SIZE:
        raise LicasDecodeError("size", f"{len(data)} bytes, an op-code has {OPCODE_SIZE}")
    magic, code = OPCODE.unpack(data)
    if magic != OPCODE_MAGIC:
        raise LicasDecodeError("magic", f"header {magic!r}, expected {OPCODE_MAGIC!r}")
    return Opcode(code)
