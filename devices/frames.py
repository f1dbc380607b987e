"""Frame conversions shared by the mocap bridge, the ground station and the simulator.

Conventions (docs/frames.md): world ENU, body FLU (REP-103), quaternions `(w, x, y, z)`
Hamilton, active, body -> world (`v_world = q * v_body * q^-1`). Euler angles are ZYX
(yaw, then pitch, then roll) in FLU: roll positive right side down, pitch positive nose down,
yaw counter-clockwise from east.

Motion-capture systems stream in their own world frame (`UP_AXES`): OptiTrack Motive is
Y-up by default, Vicon and Qualisys are Z-up. `system_to_enu` converts a pose once, at the
bridge. MAVLink speaks NED/FRD; `attitude_frd_to_flu`, `rates_frd_to_flu` and `ned_to_enu`
convert at the MAVLink link (the ground station's vehicle service and the simulated autopilot)
and nowhere else. Plain tuples in and out (no numpy), so the hot path stays cheap and the module
has no dependency beyond the standard library; `alpha_from_vector` also takes numpy arrays
(with numpy's functions passed in), so the logs' vectorised alpha is the same formula.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # w, x, y, z

IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)
_PI = math.pi
_TAU = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi

# ----------------------------------------------------------------- angles and MAVLink's NED/FRD


def wrap_pi(a: float) -> float:
    """`a` wrapped into (-pi, pi], rad."""
    if -_PI < a <= _PI:
        return a
    a = math.remainder(a, _TAU)
    return _PI if a <= -_PI else a


def ned_to_enu(x: float, y: float, z: float) -> Vec3:
    """NED (north, east, down) -> ENU (east, north, up); velocities the same."""
    return (y, x, -z)


def enu_to_ned(x: float, y: float, z: float) -> Vec3:
    """ENU -> NED: the same swap, its own inverse."""
    return (y, x, -z)


def attitude_frd_to_flu(roll: float, pitch: float, yaw: float) -> Vec3:
    """MAVLink ATTITUDE Euler (FRD body in NED) -> FLU body in ENU, as MAVROS does (docs/frames.md).

    The 50 Hz hot path of the vehicle service: kept to one subtraction and a range check.
    """
    y = _HALF_PI - yaw
    if not -_PI < y <= _PI:
        y = wrap_pi(y)
    return (roll, -pitch, y)


def attitude_flu_to_frd(roll: float, pitch: float, yaw: float) -> Vec3:
    """FLU/ENU Euler -> FRD/NED Euler: the same map, its own inverse."""
    return attitude_frd_to_flu(roll, pitch, yaw)


def rates_frd_to_flu(p: float, q: float, r: float) -> Vec3:
    """Body rates FRD -> FLU (and back: its own inverse)."""
    return (p, -q, -r)


def pilot_attitude_deg(roll: float, pitch: float, yaw: float) -> Vec3:
    """FLU/ENU Euler (rad) -> the pilot's roll, pitch and heading in degrees, as QGroundControl
    and MAVProxy show MAVLink's ATTITUDE: roll right wing down positive, pitch nose up positive,
    heading in [0, 360) clockwise from true north. The one place the dashboard's NED/FRD values
    are made (docs/frames.md)."""
    r, p, y = attitude_flu_to_frd(roll, pitch, yaw)
    heading = math.degrees(y) % 360.0
    return (math.degrees(r), math.degrees(p), 0.0 if heading >= 360.0 else heading)


# ----------------------------------------------------------------- quaternions


def quat_normalize(q: Sequence[float]) -> Quat:
    """`q` scaled to unit norm.

    Args:
        q: (w, x, y, z), not all zero.

    Raises:
        ValueError: if `q` has (near) zero norm or a non-finite component.
    """
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-9:
        raise ValueError(f"{tuple(q)!r} is not a rotation quaternion")
    return (w / n, x / n, y / n, z / n)


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """The Hamilton product `a * b` (apply `b`, then `a`).

    Args:
        a: (w, x, y, z).
        b: (w, x, y, z).
    """
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Sequence[float]) -> Quat:
    """The inverse of a unit quaternion.

    Args:
        q: (w, x, y, z), unit norm.
    """
    w, x, y, z = q
    return (w, -x, -y, -z)


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """`v` (body frame) rotated by the unit quaternion `q` (into the world frame).

    Args:
        q: (w, x, y, z), unit norm.
        v: (x, y, z).
    """
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 (q_vec x v); v' = v + w t + q_vec x t: cheaper than two products
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_to_matrix(q: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """The rotation matrix (rows) of a unit quaternion.

    Args:
        q: (w, x, y, z), unit norm.
    """
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def quat_from_matrix(m: Sequence[Sequence[float]]) -> Quat:
    """The unit quaternion (w >= 0) of a proper rotation matrix (Shepperd's method).

    Args:
        m: 3x3 rotation matrix, rows.
    """
    m00, m01, m02 = m[0]
    m10, m11, m12 = m[1]
    m20, m21, m22 = m[2]
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    q = quat_normalize(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def quat_from_axis_angle(axis: Sequence[float], angle: float) -> Quat:
    """Rotation by `angle` rad about `axis` (any non-zero length).

    Args:
        axis: (x, y, z).
        angle: rad, right-hand rule.
    """
    ax, ay, az = axis
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n < 1e-12:
        return IDENTITY
    s = math.sin(angle / 2.0) / n
    return (math.cos(angle / 2.0), ax * s, ay * s, az * s)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """FLU ZYX Euler angles -> quaternion: `q = Rz(yaw) * Ry(pitch) * Rx(roll)`.

    Args:
        roll: rad, positive right side down.
        pitch: rad, positive nose down.
        yaw: rad, counter-clockwise from east.
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Sequence[float]) -> Vec3:
    """Quaternion -> FLU ZYX Euler angles (roll, pitch, yaw), rad.

    Args:
        q: (w, x, y, z), unit norm.
    """
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return (roll, pitch, yaw)


