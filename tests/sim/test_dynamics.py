"""sim.dynamics: the paper's model against an independent integration, and the full model's
behaviour (hover, position hold, flexible vs rigid, frames, bad input)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from groundstation.sim.dynamics import FullModel, PaperModel, expm, paper_matrices
from groundstation.sim.params import PaperParams, SimParams

DT = 0.0025


def paper_rhs(p: PaperParams, sigma: float, tau_w: float, tau_d: float):
    """The paper's two equations, written out again (not from paper_matrices)."""
    ks, cs = sigma * p.k_max, sigma * p.c_max

    def f(_t: float, x: np.ndarray) -> list[float]:
        th, thd, al, ald = x
        thdd = (ks * al + cs * ald + tau_w - (p.Dc + cs) * thd - (p.Kc + ks) * th) / p.J
        aldd = (ks * th + cs * thd + tau_d - (p.c_p + cs) * ald - (p.m_p * p.g * p.l + ks) * al) / (
            p.m_p * p.l ** 2)
        return [thd, thdd, ald, aldd]
    return f


def test_expm_matches_scipy() -> None:
    rng = np.random.default_rng(1)
    for scale in (1e-3, 1.0, 30.0):
        a = rng.normal(size=(7, 7)) * scale
        ref = scipy.linalg.expm(a)
        assert np.abs(expm(a) - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())


