"""devices/frames.py: quaternion helpers, system frames -> ENU, alpha (docs/frames.md).

Every expected value below is written by hand from the frame definitions, not computed with
the functions under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.devices.frames import (
    alpha_from_poses,
    alpha_from_vector,
    attitude_flu_to_frd,
    attitude_frd_to_flu,
    direction_of,
    enu_to_ned,
    is_finite_pose,
    ned_to_enu,
    pilot_attitude_deg,
    quat_from_euler,
    quat_from_matrix,
    quat_multiply,
    quat_normalize,
    quat_rotate,
    quat_to_euler,
    quat_to_matrix,
    rates_frd_to_flu,
    system_to_enu,
    tilt_of,
    wrap_pi,
    yaw_of,
)

C45 = math.cos(math.radians(45))
C15, S15 = math.cos(math.radians(15)), math.sin(math.radians(15))


def close(a, b, tol=1e-9):
    return all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


def test_rotate_by_yaw_90_turns_east_into_north():
    q = (C45, 0.0, 0.0, C45)  # 90 deg about +z
    assert close(quat_rotate(q, (1.0, 0.0, 0.0)), (0.0, 1.0, 0.0))
    assert close(quat_rotate(q, (0.0, 1.0, 0.0)), (-1.0, 0.0, 0.0))


def test_euler_flu_signs():
    # roll +30 deg: right side down, so the body's left (+y) axis tilts up
    q = quat_from_euler(math.radians(30), 0.0, 0.0)
    assert close(q, (math.cos(math.radians(15)), math.sin(math.radians(15)), 0.0, 0.0))
    left = quat_rotate(q, (0.0, 1.0, 0.0))
    assert left[2] > 0.4
    # pitch +20 deg: nose down, so the body's forward (+x) axis points below the horizon
    fwd = quat_rotate(quat_from_euler(0.0, math.radians(20), 0.0), (1.0, 0.0, 0.0))
    assert fwd[2] == pytest.approx(-math.sin(math.radians(20)))
    assert quat_to_euler(quat_from_euler(0.1, -0.2, 2.5)) == pytest.approx((0.1, -0.2, 2.5))
    assert yaw_of(quat_from_euler(0.3, 0.2, -1.0)) == pytest.approx(-1.0)


def test_matrix_round_trip_and_product():
    q = quat_normalize((0.9, 0.1, -0.3, 0.2))
    assert close(quat_from_matrix(quat_to_matrix(q)), q, 1e-12)
    # a product applies the right factor first: yaw 90 after roll 90 maps y to z
    roll90 = (C45, C45, 0.0, 0.0)
    yaw90 = (C45, 0.0, 0.0, C45)
    assert close(quat_rotate(quat_multiply(yaw90, roll90), (0.0, 1.0, 0.0)), (0.0, 0.0, 1.0))
    with pytest.raises(ValueError):
        quat_normalize((0.0, 0.0, 0.0, 0.0))


# ------------------------------------------------------------------ Y-up and Z-up systems


def test_y_up_position_mapping():
    # Motive, Y up: x forward, y up, z to the right -> ENU (x, -z, y)
    p, q = system_to_enu((1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), "y")
    assert close(p, (1.0, -3.0, 2.0))
    assert close(q, (1.0, 0.0, 0.0, 0.0))


def test_y_up_heading_90_is_enu_yaw_90():
    # the body turned 90 deg to the left: about Motive's +y (up) axis, which is ENU's +z
    p, q = system_to_enu((0.0, 1.5, 0.0), (C45, 0.0, C45, 0.0), "y")
    assert close(p, (0.0, 0.0, 1.5))
    assert close(q, (C45, 0.0, 0.0, C45))


def test_y_up_roll_keeps_the_forward_axis():
    # rolled 30 deg about the forward axis, which is x in both frames
    _, q = system_to_enu((0.0, 0.0, 0.0), (C15, S15, 0.0, 0.0), "y")
    assert close(q, (C15, S15, 0.0, 0.0))


def test_y_up_pitch_about_motive_z_is_enu_minus_y():
    # +15 deg about Motive's z (right) axis is -15 deg about ENU's y (left): nose up, so
    # pitch (nose down positive) is -15 deg
    c, s = math.cos(math.radians(7.5)), math.sin(math.radians(7.5))
    _, q = system_to_enu((0.0, 0.0, 0.0), (c, 0.0, 0.0, s), "y")
    assert close(q, (c, 0.0, -s, 0.0))
    assert quat_to_euler(q)[1] == pytest.approx(math.radians(-15))


def test_z_up_is_identity_and_normalises():
    p, q = system_to_enu((1.0, 2.0, 3.0), (2.0, 0.0, 0.0, 2.0), "z")
    assert close(p, (1.0, 2.0, 3.0))
    assert close(q, (C45, 0.0, 0.0, C45))


def test_unknown_up_axis_and_bad_quaternion_are_errors():
    with pytest.raises(ValueError, match="up axis"):
        system_to_enu((0, 0, 0), (1, 0, 0, 0), "x")
    with pytest.raises(ValueError):
        system_to_enu((0, 0, 0), (0, 0, 0, 0), "y")
    assert not is_finite_pose((0.0, math.nan, 0.0), (1.0, 0.0, 0.0, 0.0))
    assert not is_finite_pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0))
    assert is_finite_pose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))


# ------------------------------------------------------------------ alpha


def test_alpha_hanging_straight_down_is_zero():
    assert alpha_from_poses((0, 0, 2), (1, 0, 0, 0), (0, 0, 1)) == pytest.approx((0.0, 0.0))


def test_alpha_signs_level_uav_heading_east():
    # tip swung to the left (+y, north) by 0.5 m below a 1 m drop: alpha_x = atan(0.5)
    assert alpha_from_poses((0, 0, 2), (1, 0, 0, 0), (0, 0.5, 1)) == pytest.approx(
        (math.atan(0.5), 0.0))
    # tip behind the UAV (-x): alpha_y positive, like a nose-down pitch
    assert alpha_from_poses((0, 0, 2), (1, 0, 0, 0), (-1, 0, 1)) == pytest.approx(
        (0.0, math.pi / 4))


def test_alpha_is_resolved_in_the_heading_frame():
    # UAV facing north (yaw 90): a tip displaced to the west (-x ENU) is to its left
    yaw90 = (C45, 0.0, 0.0, C45)
    assert alpha_from_poses((0, 0, 2), yaw90, (-1, 0, 1)) == pytest.approx((math.pi / 4, 0.0))


def test_rigid_link_along_body_minus_z_gives_roll_and_pitch():
    # one axis at a time the rigid link reads exactly (roll, pitch): the paper's alpha ~ theta
    for roll, pitch in ((math.radians(12), 0.0), (0.0, math.radians(-7))):
        q = quat_from_euler(roll, pitch, math.radians(130))
        down = quat_rotate(q, (0.0, 0.0, -1.0))
        tip = (5 + down[0], -3 + down[1], 2 + down[2])
        assert alpha_from_poses((5, -3, 2), q, tip) == pytest.approx((roll, pitch), abs=1e-12)


def test_attach_offset_moves_the_pivot():
    # pivot 0.1 m below the body origin, level UAV, tip 1 m below the pivot and 0.5 m forward
    a = alpha_from_poses((0, 0, 2), (1, 0, 0, 0), (0.5, 0, 0.9), attach_offset=(0, 0, -0.1))
    assert a == pytest.approx((0.0, math.atan2(-0.5, 1.0)))


@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(-3.1, 3.1))
def test_alpha_of_a_rigid_link_on_both_axes(roll, pitch, yaw):
    # heading frame: Ry(pitch) Rx(roll) (0, 0, -1) = (-sin p cos r, sin r, -cos p cos r), so
    # alpha_y = pitch and alpha_x = atan2(sin r, cos p cos r), whatever the yaw
    q = quat_from_euler(roll, pitch, yaw)
    ax, ay = alpha_from_vector(quat_rotate(q, (0.0, 0.0, -1.0)), yaw)
    assert ay == pytest.approx(pitch, abs=1e-9)
    assert ax == pytest.approx(math.atan2(math.sin(roll), math.cos(pitch) * math.cos(roll)), abs=1e-9)


# ------------------------------------------------------------------ MAVLink NED/FRD <-> ENU/FLU, by hand


def test_frame_conversions_hand_computed() -> None:
    # LOCAL_POSITION_NED 1 m north, 2 m east, 3 m down -> ENU 2 m east, 1 m north, 3 m below
    assert ned_to_enu(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert enu_to_ned(2.0, 1.0, -3.0) == (1.0, 2.0, 3.0)
    # MAVLink yaw 90 deg (facing east) is ENU yaw 0; yaw 0 (north) is ENU +90 deg
    assert attitude_frd_to_flu(0.1, 0.2, math.pi / 2) == pytest.approx((0.1, -0.2, 0.0))
    assert attitude_frd_to_flu(0.0, 0.0, 0.0) == pytest.approx((0.0, 0.0, math.pi / 2))
    # yaw 180 deg (south) -> ENU -90 deg; wrapped into (-pi, pi]
    assert attitude_frd_to_flu(0.0, 0.0, math.pi)[2] == pytest.approx(-math.pi / 2)
    assert attitude_flu_to_frd(*attitude_frd_to_flu(0.3, -0.4, 2.0)) == pytest.approx((0.3, -0.4, 2.0))
    assert rates_frd_to_flu(0.1, 0.2, 0.3) == (0.1, -0.2, -0.3)
    # quaternion of a 90 deg yaw about +z
    assert quat_to_euler((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))) == pytest.approx(
        (0.0, 0.0, math.pi / 2))


def _rzyx(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


@pytest.mark.parametrize("seed", range(20))
def test_attitude_conversion_is_the_frame_change_of_the_rotation(seed: int) -> None:
    # R_enu_flu must equal T R_ned_frd F, with T = ENU<-NED (swap x/y, flip z) and F = FRD<-FLU.
    rng = np.random.default_rng(seed)
    roll, pitch, yaw = rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-math.pi, math.pi)
    t = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    f = np.diag([1, -1, -1])
    expected = t @ _rzyx(roll, pitch, yaw) @ f
    assert _rzyx(*attitude_frd_to_flu(roll, pitch, yaw)) == pytest.approx(expected, abs=1e-12)


def test_wrap_pi_range_and_identity_inside() -> None:
    assert wrap_pi(0.5) == 0.5 and wrap_pi(math.pi) == math.pi
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(-7 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert wrap_pi(20 * math.pi + 0.1) == pytest.approx(0.1)


def test_tilt_and_direction_are_inverse_and_alpha_takes_arrays() -> None:
    # a link hanging 10 deg towards +y (left) in the heading frame: alpha_x = +10 deg
    d = direction_of(math.radians(10), 0.0)
    assert tilt_of(*d) == pytest.approx((math.radians(10), 0.0))
    assert tilt_of(*direction_of(0.2, -0.3)) == pytest.approx((0.2, -0.3))
    # the same formula over arrays (the logs): heading 90 deg, tip 1 m north of straight down
    dx, dy, dz = np.array([0.0, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, -1.0])
    ax, ay = alpha_from_vector((dx, dy, dz), np.array([math.pi / 2, math.pi / 2]),
                               atan2=np.arctan2, cos=np.cos, sin=np.sin)
    # north is the heading's forward (+x), so the tip is ahead: alpha_y = atan2(-1, 1) = -45 deg
    assert ax == pytest.approx([0.0, 0.0], abs=1e-12)
    assert ay == pytest.approx([0.0, -math.pi / 4])


@pytest.mark.parametrize(("flu", "pilot"), [
    # facing north (FLU yaw +90 deg from east): heading 0, not the 90 a FLU yaw reads
    ((0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0)),
    # facing east: heading 90; facing west: 270 (never -90); facing south: 180
    ((0.0, 0.0, 0.0), (0.0, 0.0, 90.0)),
    ((0.0, 0.0, math.pi), (0.0, 0.0, 270.0)),
    ((0.0, 0.0, -math.pi / 2), (0.0, 0.0, 180.0)),
    # FLU pitch +10 deg is nose down: the pilot's pitch is -10; roll keeps its sign (right wing down)
    ((math.radians(5), math.radians(10), math.pi / 2), (5.0, -10.0, 0.0)),
    # north-north-west: 10 deg counter-clockwise of north reads 350
    ((0.0, 0.0, math.radians(100)), (0.0, 0.0, 350.0)),
])
def test_pilot_attitude_is_qgc_roll_pitch_heading(flu, pilot):
    got = pilot_attitude_deg(*flu)
    assert close(got, pilot, 1e-9), got
    assert 0.0 <= got[2] < 360.0


@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-10.0, 10.0))
def test_pilot_attitude_is_mavlink_attitude_in_degrees(roll, pitch, yaw_ned):
    # what the autopilot sends (NED/FRD rad), through our FLU conversion and back out for the pilot
    got = pilot_attitude_deg(*attitude_frd_to_flu(roll, pitch, yaw_ned))
    assert got[0] == pytest.approx(math.degrees(roll), abs=1e-9)
    assert got[1] == pytest.approx(math.degrees(pitch), abs=1e-9)
    assert 0.0 <= got[2] < 360.0
    d = (got[2] - math.degrees(yaw_ned)) % 360.0
    assert min(d, 360.0 - d) < 1e-6