def yaw_of(q: Sequence[float]) -> float:
    """The heading (ZYX yaw, counter-clockwise from east) of a body orientation, rad.

    Args:
        q: (w, x, y, z), unit norm.
    """
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def quat_angle(a: Sequence[float], b: Sequence[float]) -> float:
    """The angle of the rotation taking `a` to `b`, rad in [0, pi].

    Args:
        a: (w, x, y, z), unit norm.
        b: (w, x, y, z), unit norm.
    """
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(1.0, dot))


# ----------------------------------------------------------------- elementary rotations

Mat3 = tuple[Vec3, Vec3, Vec3]


def rot_x(a: float) -> Mat3:
    """The rotation by `a` rad about +x (active, right-handed), as rows."""
    c, s = math.cos(a), math.sin(a)
    return ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))


def rot_y(a: float) -> Mat3:
    """The rotation by `a` rad about +y, as rows."""
    c, s = math.cos(a), math.sin(a)
    return ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))


def rot_z(a: float) -> Mat3:
    """The rotation by `a` rad about +z, as rows."""
    c, s = math.cos(a), math.sin(a)
    return ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))


def world_to_heading(c: float, s: float, x: float, y: float) -> tuple[float, float]:
    """A horizontal world (ENU) vector in the heading frame (x forward, y left) of the yaw whose
    cosine and sine are `c`, `s` (passed in: a caller that rotates many keeps them)."""
    return (c * x + s * y, -s * x + c * y)


def heading_to_world(c: float, s: float, x: float, y: float) -> tuple[float, float]:
    """The inverse of `world_to_heading`: a heading-frame horizontal vector in ENU."""
    return (c * x - s * y, s * x + c * y)


