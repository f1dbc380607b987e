"""The viser 3D view: kinematics of the drawing, the server's port, updates, clean stop."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import httpx
import numpy as np
import pytest
import websockets
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config, ConfigError
from groundstation.view3d.service import (
    A1_SEGMENTS_M,
    SHOULDER_Y_M,
    View3dSettings,
    arm_points,
    direction_of,
    matrix_quat,
    quat_matrix,
    rpy_matrix,
    tilt_of,
    vsl_chain,
)

CFG = View3dSettings()
angle = st.floats(-0.6, 0.6)


@given(angle, angle)
def test_direction_and_tilt_are_inverse(ax: float, ay: float) -> None:
    got = tilt_of(direction_of(ax, ay))
    assert got == pytest.approx((ax, ay), abs=1e-9)


def test_tilt_follows_docs_frames_signs() -> None:
    # a link hanging towards -x (behind) in the heading frame has alpha_y > 0 (docs/frames.md)
    assert tilt_of(np.array([-0.1, 0.0, -1.0]))[1] > 0
    assert tilt_of(np.array([0.0, 0.1, -1.0]))[0] > 0
    # rigid link along the body's -z: alpha = (roll, pitch), exactly on one axis
    down = np.array([0.0, 0.0, -1.0])
    assert tilt_of(rpy_matrix(0.2, 0.0, 0.0) @ down) == pytest.approx((0.2, 0.0), abs=1e-12)
    assert tilt_of(rpy_matrix(0.0, -0.1, 0.0) @ down) == pytest.approx((0.0, -0.1), abs=1e-12)
    assert tilt_of(rpy_matrix(0.2, -0.1, 0.0) @ down) == pytest.approx((0.2, -0.1), abs=2e-3)


@settings(max_examples=40, deadline=None)
@given(angle, angle, st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-math.pi, math.pi))
def test_chain_has_the_link_length_and_the_measured_alpha(ax: float, ay: float, roll: float,
                                                          pitch: float, yaw: float) -> None:
    body = rpy_matrix(roll, pitch, yaw)
    p = np.array([1.0, -2.0, 1.5])
    pts, rots = vsl_chain(p, body, yaw, (ax, ay), CFG)
    assert len(pts) == CFG.segments + 1 and len(rots) == CFG.segments
    lengths = [np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:], strict=True)]
    assert sum(lengths) == pytest.approx(CFG.link_length_m, rel=1e-9)
    # the chord attachment -> tip has the deflection alpha (within the arc approximation)
    chord = np.array(pts[-1]) - np.array(pts[0])
    heading = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    got = tilt_of(heading.T @ chord)
    assert got == pytest.approx((ax, ay), abs=3e-3)
    for r in rots:
        assert r @ r.T == pytest.approx(np.eye(3), abs=1e-9)


def test_a_rigid_link_is_straight_along_the_body() -> None:
    body = rpy_matrix(0.1, 0.05, 0.4)
    alpha = tilt_of(rpy_matrix(0.0, 0.0, -0.4) @ body @ np.array([0.0, 0.0, -1.0]))
    pts, _ = vsl_chain(np.zeros(3), body, 0.4, alpha, CFG)
    d = np.diff(np.array(pts), axis=0)
    d /= np.linalg.norm(d, axis=1)[:, None]
    assert d == pytest.approx(np.tile(body @ np.array([0, 0, -1.0]), (len(d), 1)), abs=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-2.5, 2.5)))
def test_arm_matches_the_simulators_kinematics(q: tuple[float, float, float, float]) -> None:
    from groundstation.sim.licas import forward_kinematics  # the project's convention (docs/teleop.md)

    for side in (+1, -1):
        pts = arm_points(q, side)
        assert pts[-1] - pts[1] == pytest.approx(np.asarray(forward_kinematics(q)), abs=1e-9)


def test_arm_zero_pose_hangs_down_and_q_signs() -> None:
    reach = sum(A1_SEGMENTS_M)
    left = arm_points((0, 0, 0, 0), +1)
    right = arm_points((0, 0, 0, 0), -1)
    assert left[-1] == pytest.approx([0, SHOULDER_Y_M, -reach])
    assert right[-1] == pytest.approx([0, -SHOULDER_Y_M, -reach])
    # q1 +90 deg raises the arm forward (+x)
    assert arm_points((math.pi / 2, 0, 0, 0), +1)[-1][0] == pytest.approx(reach)
    # q2 positive moves either arm towards +y: outwards on the left, inwards on the right
    assert arm_points((0, 0.5, 0, 0), +1)[-1][1] > SHOULDER_Y_M
    assert arm_points((0, -0.5, 0, 0), -1)[-1][1] < -SHOULDER_Y_M
    assert arm_points((0, 0.3, 0, 0), -1)[-1][1] > -SHOULDER_Y_M
    # q4 positive bends the forearm forward; the upper arm stays put
    bent = arm_points((0, 0, 0, math.pi / 2), +1)
    assert bent[3] == pytest.approx(left[3]) and bent[-1][0] == pytest.approx(A1_SEGMENTS_M[2])


@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
def test_quaternion_round_trip(w: float, x: float, y: float, z: float) -> None:
    if w * w + x * x + y * y + z * z < 1e-3:
        return
    q = np.array([w, x, y, z]) / math.sqrt(w * w + x * x + y * y + z * z)
    back = matrix_quat(quat_matrix(q))
    assert min(np.abs(back - q).max(), np.abs(back + q).max()) < 1e-9


async def test_view_serves_updates_and_stops_cleanly() -> None:
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0"), services=["groundstation.view3d"])
    await gs.start()
    view = gs.services["view3d"]
    port = view.port
    try:
        assert port != 0 and gs.urls["viser"] == f"http://127.0.0.1:{port}/"
        t = time.time()
        gs.bus.publish("vehicle/attitude", m.Attitude(t, 0.1, 0.0, 0.5, 0, 0, 0))
        gs.bus.publish("vehicle/pose", m.VehiclePose(t, (1.0, 2.0, 1.5), "mocap"))
        gs.bus.publish("tip/state", m.TipState(t, (1.0, 2.0, 0.5), (0.3, -0.2)))
        gs.bus.publish("vsl/state", m.VslState(t, 1.0, 0.6, 0, 0, 19.0, True, None, None))
        gs.bus.publish("licas/feedback", m.LicasFeedback(t, 1, (0, 0, 0), (0, 0, 0), (0.1, 0.2, 0.3, 0.4),
                                                         (math.nan, 0, 0, 0), *([(0.0,) * 4] * 6)))
        n0 = view.updates
        async with httpx.AsyncClient() as c:
            page = await c.get(gs.urls["viser"])
        # a viser client's WebSocket gets the scene (the subprotocol names viser's version)
        import viser
        async with websockets.connect(f"ws://127.0.0.1:{port}",
                                      subprotocols=[f"viser-v{viser.__version__}"]) as ws:  # type: ignore[list-item]
            first = await asyncio.wait_for(ws.recv(), 5.0)
        await asyncio.sleep(0.3)  # ~9 updates at 30 Hz
        rate_ok = view.updates - n0 >= 4
        health = {h.name: h.state for h in gs.supervisor.health()}
        np.testing.assert_allclose(view.uav.position, (1.0, 2.0, 1.5))
        color = np.asarray(view.vertebrae.batched_colors)[0]
        mid = np.asarray(view.vertebrae.batched_positions)
        section = gs.extras["view3d"]()
    finally:
        await gs.stop()
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert len(first) > 0
    assert rate_ok and health["view3d"] == "running"
    assert color[0] > color[2]  # sigma 0.6: more red than blue
    assert mid.shape == (10, 3) and mid[0][2] < 1.5  # the vertebrae hang below the UAV
    # the page needs the bind to know whether remote viewers can reach viser
    assert section["loopback_only"] is True and section["port"] == port and section["bind_host"] == "127.0.0.1"
    # the port is released: nothing listens there any more
    for _ in range(50):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) != 0:
                break
        await asyncio.sleep(0.1)
    else:
        raise AssertionError("viser still listening after stop")


async def test_a_busy_viser_port_fails_loudly() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        gs = GroundStation(Config(http="127.0.0.1:0", viser=f"127.0.0.1:{port}"), services=["groundstation.view3d"])
        with pytest.raises(ConfigError, match="busy"):
            await gs.start()
        await gs.stop()