def test_paper_matrices_are_the_paper_equations() -> None:
    p = SimParams().paper()
    a, b = paper_matrices(p, 0.37)
    x = np.array([0.01, -0.2, 0.03, 0.4])
    u = np.array([0.5, -1.5])
    assert np.allclose(a @ x + b @ u, paper_rhs(p, 0.37, 0.5, -1.5)(0.0, x), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("sigma", [0.0, 0.35, 1.0])
def test_paper_model_matches_solve_ivp(sigma: float) -> None:
    """Exact discretisation vs RK45 at tight tolerance, through a torque pulse and a hit."""
    p = SimParams().paper()
    model = PaperModel(p, sigma=sigma)
    model.alpha_dot = 0.3  # a tip hit at t=0
    x = np.array([0.0, 0.0, 0.0, 0.3])
    # segments of constant input: (duration, tau_w, tau_d)
    segments = [(1.0, 0.0, 0.0), (0.2, 0.0, 2.0), (0.5, 0.4, 0.0), (3.3, 0.0, 0.0)]
    worst = 0.0
    for dur, tw, td in segments:
        n = int(round(dur / DT))
        sol = solve_ivp(paper_rhs(p, sigma, tw, td), (0.0, n * DT), x, method="DOP853",
                        rtol=1e-12, atol=1e-14, t_eval=np.arange(1, n + 1) * DT)
        for k in range(n):
            model.step(DT, tw, td)
            ref = sol.y[:, k]
            worst = max(worst, abs(model.theta - ref[0]), abs(model.alpha - ref[2]))
        x = sol.y[:, -1]
    assert worst < 1e-6, worst
    assert max(abs(model.theta), abs(model.alpha)) > 1e-4  # something happened


def test_paper_flexible_hit_leaves_attitude_exactly_zero_and_swings_at_pendulum_frequency() -> None:
    p = SimParams().paper()
    model = PaperModel(p, sigma=0.0)
    model.apply_tip_impulse(1.0)
    assert model.alpha_dot == pytest.approx(1.0 * p.l / (p.m_p * p.l ** 2))
    alphas = []
    for _ in range(int(12.0 / DT)):
        model.step(DT)
        assert model.theta == 0.0 and model.theta_dot == 0.0
        alphas.append(model.alpha)
    a = np.array(alphas)
    assert np.abs(a).max() > 0.05
    # zero crossings (linear interpolation) -> damped frequency
    idx = np.nonzero(np.diff(np.signbit(a)))[0]
    tz = [(i + 1 + a[i] / (a[i] - a[i + 1])) * DT for i in idx]
    half_periods = np.diff(tz)
    omega_measured = math.pi / float(np.mean(half_periods))
    omega_d = model.damped_pendulum_frequency()
    assert omega_measured == pytest.approx(omega_d, rel=2e-4)
    assert omega_d == pytest.approx(math.sqrt(p.g / p.l), rel=0.01)  # "sqrt(g/l)-ish"
    # and the FFT peak agrees within its resolution
    spec = np.abs(np.fft.rfft(a - a.mean(), n=1 << 16))
    f_peak = np.fft.rfftfreq(1 << 16, DT)[int(np.argmax(spec))]
    assert 2 * math.pi * f_peak == pytest.approx(omega_d, rel=0.03)


def test_paper_rigid_alpha_follows_theta() -> None:
    p = SimParams().paper()
    rigid, flex = PaperModel(p, sigma=1.0), PaperModel(p, sigma=0.0)
    worst_gap = peak = flex_peak_theta = 0.0
    for k in range(int(8.0 / DT)):
        tau = 2.0 if 400 <= k < 480 else 0.0
        rigid.step(DT, 0.0, tau)
        flex.step(DT, 0.0, tau)
        worst_gap = max(worst_gap, abs(rigid.alpha - rigid.theta))
        peak = max(peak, abs(rigid.theta))
        flex_peak_theta = max(flex_peak_theta, abs(flex.theta))
    assert peak > 5e-3
    assert worst_gap < 0.1 * peak  # alpha ~ theta: they move together
    assert flex_peak_theta == 0.0  # flexible: the UAV never feels it


def test_paper_bad_input() -> None:
    with pytest.raises(ValueError):
        PaperModel(sigma=1.5)
    with pytest.raises(ValueError):
        PaperModel(PaperParams(J=-1.0))
    m = PaperModel()
    with pytest.raises(ValueError):
        m.step(DT, float("nan"))
    with pytest.raises(ValueError):
        m.step(0.0)
    with pytest.raises(ValueError):
        m.apply_tip_impulse(float("inf"))
    m.sigma = float("nan")
    with pytest.raises(ValueError):
        m.step(DT)
    assert m.state == (0.0, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------ FullModel


def run(m: FullModel, seconds: float, dt: float = DT) -> list[np.ndarray]:
    out = []
    for _ in range(int(round(seconds / dt))):
        m.step(dt)
        out.append(np.concatenate([m.position, m.attitude, m.alpha]))
    return out


def test_full_hovers_still_at_2m() -> None:
    m = FullModel()
    assert m.armed and not m.on_ground and m.control == "position"
    run(m, 10.0)
    assert np.abs(m.position - [0.0, 0.0, 2.0]).max() < 1e-9
    assert np.abs(m.attitude).max() < 1e-12 and np.abs(m.alpha).max() < 1e-12
    assert m.t == pytest.approx(10.0)
    total = 5.4 + 1.2 + 2.0
    assert m.thrust_n == pytest.approx(total * 9.80665, rel=1e-9)
    assert m.link_tension_n() == pytest.approx((1.2 + 2.0) * 9.80665, rel=1e-6)
    assert np.allclose(m.tip_position(), [0.0, 0.0, 1.0], atol=1e-9)


def test_full_zero_payload_is_finite() -> None:
    m = FullModel(payload_kg=0.0)
    m.apply_tip_impulse([0.5, -0.5])
    states = np.array(run(m, 5.0))
    assert np.isfinite(states).all()
    assert np.abs(states[:, 6:]).max() > 0.05  # the bare link swings


def test_full_position_hold_returns_after_impulse() -> None:
    m = FullModel()
    m.apply_tip_impulse([2.0, 1.0, 0.0])
    states = np.array(run(m, 25.0))
    dev = np.linalg.norm(states[:, :3] - [0.0, 0.0, 2.0], axis=1)
    assert dev.max() > 0.02  # the hit moved the UAV
    assert dev[-1] < 0.01  # and position hold brought it back
    assert np.abs(m.alpha).max() < 0.01


@pytest.mark.parametrize("payload", [2.0, 0.6])
def test_full_rigid_transmits_more_attitude_than_flexible(payload: float) -> None:
    peaks = {}
    for sigma in (0.0, 1.0):
        m = FullModel(payload_kg=payload)
        m.sigma = sigma
        m.apply_tip_impulse([1.0, 0.0])
        states = np.array(run(m, 6.0))
        peaks[sigma] = np.abs(states[:, 3:5]).max()
        if sigma == 0.0:
            assert np.abs(states[:, 6:8]).max() > 2.0 * peaks[sigma]  # the tip swings, the UAV less
        else:
            # alpha ~ theta once the link's fast bending mode (~10 Hz) has rung down
            after = states[int(0.3 / DT):]
            gap = np.abs(after[:, 6:8] - after[:, 3:5]).max()
            assert gap < 0.1 * np.abs(after[:, 6:8]).max()
    assert peaks[1.0] > 1.5 * peaks[0.0], peaks


def test_full_matches_independent_linear_model() -> None:
    """Attitude control (theta_sp = 0), one axis hit: vs solve_ivp of the 3-DOF equations."""
    p = SimParams()
    m = FullModel(p, payload_kg=2.0)
    m.control = "attitude"
    m.sigma = 0.4
    imp = 0.05
    m.apply_tip_impulse([0.0, imp])  # +y in the heading frame: the roll axis (alpha_x)
    v, l_ = p.vsl, p.vsl.length_m
    mt = p.uav.mass_kg + v.mass_kg + 2.0
    s = (2.0 + v.mass_kg / 2) * l_
    ip = (2.0 + v.mass_kg / 3) * l_ ** 2
    j, kc, dc = p.uav.inertia_xx, p.attitude.k_c, p.attitude.d_c
    ks, cs = 0.4 * v.k_max, 0.4 * v.c_max
    mass = np.array([[mt, 0, s], [0, j, 0], [s, 0, ip]])
    # impulse (imp on q, imp l on alpha) -> initial velocities
    q0d = np.linalg.solve(mass, [imp, 0.0, imp * l_])

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        q, th, al, qd, thd, ald = x
        force = np.array([
            -mt * p.g * math.sin(th) - p.uav.drag_n_per_m_s * qd,
            -kc * th - dc * thd - ks * (th - al) - cs * (thd - ald),
            -s * p.g * math.sin(al) - v.c_p * ald - ks * (al - th) - cs * (ald - thd),
        ])
        return np.concatenate([[qd, thd, ald], np.linalg.solve(mass, force)])

    n = int(3.0 / DT)
    sol = solve_ivp(f, (0, n * DT), [0, 0, 0, *q0d], method="DOP853", rtol=1e-11, atol=1e-13,
                    t_eval=np.arange(1, n + 1) * DT)
    worst = 0.0
    for k in range(n):
        m.step(DT)
        worst = max(worst, abs(m.position[1] - sol.y[0, k]), abs(m.attitude[0] - sol.y[1, k]),
                    abs(m.alpha[0] - sol.y[2, k]))
    assert np.abs(sol.y[2]).max() > 1e-3
    assert worst < 1e-6, worst  # measured 2.8e-7 (the sin terms are held over 2.5 ms)


def test_full_step_size_convergence_and_stability() -> None:
    """400 Hz against 3200 Hz through a hit, a sigma ramp and a payload change; dt=0.01 stable."""
    def scenario(dt: float) -> np.ndarray:
        m = FullModel(payload_kg=2.0)
        m.apply_tip_impulse([1.0, 0.5])
        rows = []
        for k in range(int(round(8.0 / dt))):
            t = k * dt
            m.sigma = min(max((t - 2.0) / 7.8 * 4, 0.0), 1.0)
            if abs(t - 5.0) < dt / 2:
                m.payload_kg = 2.6
            m.step(dt)
            if abs((k + 1) * dt / 0.01 - round((k + 1) * dt / 0.01)) < 1e-6:
                rows.append(np.concatenate([m.position, m.attitude, m.alpha]))
        return np.array(rows)

    ref = scenario(DT / 8)
    fast = scenario(DT)
    coarse = scenario(0.01)  # the world may step at 100 Hz: sub-stepped to 400 Hz inside
    assert np.isfinite(coarse).all()
    assert np.abs(fast - ref).max() < 2e-4  # measured 3.6e-5
    assert np.abs(coarse - ref).max() < 1e-3  # measured 1.6e-4


def test_full_ground_start_takeoff_and_land() -> None:
    m = FullModel(start="ground")
    assert m.on_ground and not m.armed
    run(m, 1.0)
    assert m.position[2] == 0.0 and m.thrust_n == 0.0
    m.armed = True
    m.position_setpoint = [0.0, 0.0, 2.0]
    run(m, 10.0)
    assert not m.on_ground and m.position[2] == pytest.approx(2.0, abs=0.03)
    m.control = "land"
    run(m, 6.0)
    assert m.on_ground and not m.armed and m.position[2] == 0.0
    assert m.tip_position()[2] == 0.0  # the link lies on the floor


def test_full_payload_change_in_flight_altitude_recovers() -> None:
    m = FullModel(payload_kg=0.0)
    run(m, 1.0)
    m.payload_kg = 2.6  # picked up LiCAS + box
    states = np.array(run(m, 12.0))
    assert states[:, 2].min() < 1.99  # it sagged
    assert m.position[2] == pytest.approx(2.0, abs=0.01)


def test_full_fan_steady_deflection_flexible() -> None:
    m = FullModel(payload_kg=0.2)
    m.set_fan([1.0, 0.0, 0.0])
    run(m, 20.0)
    v = m.params.vsl
    s_g = (0.2 + v.mass_kg / 2) * v.length_m * m.params.g
    # a force along +x pushes the tip forward: alpha_y negative; tan(alpha) ~ F l / (S g)
    assert m.alpha[1] == pytest.approx(-math.atan(1.0 * v.length_m / s_g), rel=0.05)
    assert abs(m.position[0]) < 0.01  # the velocity integrator removes the steady offset
    gusty = FullModel(payload_kg=0.2)
    gusty.set_fan([1.0, 0.0], gust_n=0.5, gust_hz=0.5, seed=3)
    forces = [gusty.tip_force(t)[0] for t in np.arange(0, 20, 0.05)]
    assert 0.4 < max(forces) - 1.0 <= 0.5 + 1e-9 and min(forces) < 0.7


def test_full_frames_tip_geometry_and_quaternions() -> None:
    m = FullModel()
    m.sigma = 1.0
    m.yaw_setpoint = math.pi / 2  # face north
    run(m, 8.0)
    assert m.attitude[2] == pytest.approx(math.pi / 2, abs=1e-3)
    m.apply_tip_impulse([0.0, 0.5])  # push the tip north = forward in this heading
    run(m, 0.3)
    al = m.alpha
    d = m.tip_position() - m.position
    c, s = math.cos(-m.attitude[2]), math.sin(-m.attitude[2])
    dh = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    assert math.atan2(dh[1], -dh[2]) == pytest.approx(al[0], abs=1e-9)  # docs/frames.md
    assert math.atan2(-dh[0], -dh[2]) == pytest.approx(al[1], abs=1e-9)
    assert al[1] < -0.01  # tip forward -> alpha_y negative
    assert m.attitude[1] < -0.005  # rigid: nose pitched up with it (pitch nose-down positive)
    # the UAV quaternion: body -z is (nearly) the link direction when rigid
    w, x, y, z = m.uav_quaternion()
    assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
    rot = _rot(m.uav_quaternion())
    link = d / np.linalg.norm(d)
    assert np.dot(rot @ [0, 0, -1], link) > 0.999
    assert np.allclose(_rot(m.tip_quaternion()) @ [0, 0, -1], link, atol=1e-9)
    # tip velocity agrees with a finite difference of the tip position
    p0 = m.tip_position()
    v0 = m.tip_velocity()
    m.step(1e-4)
    assert np.allclose((m.tip_position() - p0) / 1e-4, v0, atol=2e-3)


def _rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_full_roll_sign_right_side_down() -> None:
    m = FullModel()
    m.position_setpoint = [0.0, -1.0, 2.0]  # go right (south, yaw 0)
    run(m, 0.5)
    assert m.attitude[0] > 0.01  # roll right-side-down to accelerate right
    rot = _rot(m.uav_quaternion())
    assert (rot @ [0, 1, 0])[2] > 0  # the left side is up
    assert m.velocity[1] < 0


def test_full_battery_drains_plausibly() -> None:
    m = FullModel()
    run(m, 60.0, dt=0.01)
    used = 1.0 - m.battery_fraction()
    flight_min = 1.0 / used  # minutes of hover on a full pack
    assert 8.0 < flight_min < 30.0, flight_min


def test_full_bad_input_is_refused() -> None:
    m = FullModel()
    m.sigma = float("nan")
    m.sigma = None  # type: ignore[assignment]
    assert m.sigma == 0.0 and m.rejected == 2
    m.sigma = 3.0
    assert m.sigma == 1.0
    for bad in (-1.0, float("nan"), 50.0):
        with pytest.raises(ValueError):
            m.payload_kg = bad
    with pytest.raises(ValueError):
        m.control = "acro"
    with pytest.raises(ValueError):
        m.apply_tip_impulse([float("nan"), 0.0])
    with pytest.raises(ValueError):
        m.apply_tip_impulse([1.0])
    with pytest.raises(ValueError):
        m.set_fan([1.0, 0.0], gust_n=-1.0)
    with pytest.raises(ValueError):
        m.position_setpoint = [0.0, float("inf"), 2.0]
    with pytest.raises(ValueError):
        m.payload_com_offset = [5.0, 0.0]
    with pytest.raises(ValueError):
        m.step(0.0)
    with pytest.raises(ValueError):
        FullModel(start="orbit")
    with pytest.raises(ValueError):
        m.position_setpoint[0] = 3.0  # read-only view: assign a new vector instead
    run(m, 1.0)
    assert np.abs(m.position - [0, 0, 2]).max() < 1e-9  # nothing reached the dynamics


@pytest.mark.parametrize("sigma, payload, lean_max", [(0.0, 2.0, 0.3), (1.0, 0.0, 0.4), (1.0, 2.0, 0.55)])
def test_full_guided_move_is_smooth_and_arrives(sigma: float, payload: float, lean_max: float) -> None:
    """A 4 m setpoint jump, shaped as ArduCopter's GUIDED does (WPNAV_ACCEL 2.5 m/s^2, PSC_JERK_XY
    5 m/s^3): flexible, the lean peaks near atan(2.5 / g) = 14 deg (ArduCopter SITL flying this
    physics: 15.0 deg over 3 m, docs/comparison.md); a rigid link's rocking adds to it, with 2 kg
    up to the 30 deg lean limit (ArduCopter SITL: 30.8 deg over 3 m), and it arrives."""
    m = FullModel(payload_kg=payload)
    m.sigma = sigma
    m.position_setpoint = [4.0, 0.0, 2.0]
    states = np.array(run(m, 25.0))  # the rigid link's rocking is lightly damped (zeta ~0.04)
    assert np.abs(states[:, 4]).max() < lean_max  # measured 14.5, 20.2 and 30.2 deg
    assert np.abs(states[:, 0] - 4.0).max() > 3.9  # it did start from 0
    assert abs(states[-1, 0] - 4.0) < 0.05 and abs(states[-1, 1]) < 1e-6
    assert states[:, 0].max() < 4.25  # little overshoot (rigid: the rocking adds ~0.2 m)


def test_full_attitude_mode_drifts_and_position_mode_is_bumpless() -> None:
    m = FullModel()
    m.control = "attitude"
    m.apply_tip_impulse([3.0, 0.0])
    run(m, 3.0)
    drifted = m.position.copy()
    assert np.linalg.norm(drifted[:2]) > 0.05  # no position hold in ALT_HOLD-like mode
    assert m.position[2] == pytest.approx(2.0, abs=0.02)  # but the altitude is held
    m.position_setpoint = m.position
    m.control = "position"
    states = np.array(run(m, 10.0))
    assert np.abs(states[:, 4]).max() < 0.1
    assert np.linalg.norm(m.velocity) < 0.02


def test_paper_params_defaults_match_the_simulator() -> None:
    assert PaperParams() == SimParams().paper()
    assert SimParams().paper(0.0).m_p == pytest.approx(0.4)  # the bare VSL's tip equivalent


# ------------------------------------------------------------------ the fast path


def _state(m: FullModel) -> np.ndarray:
    """Every output of the contract plus the controller's internal state, as one vector."""
    return np.concatenate([
        [m.t, m.thrust_n, m.battery_fraction() * 1e3, m.link_tension_n(), float(m.on_ground),
         float(m.armed)],
        m.position, m.velocity, m.attitude, m.rates, m.alpha, m.alpha_dot, m.tip_position(),
        m.tip_velocity(), [m._ivx, m._ivy, m._ivz, m._iaz], m._pt, m._vt, m._at, m._dv[:2]])


def _busy_flight(m: FullModel, dt: float, seconds: float, many: bool = False) -> np.ndarray:
    """Every input the contract has, changed between steps: fan + gusts, hits, a sigma ramp, a
    move with a yaw turn, payload pick-up with a CoM offset, ALT_HOLD, position again, land.

    `many`: the stretches between input changes go through step_many instead of step.
    """
    events: dict[int, Any] = {}

    def at(t: float, fn: Any) -> None:
        events.setdefault(int(round(t / dt)), []).append(fn)

    at(0.0, lambda: m.set_fan([0.5, 0.2], gust_n=0.3, seed=1))
    for s in range(int(seconds)):
        at(s + 0.5, lambda: m.apply_tip_impulse((0.3, -0.2)))
    at(3.0, lambda: setattr(m, "position_setpoint", (2.0, -1.0, 2.5)))
    at(3.0, lambda: setattr(m, "yaw_setpoint", 1.0))
    at(6.0, lambda: setattr(m, "payload_kg", 2.6))
    at(6.0, lambda: setattr(m, "payload_com_offset", (0.05, -0.02)))
    at(8.0, lambda: setattr(m, "control", "attitude"))
    at(9.0, lambda: setattr(m, "control", "position"))
    at(9.0, lambda: m.set_fan([0.0, 1.0, 0.2]))
    at(11.0, lambda: setattr(m, "control", "land"))
    n = int(round(seconds / dt))
    rows = []
    k = 0
    while k < n:
        for fn in events.get(k, ()):
            fn()
        t = k * dt
        sigma = min(1.0, max(0.0, (t - 1.0) / 7.8 * 4.0))  # ramps over 1..2.95 s
        m.sigma = sigma
        if many:
            # up to the next event, the next sigma change or the next sample, whichever first
            j = k + 1
            while (j < n and j not in events and j % 20 != 0
                   and min(1.0, max(0.0, (j * dt - 1.0) / 7.8 * 4.0)) == sigma):
                j += 1
            m.step_many(j - k, dt)
            k = j
        else:
            m.step(dt)
            k += 1
        if k % 20 == 0:
            rows.append(_state(m))
    return np.array(rows)


@pytest.mark.parametrize(("dt", "start"), [(0.0025, "air"), (0.01, "air"), (0.03, "air"),
                                           (0.0025, "ground")])
def test_fast_path_matches_the_plain_substep(dt: float, start: str) -> None:
    """`_fly` (what step and step_many run) against `_substep`, the plain version, to 1e-9."""
    def flight(reference: bool, many: bool) -> np.ndarray:
        m = FullModel(payload_kg=2.0, start=start)
        m._reference = reference
        if start == "ground":
            m.armed = True
            m.position_setpoint = (0.0, 0.0, 1.5)
        return _busy_flight(m, dt, 17.0, many)

    plain = flight(True, False)
    fast = flight(False, False)
    many = flight(False, True)
    assert plain[-1][4] == 1.0 and plain[-1][5] == 0.0  # landed and disarmed in the end
    assert np.ptp(plain[:, 6], axis=0) > 1.0 and np.abs(plain[:, 15:19]).max() > 1e-3  # it moved
    assert np.abs(fast - plain).max() < 1e-9  # measured ~3e-11
    assert np.abs(many - plain).max() < 1e-9


def test_step_many_equals_steps_and_refuses_bad_counts() -> None:
    a, b = FullModel(payload_kg=2.0), FullModel(payload_kg=2.0)
    for m in (a, b):
        m.sigma = 1.0
        m.apply_tip_impulse((0.5, 0.0))
    for _ in range(150):
        a.step(0.005)
    b.step_many(150, 0.005)
    assert np.abs(_state(a) - _state(b)).max() < 1e-12
    assert abs(b.t - 0.75) < 1e-9
    b.step_many(0, 0.005)
    assert abs(b.t - 0.75) < 1e-9
    b.step_many(np.int64(2), 0.02)  # numpy integers count; 0.02 s steps are sub-stepped
    assert abs(b.t - 0.79) < 1e-9
    for bad_n in (-1, 1.5, "3", True, None):
        with pytest.raises(ValueError):
            b.step_many(bad_n, 0.01)  # type: ignore[arg-type]
    for bad_dt in (0.0, -0.01, 1.5, math.nan, math.inf):
        with pytest.raises(ValueError):
            b.step_many(3, bad_dt)
    assert abs(b.t - 0.79) < 1e-9 and np.isfinite(_state(b)).all()


def test_fast_path_sees_every_input_change() -> None:
    """Each setter between two steps must reach the cached constants (a stale pack would not)."""
    changes = [
        lambda m: setattr(m, "sigma", 0.7),
        lambda m: setattr(m, "payload_kg", 0.6),
        lambda m: setattr(m, "payload_com_offset", (0.1, 0.0)),
        lambda m: setattr(m, "position_setpoint", (0.5, 0.0, 2.0)),
        lambda m: setattr(m, "yaw_setpoint", 0.5),
        lambda m: setattr(m, "control", "attitude"),
        lambda m: setattr(m, "armed", False),
        lambda m: m.set_fan((1.0, 0.0), gust_n=0.5),
        lambda m: m.apply_tip_impulse((0.2, 0.1)),
    ]
    for change in changes:
        ms = [FullModel(payload_kg=2.0) for _ in range(3)]
        ms[0]._reference = True
        for i, m in enumerate(ms):
            m.set_fan((0.0, 0.3))
            for _ in range(8):
                m.step(0.0025)  # the fast ones now have their constants cached
            if i < 2:
                change(m)
            for _ in range(40):
                m.step(0.0025)
        assert np.abs(_state(ms[0]) - _state(ms[1])).max() < 1e-9
        assert np.abs(_state(ms[0]) - _state(ms[2])).max() > 1e-6  # the change did something


def test_fast_path_survives_copy_and_pickle_and_external_time() -> None:
    """The fast path's generator holds the state between steps: copies, pickles and an assigned
    `t` must neither share it nor go stale."""
    import copy
    import pickle

    m = FullModel(payload_kg=2.0)
    m.sigma = 1.0
    m.apply_tip_impulse((0.4, 0.1))
    for _ in range(50):
        m.step(0.0025)
    twins = [copy.deepcopy(m), pickle.loads(pickle.dumps(m))]
    for x in [m, *twins]:
        for _ in range(100):
            x.step(0.0025)
    for x in twins:
        assert np.array_equal(_state(x), _state(m))
    twins[0].step(0.0025)  # stepping a copy leaves the original alone
    assert twins[0].t > m.t and np.array_equal(_state(twins[1]), _state(m))
    m.t = 100.0  # an assigned clock is seen by the next step
    m.step(0.0025)
    assert abs(m.t - 100.0025) < 1e-12