def world_to_body(v: Sequence[float], roll: float, pitch: float, yaw: float) -> Vec3:
    """A world (ENU) vector in body FLU axes, for ZYX Euler angles: `R^T v` with
    `R = Rz(yaw) Ry(pitch) Rx(roll)`, undone one rotation at a time."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    x, y = world_to_heading(math.cos(yaw), math.sin(yaw), x, y)
    c, s = math.cos(pitch), math.sin(pitch)
    x, z = c * x - s * z, s * x + c * z
    c, s = math.cos(roll), math.sin(roll)
    y, z = c * y + s * z, -s * y + c * z
    return (x, y, z)


# ----------------------------------------------------------------- system frames -> ENU

# p_enu = M p_system, rows of M. A motion-capture system's rigid-body axes are its world axes
# at the moment the body was created, so the same M turns the body frame into FLU as well:
# R_enu = M R_system M^T. A body created level and facing the lab's forward axis then reads as
# the identity orientation.
UP_AXES: dict[str, tuple[Vec3, Vec3, Vec3]] = {
    # Z-up (Vicon, Qualisys, OptiTrack with "Up Axis: Z"): already x forward, y left, z up.
    "z": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    # Y-up (OptiTrack Motive's default): x forward, y up, z to the right:
    # (x, y, z)_enu = (x_s, -z_s, y_s).
    "y": ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
}


def system_to_enu(p: Sequence[float], q: Sequence[float], up_axis: str = "y") -> tuple[Vec3, Quat]:
    """A pose in a motion-capture system's frame -> ENU position and FLU->ENU orientation.

    Args:
        p: position in the system's frame, m.
        q: orientation (w, x, y, z) in the system's frame (normalised here).
        up_axis: "y" (OptiTrack Motive's default) or "z" (Vicon, Qualisys, Motive set to Z up).

    Raises:
        ValueError: unknown up axis, or `q` not a rotation.
    """
    m = UP_AXES.get(up_axis)
    if m is None:
        raise ValueError(f"up axis {up_axis!r} is not one of {', '.join(sorted(UP_AXES))}")
    w, x, y, z = quat_normalize(q)
    pe = (
        m[0][0] * p[0] + m[0][1] * p[1] + m[0][2] * p[2],
        m[1][0] * p[0] + m[1][1] * p[1] + m[1][2] * p[2],
        m[2][0] * p[0] + m[2][1] * p[1] + m[2][2] * p[2],
    )
    # c q c^-1 keeps w and rotates q's vector part by M: the same as the product, 4x cheaper
    qe = (
        w,
        m[0][0] * x + m[0][1] * y + m[0][2] * z,
        m[1][0] * x + m[1][1] * y + m[1][2] * z,
        m[2][0] * x + m[2][1] * y + m[2][2] * z,
    )
    if qe[0] < 0.0:  # one canonical sign, so golden values compare equal
        qe = (-qe[0], -qe[1], -qe[2], -qe[3])
    return pe, qe


# ----------------------------------------------------------------- the VSL's deflection alpha


def alpha_from_vector(d_world: Sequence[Any], yaw: Any, atan2: Callable[[Any, Any], Any] = math.atan2,
                      cos: Callable[[Any], Any] = math.cos,
                      sin: Callable[[Any], Any] = math.sin) -> tuple[Any, Any]:
    """alpha = [alpha_x, alpha_y] of the attachment->tip vector (docs/frames.md).

    The vector is rotated by -yaw into the UAV's heading frame (FLU), then `tilt_of` it. A link
    hanging straight down gives (0, 0); a rigid link along the body's -z axis gives
    (roll, pitch).

    Args:
        d_world: attachment -> tip, ENU m: (x, y, z) floats, or three numpy arrays.
        yaw: the UAV's heading, rad (counter-clockwise from east); an array with arrays.
        atan2, cos, sin: `numpy.arctan2`, `numpy.cos`, `numpy.sin` for arrays.
    """
    c, s = cos(yaw), sin(yaw)
    dx = c * d_world[0] + s * d_world[1]
    dy = -s * d_world[0] + c * d_world[1]
    return tilt_of(dx, dy, d_world[2], atan2)


def tilt_of(dx: Any, dy: Any, dz: Any, atan2: Callable[[Any, Any], Any] = math.atan2) -> tuple[Any, Any]:
    """(alpha_x, alpha_y) of a heading-frame direction that points down: `alpha_x = atan2(d_y,
    -d_z)`, `alpha_y = atan2(-d_x, -d_z)` (docs/frames.md)."""
    return (atan2(dy, -dz), atan2(-dx, -dz))


def direction_of(alpha_x: float, alpha_y: float) -> Vec3:
    """The unit heading-frame direction with tilt (alpha_x, alpha_y): the inverse of `tilt_of`."""
    dx, dy = -math.tan(alpha_y), math.tan(alpha_x)
    n = math.sqrt(dx * dx + dy * dy + 1.0)
    return (dx / n, dy / n, -1.0 / n)


def alpha_from_poses(
    uav_p: Sequence[float],
    uav_q: Sequence[float],
    tip_p: Sequence[float],
    attach_offset: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[float, float]:
    """The VSL's deflection alpha from the UAV pose and the tip position (all ENU).

    Args:
        uav_p: UAV rigid-body position, ENU m.
        uav_q: UAV orientation (w, x, y, z), FLU -> ENU; its yaw defines the heading frame.
        tip_p: tip rigid-body position, ENU m.
        attach_offset: the link's attachment point in the UAV body frame (FLU m) relative to
            the UAV rigid body's origin; zero when the body's pivot is at the attachment (the
            paper attaches the link at the CoM).
    """
    if any(attach_offset):
        off = quat_rotate(uav_q, attach_offset)
        a = (uav_p[0] + off[0], uav_p[1] + off[1], uav_p[2] + off[2])
    else:
        a = (uav_p[0], uav_p[1], uav_p[2])
    d = (tip_p[0] - a[0], tip_p[1] - a[1], tip_p[2] - a[2])
    return alpha_from_vector(d, yaw_of(uav_q))


def is_finite_pose(p: Sequence[float], q: Sequence[float]) -> bool:
    """True when every component is finite and `q` is not (near) zero: a usable pose.

    Args:
        p: position, 3 values.
        q: quaternion, 4 values.
    """
    if len(p) != 3 or len(q) != 4:
        return False
    if not all(math.isfinite(v) for v in p) or not all(math.isfinite(v) for v in q):
        return False
    return sum(v * v for v in q) > 1e-12
