"""sim/motors.py, FullModel's control "external" and sim/sitl_backend.py (without SITL: frames
sent by hand over loopback UDP, as SITL sends them)."""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct

import numpy as np
import pytest

from groundstation.sim.dynamics import FullModel
from groundstation.sim.motors import MotorParams, Quad, hover_throttle, thrust_fraction
from groundstation.sim.params import G
from groundstation.sim.sitl_backend import FRAME_16, MAGIC_16, SitlBackend, parse_frame, specific_force_frd


def pwm_for(fraction: float, p: MotorParams) -> float:
    """The PWM whose static thrust is `fraction` of the maximum (inverting the curve)."""
    e = p.expo
    u = (-(1 - e) + math.sqrt((1 - e) ** 2 + 4 * e * fraction)) / (2 * e)
    a = p.spin_min + u * (p.spin_max - p.spin_min)
    return p.pwm_min + a * (p.pwm_max - p.pwm_min)


def test_thrust_curve_is_ardupilots_and_hover_throttle_holds_the_mass() -> None:
    p = MotorParams()
    assert thrust_fraction(1000, p) == 0.0 and thrust_fraction(1100, p) == 0.0  # below spin_min
    assert thrust_fraction(1950, p) == pytest.approx(1.0) and thrust_fraction(2000, p) == 1.0
    assert thrust_fraction(float("nan"), p) == 0.0
    hover = hover_throttle(8.6)
    assert hover == pytest.approx(0.435, abs=0.001)  # the parameter file's MOT_THST_HOVER
    quad = Quad(p)
    pwm = [pwm_for(hover, p)] * 4
    for _ in range(200):  # past the motors' lag
        thrust, torque = quad.step(pwm, 0.005)
    assert thrust == pytest.approx(8.6 * G, rel=1e-6)
    assert torque == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_motor_torques_have_the_quad_x_signs() -> None:
    p = MotorParams(time_constant_s=1e-6)
    base = pwm_for(0.4, p)
    hi = pwm_for(0.5, p)

    def torque(m1: float, m2: float, m3: float, m4: float) -> tuple[float, float, float]:
        return Quad(p).step([m1, m2, m3, m4], 0.01)[1]

    # FLU torques: +x rolls right side down, +y pitches nose down, +z yaws counter-clockwise
    r, _, _ = torque(base, hi, hi, base)  # the left motors (2 back-left, 3 front-left) push harder
    assert r > 0
    _, q, _ = torque(base, hi, base, hi)  # the back motors (2, 4) push harder: nose down
    assert q > 0
    _, _, y = torque(hi, hi, base, base)  # the CCW props (1, 2) harder: the frame turns clockwise
    assert y < 0


def test_external_control_hover_thrust_holds_and_torques_tilt() -> None:
    m = FullModel(start="air")
    m.control = "external"
    weight = m.mass_kg * G
    m.set_external(weight, (0.0, 0.0, 0.0))
    for _ in range(400):
        m.step(0.0025)
    assert abs(m.position[2] - 2.0) < 1e-6 and np.allclose(m.attitude, 0.0, atol=1e-9)
    m.set_external(weight, (0.5, 0.0, 0.0))  # a roll torque: no autopilot spring pulls it back
    for _ in range(40):
        m.step(0.0025)
    assert m.attitude[0] == pytest.approx(0.5 / 0.17 * 0.1 ** 2 / 2, rel=0.1) and m.rates[0] > 0  # J th" = tau
    m.set_external(weight, (0.0, 0.0, 0.2))
    yaw0 = m.attitude[2]
    for _ in range(40):
        m.step(0.0025)
    assert m.attitude[2] > yaw0  # counter-clockwise
    m.set_external(float("nan"), (0.0, 0.0, 0.0))
    m.set_external(1.0, (0.0, float("inf"), 0.0))
    assert m.rejected == 2 and m.thrust_n == pytest.approx(weight)  # the last good input holds


def test_external_control_lifts_off_from_the_ground_and_lands() -> None:
    m = FullModel(start="ground")
    m.control = "external"
    weight = m.mass_kg * G
    m.set_external(0.5 * weight, (0.0, 0.0, 0.0))
    m.step_many(100, 0.0025)
    assert m.on_ground and m.position[2] == 0.0
    m.set_external(1.2 * weight, (0.0, 0.0, 0.0))
    m.step_many(400, 0.0025)
    assert not m.on_ground and m.position[2] > 0.5 and m.velocity[2] > 0
    m.set_external(0.0, (0.0, 0.0, 0.0))
    m.step_many(2000, 0.0025)
    assert m.on_ground and m.position[2] == 0.0


def test_specific_force_on_the_ground_and_tilted() -> None:
    assert specific_force_frd((0.0, 0.0, 0.0), 0.0, 0.0, 1.0, G) == pytest.approx((0.0, 0.0, -G))
    # rolled 90 degrees right side down (FLU roll +): gravity's reaction along body -y_FLU = +y_FRD
    f = specific_force_frd((0.0, 0.0, 0.0), math.pi / 2, 0.0, 0.0, G)
    assert f == pytest.approx((0.0, -G, 0.0), abs=1e-9)
    # accelerating east with yaw 0 (facing east): forward specific force
    assert specific_force_frd((2.0, 0.0, 0.0), 0.0, 0.0, 0.0, G)[0] == pytest.approx(2.0)


def test_parse_frame_takes_sitl_frames_only() -> None:
    pwm = list(range(1000, 1016))
    assert parse_frame(FRAME_16.pack(MAGIC_16, 800, 7, *pwm)) == (800, 7, tuple(pwm))
    assert parse_frame(FRAME_16.pack(1234, 800, 7, *pwm)) is None
    assert parse_frame(b"\x00" * 10) is None


async def test_backend_answers_each_frame_with_one_compact_json_line() -> None:
    model = FullModel(start="ground")
    backend = SitlBackend(model, port=0, speedup=0.0)
    loop = asyncio.get_running_loop()
    backend.transport, _ = await loop.create_datagram_endpoint(lambda: backend, local_addr=("127.0.0.1", 0))
    port = backend.transport.get_extra_info("sockname")[1]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    try:
        def exchange(count: int, pwm: int) -> bytes:
            sock.sendto(FRAME_16.pack(MAGIC_16, 800, count, *([pwm] * 4 + [0] * 12)), ("127.0.0.1", port))
            return b""

        answers: list[bytes] = []
        for count in (1, 2, 2, 3):  # 2 twice: SITL's resend, answered again without a step
            exchange(count, 1000)
            answers.append(await asyncio.wait_for(loop.sock_recv(sock, 4096), 10))
        sock.sendto(b"garbage", ("127.0.0.1", port))
        exchange(4, 1000)
        answers.append(await asyncio.wait_for(loop.sock_recv(sock, 4096), 10))
        assert backend.frames == 4 and backend.duplicates == 1 and backend.rejected == 1
        assert answers[1] == answers[2]
        for raw in answers:
            assert raw.endswith(b"\n") and b" " not in raw  # ArduPilot's parser rejects spaces
        msg = json.loads(answers[-1])
        assert msg["timestamp"] == pytest.approx(4 / 800)
        assert msg["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -G])
        assert msg["position"] == [0.0, 0.0, -0.0] and len(msg["attitude"]) == 3
        assert model.control == "external" and not model.armed
    finally:
        sock.close()
        await backend.stop()


def test_frame_layout_is_sitls() -> None:
    assert FRAME_16.size == 40 and struct.calcsize("<HHI16H") == 40


async def test_backend_plays_the_transmitter_throttle_low_to_arm_then_centred() -> None:
    loop = asyncio.get_running_loop()
    rc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rc.bind(("127.0.0.1", 0))
    rc.setblocking(False)
    sitl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sitl.bind(("127.0.0.1", 0))
    sitl.setblocking(False)
    backend = SitlBackend(FullModel(start="ground"), port=0, speedup=0.0, rc_port=rc.getsockname()[1])
    backend.transport, _ = await loop.create_datagram_endpoint(lambda: backend, local_addr=("127.0.0.1", 0))
    port = backend.transport.get_extra_info("sockname")[1]
    try:
        # stopped, then spinning: an RC packet at 50 Hz of simulated time (every 16th 800 Hz frame)
        for count in range(1, 18):
            pwm = 1000 if count == 1 else 1300
            sitl.sendto(FRAME_16.pack(MAGIC_16, 800, count, *([pwm] * 4 + [0] * 12)), ("127.0.0.1", port))
            await asyncio.wait_for(loop.sock_recv(sitl, 4096), 10)
        throttles = [struct.unpack("<16H", await asyncio.wait_for(loop.sock_recv(rc, 64), 10))[2]
                     for _ in range(2)]
        assert throttles == [1000, 1500]
    finally:
        rc.close()
        sitl.close()
        await backend.stop()


@pytest.mark.slow
def test_sim_autopilot_sitl_without_a_binary_is_a_one_line_error(tmp_path: object) -> None:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "GROUNDSTATION_SITL"}
    r = subprocess.run([sys.executable, "-m", "groundstation", "sim", "--autopilot", "sitl"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode != 0 and "needs the ArduCopter SITL binary" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "groundstation", "sim", "--autopilot", "sitl", "--sitl",
                        "/nonexistent/arducopter", "--leader", "none", "--licas", "127.0.0.1:0",
                        "--licas-keepalive", "127.0.0.1:0", "--mavlink", "udpout:127.0.0.1:9"],
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode != 0 and "no executable ArduCopter SITL at /nonexistent" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
