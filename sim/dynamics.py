"""Dynamics of the UAV + Variable Stiffness Link + tip payload.

Two models:

- `PaperModel`: the paper's one-axis coupled linear time-varying system, exactly
  (section MODELING):

      J th'' + (Dc + cs) th' + (Kc + ks) th = ks al + cs al' + tau_w
      m_p l^2 al'' + (c_p + cs) al' + (m_p g l + ks) al = ks th + cs th' + tau_d
      ks = sigma k_max,  cs = sigma c_max

  integrated by exact discretisation: the 4x4 system's matrix exponential with zero-order-hold
  inputs, cached by (sigma, dt). Exact to rounding for piecewise-constant sigma and torques.

- `FullModel`: the simulator (docs/architecture.md "Simulator contract"). Both tilt axes run
  the paper's coupled model (x: roll with alpha_x, y: pitch with alpha_y), extended with the
  UAV's horizontal translation (a 3-DOF q / theta / alpha system per axis whose mass matrix
  couples the pendulum to the moving attachment), ArduPilot-like position, altitude and yaw
  hold, thrust, drag, payload changes, CoM offset, tip impulses, fans and battery drain.
  The linear part of each axis is discretised exactly (6x6 matrix exponential, cached by
  quantised sigma and payload); the controller (100 Hz) and the nonlinear remainders (sin
  terms, thrust changes) are held over each sub-step (<= 10 ms), as an autopilot's outputs
  are. docs/model.md has the equations and the tested accuracy.

No numpy in the per-step path: the matrices are flattened to tuples of floats, because numpy's
per-call overhead on 6x6 products costs more than the arithmetic. `FullModel` steps through
`_flyer`, a generator whose local variables hold the state, constants and coefficients between
calls (reloaded only when something changed from outside; the held inputs folded into per-row
constants; `step_many` runs many sub-steps per call), and keeps `_substep`, the same sub-step
written plainly, as the reference the tests hold the fast path to (1e-9). docs/model.md
section 4 has the speed figures.
"""

from __future__ import annotations

import math
import operator
import random
from collections.abc import Generator, Sequence
from typing import Any

import numpy as np

from groundstation.devices.frames import heading_to_world, quat_from_euler, world_to_heading, wrap_pi
from groundstation.sim.params import PaperParams, SimParams

CONTROL_MODES = ("position", "land", "attitude", "off", "external")
VecLike = Sequence[float] | np.ndarray  # what the vector inputs accept
# FullModel quantises sigma to 1/200 for its matrix cache (|error| <= 0.0025, i.e. k_s within
# 1.5 N m/rad): a 7.8 s transition then costs 200 matrix exponentials per axis, not 1000
SIGMA_STEPS = 200
# The position/altitude controller runs at 100 Hz here (ArduPilot: at the 400 Hz loop rate); its
# outputs are held in between. Its loops are ~1 Hz, so this costs no accuracy and saves time.
CONTROL_HZ = 100.0
CONTROL_PERIOD_S = 1.0 / CONTROL_HZ
# FullModel sub-steps to at most the controller period: between controller updates the linear
# part is integrated exactly: 10 ms steps stay within 2e-4 of a 0.3 ms reference (tested).
MAX_SUBSTEP_S = CONTROL_PERIOD_S
_CACHE_LIMIT = 8192
INF = math.inf
D_RESET = (0.0, 0.0, INF, INF)  # the PSC's D term after a reset: no previous error


def _sqrt_controller(err: float, p: float, limit: float, dt: float) -> float:
    """ArduPilot's square-root controller (AP_Math's control helpers) on a magnitude `err` >= 0:
    linear with gain `p` near zero, sqrt(2 limit (err - limit / 2p^2)) beyond limit / p^2 (so
    that decelerating at `limit` just reaches zero), and never more than closes `err` in `dt`."""
    linear = limit / (p * p)
    out = math.sqrt(2.0 * limit * (err - 0.5 * linear)) if err > linear else err * p
    return min(out, err / dt)


def shape_target(spx: float, spy: float, ptx: float, pty: float, vtx: float, vty: float, atx: float,
                 aty: float, speed_max: float, accel_max: float, jerk_max: float,
                 dt: float) -> tuple[float, float, float, float, float, float]:
    """One step of ArduPilot's horizontal kinematic target (AC_PosControl's input_pos_xyz with
    shape_pos_vel_accel_xy) towards the setpoint (spx, spy): the target's position, velocity and
    acceleration (ENU m, m/s, m/s^2) move on a jerk-limited path with its speed, acceleration
    and jerk at most `speed_max`, `accel_max` (WPNAV_ACCEL) and `jerk_max` (PSC_JERK_XY); the
    position controller tracks it with the acceleration fed forward. A 3 m goto then peaks
    near `accel_max` (atan(2.5 / 9.81) = 14 deg of lean), as ArduCopter flies it.

    Returns (ptx, pty, vtx, vty, atx, aty) after `dt`."""
    ptx += vtx * dt + 0.5 * atx * dt * dt  # the target moves on with its acceleration
    pty += vty * dt + 0.5 * aty * dt * dt
    vtx += atx * dt
    vty += aty * dt
    # the velocity that closes the position error, decelerating at half the limit
    ex, ey = spx - ptx, spy - pty
    e = math.hypot(ex, ey)
    vdx = vdy = 0.0
    if e > 0.0:
        sp_ = min(_sqrt_controller(e, 0.5 * jerk_max / accel_max, 0.5 * accel_max, dt), speed_max)
        vdx, vdy = ex * sp_ / e, ey * sp_ / e
    # the acceleration that closes the velocity error, within accel_max
    dvx, dvy = vdx - vtx, vdy - vty
    dv = math.hypot(dvx, dvy)
    adx = ady = 0.0
    if dv > 0.0:
        a_ = min(_sqrt_controller(dv, jerk_max / accel_max, jerk_max, dt), accel_max)
        adx, ady = dvx * a_ / dv, dvy * a_ / dv
    # reached with the jerk limit
    dax, day = adx - atx, ady - aty
    da = math.hypot(dax, day)
    step = jerk_max * dt
    if da > step:
        dax, day = dax * step / da, day * step / da
    return ptx, pty, vtx, vty, atx + dax, aty + day


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with the (6, 6) Pade approximant.

    Golub & Van Loan, Matrix Computations, alg. 11.3.1: relative error ~1e-16 for
    ||A / 2^s||_1 <= 1/2. Ours rather than scipy.linalg.expm, whose bundled BLAS threads take
    milliseconds per call on a busy 2-core machine (tests compare the two).

    Args:
        a: (n, n) matrix.
    """
    a = np.asarray(a, dtype=float)
    norm = float(np.abs(a).sum(axis=0).max()) if a.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0 ** s)
    eye = np.eye(a.shape[0])
    q = 6
    c = 1.0
    term = eye
    num = eye.copy()
    den = eye.copy()
    for k in range(1, q + 1):
        c *= (q - k + 1) / (k * (2 * q - k + 1))
        term = x @ term
        num += c * term
        den += (-c if k % 2 else c) * term
    e = np.linalg.solve(den, num)
    for _ in range(s):
        e = e @ e
    return e


def zoh_discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B u with u held constant over `dt`.

    Args:
        a: (n, n) state matrix.
        b: (n, m) input matrix.
        dt: step, s.

    Returns:
        (Phi, Gamma) with x[k+1] = Phi x[k] + Gamma u[k].
    """
    n, m = a.shape[0], b.shape[1]
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = a
    aug[:n, n:] = b
    e = expm(aug * dt)
    return e[:n, :n], e[:n, n:]


def paper_matrices(p: PaperParams, sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """The paper's model as x' = A x + B u, x = (th, th', al, al'), u = (tau_w, tau_d).

    Args:
        p: the nine parameters.
        sigma: stiffness in [0, 1].
    """
    ks, cs = sigma * p.k_max, sigma * p.c_max
    ip = p.m_p * p.l * p.l
    a = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-(p.Kc + ks) / p.J, -(p.Dc + cs) / p.J, ks / p.J, cs / p.J],
        [0.0, 0.0, 0.0, 1.0],
        [ks / ip, cs / ip, -(p.m_p * p.g * p.l + ks) / ip, -(p.c_p + cs) / ip],
    ])
    b = np.array([[0.0, 0.0], [1.0 / p.J, 0.0], [0.0, 0.0], [0.0, 1.0 / ip]])
    return a, b


def _check_sigma(sigma: float) -> float:
    s = float(sigma)
    if not (0.0 <= s <= 1.0):  # also rejects NaN
        raise ValueError(f"sigma must be in [0, 1], got {sigma!r}")
    return s


class PaperModel:
    """The paper's one-axis coupled model (roll or pitch), integrated exactly.

    State `theta`, `theta_dot` (UAV attitude), `alpha`, `alpha_dot` (VSL tip deflection from
    the vertical), rad and rad/s; `sigma` in [0, 1] may change between steps.
    """

    def __init__(self, params: PaperParams | None = None, sigma: float = 0.0) -> None:
        """Args:
        params: the nine parameters (default `SimParams().paper()`, 2 kg plate).
        sigma: initial stiffness, 0 flexible .. 1 rigid.
        """
        self.params = params or SimParams().paper()
        self.params.validate()
        self.sigma = _check_sigma(sigma)
        self.t = 0.0
        self.theta = self.theta_dot = self.alpha = self.alpha_dot = 0.0
        self._cache: dict[tuple[float, float], tuple[float, ...]] = {}

    def _coefficients(self, sigma: float, dt: float) -> tuple[float, ...]:
        key = (sigma, dt)
        c = self._cache.get(key)
        if c is None:
            phi, gam = zoh_discretize(*paper_matrices(self.params, sigma), dt)
            c = tuple(float(v) for v in np.hstack([phi, gam]).ravel())
            if len(self._cache) >= _CACHE_LIMIT:
                self._cache.clear()
            self._cache[key] = c
        return c

    def step(self, dt: float, tau_w: float = 0.0, tau_d: float = 0.0) -> None:
        """Advance by `dt` with the torques held constant over the step.

        Args:
            dt: step, s (> 0).
            tau_w: external torque on the UAV attitude, N m.
            tau_d: external torque on the pendulum (a force F at the tip: F l), N m.
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if not (math.isfinite(tau_w) and math.isfinite(tau_d)):
            raise ValueError("tau_w and tau_d must be finite")
        c = self._coefficients(_check_sigma(self.sigma), dt)
        x0, x1, x2, x3 = self.theta, self.theta_dot, self.alpha, self.alpha_dot
        self.theta = c[0] * x0 + c[1] * x1 + c[2] * x2 + c[3] * x3 + c[4] * tau_w + c[5] * tau_d
        self.theta_dot = c[6] * x0 + c[7] * x1 + c[8] * x2 + c[9] * x3 + c[10] * tau_w + c[11] * tau_d
        self.alpha = c[12] * x0 + c[13] * x1 + c[14] * x2 + c[15] * x3 + c[16] * tau_w + c[17] * tau_d
        self.alpha_dot = c[18] * x0 + c[19] * x1 + c[20] * x2 + c[21] * x3 + c[22] * tau_w + c[23] * tau_d
        self.t += dt

    def apply_tip_impulse(self, impulse_n_s: float) -> None:
        """An impact at the tip: alpha_dot += impulse l / (m_p l^2).

        Args:
            impulse_n_s: tangential impulse at the tip, N s.
        """
        if not math.isfinite(impulse_n_s):
            raise ValueError(f"impulse must be finite, got {impulse_n_s!r}")
        p = self.params
        self.alpha_dot += impulse_n_s * p.l / (p.m_p * p.l * p.l)

    @property
    def state(self) -> tuple[float, float, float, float]:
        """(theta, theta_dot, alpha, alpha_dot)."""
        return (self.theta, self.theta_dot, self.alpha, self.alpha_dot)

    def damped_pendulum_frequency(self) -> float:
        """Damped angular frequency of the flexible (sigma = 0) tip swing, rad/s."""
        p = self.params
        ip = p.m_p * p.l * p.l
        wn2 = p.m_p * p.g * p.l / ip
        zeta_w = p.c_p / (2.0 * ip)
        return math.sqrt(max(wn2 - zeta_w * zeta_w, 0.0))


# ------------------------------------------------------------------------ full model


def _vec(value: Any, name: str, sizes: tuple[int, ...] = (2, 3)) -> tuple[float, float, float]:
    """A finite 2- or 3-vector as a 3-tuple (z = 0 for 2-vectors); ValueError otherwise."""
    try:
        seq = [float(v) for v in value]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a vector of {sizes} numbers, got {value!r}") from exc
    if len(seq) not in sizes or not all(math.isfinite(v) for v in seq):
        raise ValueError(f"{name} must be {sizes} finite numbers, got {value!r}")
    if len(seq) == 2:
        seq.append(0.0)
    return seq[0], seq[1], seq[2]


def _split(dt: float) -> tuple[int, float]:
    """`dt` as (n, h): n equal sub-steps of h <= MAX_SUBSTEP_S; ValueError unless 0 < dt <= 1."""
    if not (0.0 < dt <= 1.0):
        raise ValueError(f"dt must be in (0, 1] s, got {dt!r}")
    if dt <= MAX_SUBSTEP_S * (1.0 + 1e-9):
        return 1, dt
    n = math.ceil(dt / MAX_SUBSTEP_S - 1e-9)
    return n, dt / n


class _Axis:
    """Constants of one tilt axis (coordinates q, theta, alpha), for one payload.

    q is the UAV's horizontal position along the direction the tip moves when alpha grows
    (roll axis: +y of the heading frame; pitch axis: -x), so both axes share the same signs:
    thrust pushes q by -T sin(theta); the tip sits at q + l sin(alpha).
    """

    __slots__ = ("j", "kc", "dc", "mt", "s", "ip", "w", "m2inv", "l", "p", "g", "cp", "kmax", "cmax",
                 "drag")

    def __init__(self, j: float, kc: float, dc: float, mt: float, s: float, ip: float, g: float,
                 l: float, cp: float, kmax: float, cmax: float, drag: float) -> None:  # noqa: E741
        self.j, self.kc, self.dc, self.mt, self.s, self.ip = j, kc, dc, mt, s, ip
        self.g, self.l, self.cp, self.kmax, self.cmax, self.drag = g, l, cp, kmax, cmax, drag
        self.w = mt * g  # hover thrust: the linear part of -T sin(theta)
        det = mt * ip - s * s
        self.m2inv = (ip / det, -s / det, -s / det, mt / det)  # inverse of [[mt, s], [s, ip]]
        self.p: dict[tuple[int, float], tuple[float, ...]] = {}

    def matrices(self, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """x' = A x + B Q, x = (q, th, al, q', th', al'), Q = generalised forces (q, th, al)."""
        ks, cs = sigma * self.kmax, sigma * self.cmax
        mass = np.array([[self.mt, 0.0, self.s], [0.0, self.j, 0.0], [self.s, 0.0, self.ip]])
        stiff = np.array([[0.0, self.w, 0.0],
                          [0.0, self.kc + ks, -ks],
                          [0.0, -ks, self.s * self.g + ks]])
        damp = np.array([[self.drag, 0.0, 0.0],
                         [0.0, self.dc + cs, -cs],
                         [0.0, -cs, self.cp + cs]])
        minv = np.linalg.inv(mass)
        a = np.zeros((6, 6))
        a[:3, 3:] = np.eye(3)
        a[3:, :3] = -minv @ stiff
        a[3:, 3:] = -minv @ damp
        b = np.zeros((6, 3))
        b[3:, :] = minv
        return a, b

    def coefficients(self, sigma_idx: int, h: float) -> tuple[float, ...]:
        """Flattened (Phi without its q column | Gamma), 6 rows x 8, for one sub-step."""
        key = (sigma_idx, h)
        c = self.p.get(key)
        if c is None:
            phi, gam = zoh_discretize(*self.matrices(sigma_idx / SIGMA_STEPS), h)
            c = tuple(float(v) for v in np.hstack([phi[:, 1:], gam]).ravel())
            if len(self.p) >= _CACHE_LIMIT:
                self.p.clear()
            self.p[key] = c
        return c


_AXES: dict[tuple[float, ...], _Axis] = {}


def _shared_axis(key: tuple[float, ...]) -> _Axis:
    """One `_Axis` (and its matrix cache) per set of constants, shared by every FullModel."""
    ax = _AXES.get(key)
    if ax is None:
        if len(_AXES) >= 64:
            _AXES.clear()
        ax = _AXES[key] = _Axis(*key)
    return ax


class FullModel:
    """The full two-axis simulator; see docs/architecture.md "Simulator contract".

    All public vectors are numpy arrays, world ENU / body FLU (docs/frames.md).
    """

    # Slots: the model has ~60 attributes, past CPython's 30-key limit for a shared-key instance
    # dict, whose attribute loads and stores are then dict lookups; slots are array accesses.
    __slots__ = ("t", "params", "rejected", "on_ground", "_reference", "_th", "_thd", "_al", "_ald",
                 "_qd", "_x", "_y", "_z", "_vz", "_az", "_yaw", "_yaw_rate", "_sigma", "_sigma_idx",
                 "_payload", "_com", "_com_torque", "_k", "_sp", "_yaw_sp", "_next_ctrl", "_last_ctrl",
                 "_u", "_vt", "_pt", "_at", "_dv", "_ckey", "_c", "_pk", "_gen", "_send", "_fan",
                 "_gust_n", "_fan_on", "_gust", "_gust_dir", "_ivx", "_ivy", "_ivz", "_iaz", "_thrust",
                 "_energy_j", "_alt_hold", "_axes", "_yaw_cache", "_control", "_armed", "_m_ctrl",
                 "_mlink", "_mt", "_s", "_ip", "_axis", "_w", "_ext", "_ext_c", "_ext_key", "__weakref__")

    def __init__(self, params: SimParams | None = None, payload_kg: float = 2.0,
                 start: str = "air") -> None:
        """Args:
        params: every constant (default `SimParams()`).
        payload_kg: mass at the tip, kg (0 allowed: the VSL's own mass remains).
        start: "air" (armed, hovering at `params.hover_z_m` in position control, link at
            rest) or "ground" (landed at the origin, disarmed).
        """
        if start not in ("air", "ground"):
            raise ValueError(f"start must be 'air' or 'ground', got {start!r}")
        self.params = p = params or SimParams()
        # True: step with `_substep` (the plain version of one sub-step) instead of the fast
        # `_fly`; tests compare the two
        self._reference = False
        self.t = 0.0
        # per-axis state: index 0 roll axis (alpha_x), 1 pitch axis (alpha_y)
        self._th = (0.0, 0.0)
        self._thd = (0.0, 0.0)
        self._al = (0.0, 0.0)
        self._ald = (0.0, 0.0)
        self._qd = (0.0, 0.0)  # q' of each axis (heading-frame velocity, see _Axis)
        self._x = self._y = 0.0
        self._z = p.hover_z_m if start == "air" else 0.0
        self._vz = 0.0
        self._az = 0.0
        self._yaw = self._yaw_rate = 0.0
        self._sigma = 0.0
        self._sigma_idx = 0
        self._payload = 0.0
        self._com = (0.0, 0.0)
        self._com_torque = (0.0, 0.0)
        self._k = self._constants()
        self._sp = (0.0, 0.0, self._z)
        self._yaw_sp = 0.0
        self._next_ctrl = 0.0
        self._last_ctrl: float | None = None
        self._u = (0.0, 0.0)
        self._vt = (0.0, 0.0)  # the shaped target's velocity, ENU m/s
        self._pt = (0.0, 0.0)  # and its position, ENU m
        self._at = (0.0, 0.0)  # and its acceleration, ENU m/s^2
        self._dv = D_RESET  # PSC_VELXY_D: the error's filtered derivative, the last error
        self._ckey: tuple[int, float, float] | None = None
        self._c: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())
        # the fast path's constants (None: reload them and the state; every setter clears it)
        self._pk: tuple[Any, ...] | None = None
        self._start_flyer()
        self._fan = (0.0, 0.0, 0.0)
        self._gust_n = 0.0
        self._fan_on = False
        self._gust: tuple[tuple[float, float, float], ...] = ()
        self._gust_dir = (1.0, 0.0, 0.0)
        self._ivx = self._ivy = self._ivz = self._iaz = 0.0  # velocity-loop integrators, m/s^2
        self._thrust = 0.0
        self._energy_j = 0.0
        self._alt_hold = self._z
        self._axes: dict[float, tuple[_Axis, _Axis]] = {}
        self._yaw_cache: dict[float, tuple[float, float, float, float]] = {}
        self.rejected = 0  # bad inputs refused (NaN sigma, ...)
        self._control = "position"
        # control "external": thrust (N, along the body's up axis) and body torques (FLU, N m)
        # set by `set_external` (a motor model driven by a real autopilot) replace the controller
        self._ext = (0.0, 0.0, 0.0, 0.0)
        self._ext_c: tuple[tuple[float, ...], tuple[float, ...]] = ((), ())
        self._ext_key: tuple[int, float, float] | None = None
        self.payload_kg = payload_kg
        self.on_ground = start == "ground"
        self._armed = start == "air"
        self._m_ctrl = self._mt  # the autopilot's mass estimate (hover throttle) at arming
        if not self.on_ground:
            self._thrust = self._mt * p.g

    # --------------------------------------------------------------- inputs

    @property
    def sigma(self) -> float:
        """Stiffness in [0, 1]; out-of-range values are clamped, NaN is refused (counted)."""
        return self._sigma

    @sigma.setter
    def sigma(self, value: float) -> None:
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = math.nan
        if math.isnan(v):
            self.rejected += 1
            return
        v = 0.0 if v < 0.0 else 1.0 if v > 1.0 else v
        self._sigma = v
        idx = int(round(v * SIGMA_STEPS))
        if idx != self._sigma_idx:
            self._sigma_idx = idx
            self._pk = None

    @property
    def payload_kg(self) -> float:
        """Mass at the tip, kg; settable any time (pick-up, release)."""
        return self._payload

    @payload_kg.setter
    def payload_kg(self, value: float) -> None:
        v = float(value)
        if not (0.0 <= v <= 20.0):
            raise ValueError(f"payload_kg must be in [0, 20], got {value!r}")
        self._payload = v
        self._pk = None
        pv = self.params.vsl
        self._mlink = v + pv.mass_kg
        self._mt = self.params.uav.mass_kg + self._mlink
        self._s = (v + pv.tip_gravity_equiv_kg) * pv.length_m
        self._ip = (v + pv.tip_inertia_equiv_kg) * pv.length_m ** 2
        axes = self._axes.get(v)
        if axes is None:
            p = self.params
            common = (self._mt, self._s, self._ip, p.g, pv.length_m, pv.c_p, pv.k_max, pv.c_max,
                      p.uav.drag_n_per_m_s)
            axes = (_shared_axis((p.uav.inertia_xx, p.attitude.k_c, p.attitude.d_c) + common),
                    _shared_axis((p.uav.inertia_yy, p.attitude.k_c_pitch, p.attitude.d_c_pitch) + common))
            self._axes[v] = axes
        self._axis = axes
        self._w = axes[0].w
        if hasattr(self, "_com"):
            self._update_com_torque()

    @property
    def payload_com_offset(self) -> np.ndarray:
        """(2,) m: horizontal shift of the payload's CoM in the heading frame (x fwd, y left)."""
        return np.array(self._com)

    @payload_com_offset.setter
    def payload_com_offset(self, value: VecLike) -> None:
        x, y, _ = _vec(value, "payload_com_offset", (2,))
        if abs(x) > 2.0 or abs(y) > 2.0:
            raise ValueError(f"payload_com_offset beyond 2 m: {value!r}")
        self._com = (x, y)
        self._update_com_torque()

    def _update_com_torque(self) -> None:
        # gravity on the shifted payload CoM: -m g (lever along q); q = y_h (roll), -x_h (pitch)
        mg = self._payload * self.params.g
        self._com_torque = (-mg * self._com[1], mg * self._com[0])
        self._pk = None

    @property
    def position_setpoint(self) -> np.ndarray:
        """ENU m (3,), the position hold target. Assign a new vector (the array is read-only)."""
        a = np.array(self._sp)
        a.flags.writeable = False
        return a

    @position_setpoint.setter
    def position_setpoint(self, value: VecLike) -> None:
        self._sp = _vec(value, "position_setpoint", (3,))
        self._pk = None

    @property
    def yaw_setpoint(self) -> float:
        """ENU rad, the heading hold target (wrapped to [-pi, pi))."""
        return self._yaw_sp

    @yaw_setpoint.setter
    def yaw_setpoint(self, value: float) -> None:
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"yaw_setpoint must be finite, got {value!r}")
        self._yaw_sp = wrap_pi(v)
        self._pk = None

    @property
    def control(self) -> str:
        """'position', 'land', 'attitude' or 'off' (see the simulator contract)."""
        return self._control

    @control.setter
    def control(self, mode: str) -> None:
        if mode not in CONTROL_MODES:
            raise ValueError(f"control must be one of {CONTROL_MODES}, got {mode!r}")
        if mode == "attitude" and self._control != "attitude":
            self._alt_hold = self._z  # ALT_HOLD keeps the altitude it was entered at
        self._control = mode
        self._pk = None

    @property
    def armed(self) -> bool:
        return self._armed

    @armed.setter
    def armed(self, value: bool) -> None:
        value = bool(value)
        if value and not self._armed:
            self._m_ctrl = self._mt  # hover throttle as learnt for the current mass
            self._ivx = self._ivy = self._ivz = self._iaz = 0.0
            self._vt = (0.0, 0.0)
            self._pt = (self._x, self._y)
            self._dv = D_RESET
            self._at = (0.0, 0.0)
        self._armed = value
        self._pk = None

    def apply_tip_impulse(self, impulse: VecLike) -> None:
        """An impact at the tip (ignored while landed).

        The impulse J acts on the generalised momenta of each axis (J on q, J l on alpha);
        with an infinitely heavy UAV this is the pendulum kick alpha_dot += J l / (m l^2).
        At sigma > 0 the coupling spring then carries it into the UAV's attitude.

        Args:
            impulse: N s, ENU (2,) or (3,).
        """
        jx, jy, jz = _vec(impulse, "impulse")
        if self.on_ground:
            return
        jh = world_to_heading(math.cos(self._yaw), math.sin(self._yaw), jx, jy)
        jq = (jh[1], -jh[0])  # roll axis: +y_h; pitch axis: -x_h
        l_ = self.params.vsl.length_m
        qd, ald = list(self._qd), list(self._ald)
        for i in (0, 1):
            m = self._axis[i].m2inv
            qd[i] += m[0] * jq[i] + m[1] * jq[i] * l_
            ald[i] += m[2] * jq[i] + m[3] * jq[i] * l_
        self._qd, self._ald = (qd[0], qd[1]), (ald[0], ald[1])
        self._vz += jz / self._mt
        self._pk = None  # the fast path holds the state: reload it

    def set_position_limits(self, accel_xy_max: float | None = None,
                            speed_xy_max: float | None = None) -> None:
        """GUIDED's horizontal limits, as WPNAV_ACCEL (m/s^2) and WPNAV_SPEED (m/s) set them."""
        import dataclasses

        pos = self.params.position
        if accel_xy_max is not None:
            pos = dataclasses.replace(pos, accel_xy_max=float(accel_xy_max))
        if speed_xy_max is not None:
            pos = dataclasses.replace(pos, speed_xy_max=float(speed_xy_max))
        self.params = dataclasses.replace(self.params, position=pos)
        self._k = self._constants()
        self._pk = None  # the fast path holds the constants: reload them

    def set_fan(self, force: VecLike, gust_n: float = 0.0, gust_hz: float = 0.5,
                seed: int = 0) -> None:
        """A fan blowing on the tip: a steady force plus a gust along its direction.

        The gust is three sinusoids (0.55, 1, 1.7 x gust_hz, random phases from `seed`) scaled
        so their sum peaks near `gust_n`: a repeatable stand-in for turbulence.

        Args:
            force: steady force at the tip, N, ENU (2,) or (3,).
            gust_n: gust amplitude, N (>= 0).
            gust_hz: main gust frequency, Hz (> 0).
            seed: phases of the gust.
        """
        fx, fy, fz = _vec(force, "force")
        if not (math.isfinite(gust_n) and gust_n >= 0.0 and math.isfinite(gust_hz) and gust_hz > 0.0):
            raise ValueError(f"gust_n must be >= 0 and gust_hz > 0, got {gust_n!r}, {gust_hz!r}")
        self._fan = (fx, fy, fz)
        self._gust_n = float(gust_n)
        self._fan_on = self._gust_n > 0.0 or self._fan != (0.0, 0.0, 0.0)
        rng = random.Random(seed)
        weights = (0.5, 1.0, 0.5)
        norm = sum(weights)
        self._gust = tuple((2.0 * math.pi * gust_hz * f, rng.uniform(0.0, 2.0 * math.pi), w / norm)
                           for f, w in zip((0.55, 1.0, 1.7), weights, strict=True))
        horiz = math.hypot(fx, fy)
        self._gust_dir = (fx / horiz, fy / horiz, 0.0) if horiz > 1e-9 else (1.0, 0.0, 0.0)
        self._pk = None

    def tip_force(self, t: float | None = None) -> np.ndarray:
        """The fan's force at the tip at time `t` (default now), N, ENU."""
        return np.array(self._fan_force(self.t if t is None else t))

    def _fan_force(self, t: float) -> tuple[float, float, float]:
        fx, fy, fz = self._fan
        if self._gust_n > 0.0:
            gust = self._gust_n * sum(w * math.sin(om * t + ph) for om, ph, w in self._gust)
            d = self._gust_dir
            fx, fy = fx + gust * d[0], fy + gust * d[1]
        return fx, fy, fz

    # --------------------------------------------------------------- stepping

    def step(self, dt: float) -> None:
        """Advance by `dt` seconds, in sub-steps of at most 10 ms (the controller's period).

        Args:
            dt: s, finite, 0 < dt <= 1 (stable and accurate at any size up to that).
        """
        if 0.0 < dt <= MAX_SUBSTEP_S and not self.on_ground and not self._reference \
                and self._control != "external":
            # the common case, one sub-step: straight into the fast path (`_fly`, inlined)
            try:
                self._send((1, dt))
            except BaseException:
                self._start_flyer()
                raise
            return
        m, h = _split(dt)
        self._advance(m, h)

    def step_many(self, n: int, dt: float) -> None:
        """Advance by `n` steps of `dt` with the inputs unchanged: the same trajectory as `n`
        calls of `step(dt)` (tested to 1e-9), without the per-call overhead (headless loops).

        Args:
            n: number of steps, >= 0.
            dt: s, as for `step`.
        """
        if isinstance(n, bool):
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        try:
            count = operator.index(n)
        except TypeError as exc:
            raise ValueError(f"n must be an integer >= 0, got {n!r}") from exc
        if count < 0:
            raise ValueError(f"n must be an integer >= 0, got {n!r}")
        m, h = _split(dt)
        self._advance(count * m, h)

    def _advance(self, n: int, h: float) -> None:
        """`n` sub-steps of `h` s (h <= MAX_SUBSTEP_S), landed or flying."""
        if self._control == "external":
            for _ in range(n):
                self._external_substep(h)
            self._pk = None
            return
        if self._reference:
            for _ in range(n):
                self._substep(h)
            self._pk = None
            return
        while n > 0:
            if self.on_ground:
                self._ground_step(h)
                n -= 1
            else:
                n = self._fly(n, h)

    def _start_flyer(self) -> None:
        gen = self._flyer()
        next(gen)
        self._gen, self._send = gen, gen.send
        self._pk = None

    def _fly(self, n: int, h: float) -> int:
        """Up to `n` airborne sub-steps of `h` (the fast path); how many are left after a touchdown."""
        try:
            return self._send((n, h))
        except BaseException:
            self._start_flyer()  # a generator that raised is finished: the next call needs a new one
            raise

    def __getstate__(self) -> dict[str, Any]:
        """For copy and pickle: every slot but the fast path's generator (rebuilt on restore)."""
        return {k: getattr(self, k) for k in self.__slots__
                if k not in ("_gen", "_send", "__weakref__") and hasattr(self, k)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for k, v in state.items():
            setattr(self, k, v)
        self._start_flyer()

    def _pack(self, h: float) -> tuple[Any, ...]:
        """Everything `_fly` holds constant for sub-steps of `h`, as one tuple (unpacked per call).

        `_flyer` reloads it (and the state) when `_pk` is None: every setter that changes an
        input or the state (and touchdown, take-off) clears it.
        """
        key = (self._sigma_idx, h, self._payload)
        if key != self._ckey:
            ax0, ax1 = self._axis
            self._c = (ax0.coefficients(self._sigma_idx, h), ax1.coefficients(self._sigma_idx, h))
            self._ckey = key
        mode = self._control if self._armed else "off"
        g = self.params.g
        spz = self._sp[2]
        if self._gust_n > 0.0:
            (om0, ph0, gw0), (om1, ph1, gw1), (om2, ph2, gw2) = self._gust
        else:
            om0 = ph0 = gw0 = om1 = ph1 = gw1 = om2 = ph2 = gw2 = 0.0
        pk = ((h,) + self._k + self._c[0] + self._c[1] + (
            mode == "position" or mode == "land",  # steer: horizontal position control
            mode != "off",  # vert: altitude and yaw hold
            mode == "land",
            self._sp[0], self._sp[1], spz if mode == "position" else self._alt_hold, self._yaw_sp,
            self._m_ctrl, self._mt, self._w, self._s * g, self._axis[0].kc, self._axis[1].kc,
            self._com_torque[0], self._com_torque[1],
            self.params.position.accel_xy_max, self.params.position.jerk_xy_max,
            self.params.position.velxy_d, 2.0 * math.pi * self.params.position.velxy_d_filt_hz)
            + (self._yaw_cache.get(h) or self._yaw_coefficients(h))
            + (self._fan_on, self._fan[0], self._fan[1], self._fan[2], self._gust_n,
               om0, ph0, gw0, om1, ph1, gw1, om2, ph2, gw2, self._gust_dir[0], self._gust_dir[1]))
        self._pk = pk
        return pk

    def _flyer(self) -> Generator[int, tuple[int, float], None]:
        """The fast path: sends of (n, h) run up to `n` airborne sub-steps of `h` and get back how
        many are left after a touchdown (0 otherwise).

        The same arithmetic as `_substep` (the plain, readable version of one sub-step: tests
        hold the two to 1e-9) with everything in the local variables of this generator, which
        persist between calls: the state, the constants and the 2 x 48 matrix coefficients are
        loaded once, not once per step, and reloaded only when an input or the state changed
        from outside (every setter, impulse, touchdown and take-off clears `_pk`). The inputs
        held between controller updates (its torques, the CoM offset's torque, the rotor power)
        are folded into per-row constants when the controller runs (100 Hz). The state is
        written back to the attributes after every send (the outputs read them).
        """
        sin, cos, atan2, hypot = math.sin, math.cos, math.atan2, math.hypot
        pi, tau = math.pi, 2.0 * math.pi
        n, h = yield 0
        while True:  # (re)load
            pk = self._pack(h)
            (h_, g, posxy_p, speed_max, velxy_i, imax, velxy_p, amax, land_speed, posz_p, dn_max, up_max, velz_i,
             accz_max, velz_p, tmax, accz_i, l_, drag, pow_k, avionics_w, a0, a1, a2, a3, a4, a5, a6, a7, a8, a9,
             a10, a11, a12, a13, a14, a15, a16, a17, a18, a19, a20, a21, a22, a23, a24, a25, a26, a27, a28, a29,
             a30, a31, a32, a33, a34, a35, a36, a37, a38, a39, a40, a41, a42, a43, a44, a45, a46, a47, b0, b1, b2,
             b3, b4, b5, b6, b7, b8, b9, b10, b11, b12, b13, b14, b15, b16, b17, b18, b19, b20, b21, b22, b23,
             b24, b25, b26, b27, b28, b29, b30, b31, b32, b33, b34, b35, b36, b37, b38, b39, b40, b41, b42, b43,
             b44, b45, b46, b47, steer, vert, land, spx, spy, zt, yaw_sp, m_ctrl, mt, w, s_g, kc0, kc1, com0,
             com1, accel_xy, jerk_xy, velxy_d, w_fltd, ye0, ye1, ye2, ye3, fan_on, fanx, fany, fanz, gust_n, om0, ph0, gw0, om1, ph1, gw1,
             om2, ph2, gw2, gdx, gdy) = pk
            # the state
            t = self.t
            x, y, z, vz, az = self._x, self._y, self._z, self._vz, self._az
            yaw, yaw_rate = self._yaw, self._yaw_rate
            th0, th1 = self._th
            thd0, thd1 = self._thd
            al0, al1 = self._al
            ald0, ald1 = self._ald
            qd0, qd1 = self._qd
            energy = self._energy_j
            next_ctrl, last_ctrl = self._next_ctrl, self._last_ctrl
            ptx, pty = self._pt
            vtx, vty = self._vt
            atx, aty = self._at
            dvx, dvy, ex0, ey0 = self._dv
            ivx, ivy, ivz, iaz = self._ivx, self._ivy, self._ivz, self._iaz
            thrust = self._thrust
            u_roll, u_pitch = self._u
            # what is held between controller updates
            ka0, ka1, ka2, ka3, ka4, ka5 = (
                a6 * u_roll + a7 * com0, a14 * u_roll + a15 * com0, a22 * u_roll + a23 * com0,
                a30 * u_roll + a31 * com0, a38 * u_roll + a39 * com0, a46 * u_roll + a47 * com0)
            kb0, kb1, kb2, kb3, kb4, kb5 = (
                b6 * u_pitch + b7 * com1, b14 * u_pitch + b15 * com1, b22 * u_pitch + b23 * com1,
                b30 * u_pitch + b31 * com1, b38 * u_pitch + b39 * com1, b46 * u_pitch + b47 * com1)
            pw = (thrust * math.sqrt(thrust) * pow_k + avionics_w) * h
            yaw_cs = yaw  # the yaw that cy, sy belong to
            cy, sy = (1.0, 0.0) if yaw == 0.0 else (cos(yaw), sin(yaw))
            while True:  # sends
                left = 0
                for i in range(n):
                    if yaw != yaw_cs:
                        cy, sy = (1.0, 0.0) if yaw == 0.0 else (cos(yaw), sin(yaw))
                        yaw_cs = yaw
                    c0c1 = cos(th0) * cos(th1)

                    # ---- the autopilot's position controller at CONTROL_HZ (see _substep)
                    if t >= next_ctrl:
                        hc = t - last_ctrl if last_ctrl is not None else CONTROL_PERIOD_S
                        hc = CONTROL_PERIOD_S if hc > 4.0 * CONTROL_PERIOD_S else hc
                        last_ctrl = t
                        next_ctrl = t + CONTROL_PERIOD_S - 1e-9
                        if steer:
                            ptx, pty, vtx, vty, atx, aty = shape_target(
                                spx, spy, ptx, pty, vtx, vty, atx, aty, speed_max, accel_xy, jerk_xy, hc)
                            evx = vtx + posxy_p * (ptx - x) + cy * qd1 + sy * qd0
                            evy = vty + posxy_p * (pty - y) + sy * qd1 - cy * qd0
                            ax = velxy_p * evx + ivx + atx
                            ay = velxy_p * evy + ivy + aty
                            if velxy_d > 0.0:
                                if ex0 == INF:  # the first error after a reset: no derivative yet
                                    ex0, ey0 = evx, evy
                                kd = w_fltd * hc
                                kd = 1.0 if kd > 1.0 else kd
                                dvx += ((evx - ex0) / hc - dvx) * kd
                                dvy += ((evy - ey0) / hc - dvy) * kd
                                ex0, ey0 = evx, evy
                                ax += velxy_d * dvx
                                ay += velxy_d * dvy
                            af, al_ = cy * ax + sy * ay, -sy * ax + cy * ay
                            amag = hypot(af, al_)
                            if amag > amax:
                                af, al_ = af * amax / amag, al_ * amax / amag
                            else:
                                ivx += velxy_i * evx * hc
                                ivy += velxy_i * evy * hc
                                ivx = -imax if ivx < -imax else imax if ivx > imax else ivx
                                ivy = -imax if ivy < -imax else imax if ivy > imax else ivy
                            u_roll = kc0 * atan2(-al_, g)
                            u_pitch = kc1 * atan2(af, g)
                        else:
                            u_roll = u_pitch = 0.0
                            ptx, pty = x, y
                            atx = aty = 0.0
                            dvx = dvy = 0.0
                            ex0 = ey0 = INF
                            vtx, vty = -cy * qd1 - sy * qd0, -sy * qd1 + cy * qd0
                        if vert:
                            if land:
                                vzt = -land_speed
                            else:
                                vzt = posz_p * (zt - z)
                                vzt = -dn_max if vzt < -dn_max else up_max if vzt > up_max else vzt
                            ez = vzt - vz
                            ivz = ivz + velz_i * ez * hc
                            ivz = -accz_max if ivz < -accz_max else accz_max if ivz > accz_max else ivz
                            azc = velz_p * ez + ivz
                            azc = -accz_max if azc < -accz_max else accz_max if azc > accz_max else azc
                            iaz = iaz + accz_i * (azc - az) * hc
                            iaz = -g if iaz < -g else g if iaz > g else iaz
                            thrust = m_ctrl * (g + azc + iaz) / (c0c1 if c0c1 > 0.5 else 0.5)
                            thrust = 0.0 if thrust < 0.0 else tmax if thrust > tmax else thrust
                        else:
                            thrust = 0.0
                        # held over the sub-steps to the next update: folded into per-row constants
                        ka0, ka1, ka2, ka3, ka4, ka5 = (
                            a6 * u_roll + a7 * com0, a14 * u_roll + a15 * com0, a22 * u_roll + a23 * com0,
                            a30 * u_roll + a31 * com0, a38 * u_roll + a39 * com0, a46 * u_roll + a47 * com0)
                        kb0, kb1, kb2, kb3, kb4, kb5 = (
                            b6 * u_pitch + b7 * com1, b14 * u_pitch + b15 * com1, b22 * u_pitch + b23 * com1,
                            b30 * u_pitch + b31 * com1, b38 * u_pitch + b39 * com1, b46 * u_pitch + b47 * com1)
                        pw = (thrust * math.sqrt(thrust) * pow_k + avionics_w) * h

                    # ---- generalised forces held over the sub-step (the CoM torque is in the k's)
                    fq0 = w * th0 - thrust * sin(th0)
                    fq1 = w * th1 - thrust * sin(th1)
                    fa0 = s_g * (al0 - sin(al0))
                    fa1 = s_g * (al1 - sin(al1))
                    if fan_on:
                        if gust_n > 0.0:
                            gust = gust_n * (gw0 * sin(om0 * t + ph0) + gw1 * sin(om1 * t + ph1)
                                             + gw2 * sin(om2 * t + ph2))
                            fx, fy = fanx + gust * gdx, fany + gust * gdy
                        else:
                            fx, fy = fanx, fany
                        fz = fanz
                        fh_x, fh_y = cy * fx + sy * fy, -sy * fx + cy * fy
                        fq0 += fh_y
                        fq1 -= fh_x
                        fa0 += fh_y * l_
                        fa1 -= fh_x * l_
                    else:
                        fz = 0.0
                    # the exact sub-step of both axes, unrolled
                    v = qd0
                    dq0 = (a0 * th0 + a1 * al0 + a2 * v + a3 * thd0
                           + a4 * ald0 + a5 * fq0 + a7 * fa0 + ka0)
                    n_th = (a8 * th0 + a9 * al0 + a10 * v + a11 * thd0
                            + a12 * ald0 + a13 * fq0 + a15 * fa0 + ka1)
                    n_al = (a16 * th0 + a17 * al0 + a18 * v + a19 * thd0
                            + a20 * ald0 + a21 * fq0 + a23 * fa0 + ka2)
                    qd0 = (a24 * th0 + a25 * al0 + a26 * v + a27 * thd0
                           + a28 * ald0 + a29 * fq0 + a31 * fa0 + ka3)
                    n_thd = (a32 * th0 + a33 * al0 + a34 * v + a35 * thd0
                             + a36 * ald0 + a37 * fq0 + a39 * fa0 + ka4)
                    ald0 = (a40 * th0 + a41 * al0 + a42 * v + a43 * thd0
                            + a44 * ald0 + a45 * fq0 + a47 * fa0 + ka5)
                    th0, al0, thd0 = n_th, n_al, n_thd
                    v = qd1
                    dq1 = (b0 * th1 + b1 * al1 + b2 * v + b3 * thd1
                           + b4 * ald1 + b5 * fq1 + b7 * fa1 + kb0)
                    n_th = (b8 * th1 + b9 * al1 + b10 * v + b11 * thd1
                            + b12 * ald1 + b13 * fq1 + b15 * fa1 + kb1)
                    n_al = (b16 * th1 + b17 * al1 + b18 * v + b19 * thd1
                            + b20 * ald1 + b21 * fq1 + b23 * fa1 + kb2)
                    qd1 = (b24 * th1 + b25 * al1 + b26 * v + b27 * thd1
                           + b28 * ald1 + b29 * fq1 + b31 * fa1 + kb3)
                    n_thd = (b32 * th1 + b33 * al1 + b34 * v + b35 * thd1
                             + b36 * ald1 + b37 * fq1 + b39 * fa1 + kb4)
                    ald1 = (b40 * th1 + b41 * al1 + b42 * v + b43 * thd1
                            + b44 * ald1 + b45 * fq1 + b47 * fa1 + kb5)
                    th1, al1, thd1 = n_th, n_al, n_thd
                    x += -cy * dq1 - sy * dq0
                    y += -sy * dq1 + cy * dq0

                    # ---- vertical translation
                    az = (thrust * c0c1 - mt * g + fz - drag * vz) / mt
                    z += vz * h + 0.5 * az * h * h
                    vz = vz + az * h

                    # ---- yaw hold (see _substep)
                    if vert:
                        e0 = yaw_sp - yaw
                        if e0 != 0.0 or yaw_rate != 0.0:
                            e0 = (e0 + pi) % tau - pi
                            ed0 = -yaw_rate
                            e1 = ye0 * e0 + ye1 * ed0
                            dyaw = e0 - e1
                            yaw = (yaw + dyaw + pi) % tau - pi
                            yaw_rate = -(ye2 * e0 + ye3 * ed0)
                            if abs(yaw_rate) < 1e-12 and abs(e1) < 1e-12:
                                yaw, yaw_rate = yaw_sp, 0.0
                            cd, sd = cos(dyaw), sin(dyaw)
                            qd0, qd1 = -sd * (-qd1) + cd * qd0, -(cd * (-qd1) + sd * qd0)
                            al0, al1 = cd * al0 + sd * al1, -sd * al0 + cd * al1
                            ald0, ald1 = cd * ald0 + sd * ald1, -sd * ald0 + cd * ald1

                    energy += pw
                    t += h
                    if z <= 0.0 and vz <= 0.0:
                        left = n - i - 1
                        break

                self.t = t
                self._x, self._y, self._z, self._vz, self._az = x, y, z, vz, az
                self._yaw, self._yaw_rate = yaw, yaw_rate
                self._th = (th0, th1)
                self._thd = (thd0, thd1)
                self._al = (al0, al1)
                self._ald = (ald0, ald1)
                self._qd = (qd0, qd1)
                self._energy_j = energy
                self._next_ctrl, self._last_ctrl = next_ctrl, last_ctrl
                self._pt, self._vt, self._at = (ptx, pty), (vtx, vty), (atx, aty)
                self._dv = (dvx, dvy, ex0, ey0)
                self._ivx, self._ivy, self._ivz, self._iaz = ivx, ivy, ivz, iaz
                self._thrust = thrust
                self._u = (u_roll, u_pitch)
                if z <= 0.0 and vz <= 0.0:
                    self._touchdown()
                n, h = yield left
                if self._pk is not pk or h != h_ or self.t != t:
                    break  # changed from outside: reload

    def _yaw_coefficients(self, h: float) -> tuple[float, float, float, float]:
        c = self._yaw_cache.get(h)
        if c is None:
            bw, kp = self.params.attitude.yaw_rate_bandwidth, self.params.attitude.ang_yaw_p
            # error e = yaw_sp - yaw: e'' = -bw kp e - bw e'
            phi = expm(np.array([[0.0, 1.0], [-bw * kp, -bw]]) * h)
            c = (float(phi[0, 0]), float(phi[0, 1]), float(phi[1, 0]), float(phi[1, 1]))
            self._yaw_cache[h] = c
        return c

    def _constants(self) -> tuple[float, ...]:
        """The per-step constants as one flat tuple (attribute chains cost more than the math)."""
        p = self.params
        pp, bp = p.position, p.battery
        area = 4.0 * math.pi * p.uav.rotor_radius_m ** 2
        return (p.g, pp.posxy_p, pp.speed_xy_max, pp.velxy_i, pp.velxy_imax, pp.velxy_p,
                p.g * math.tan(pp.angle_max), pp.land_speed, pp.posz_p, pp.speed_dn_max,
                pp.speed_up_max, pp.velz_i, pp.accz_max, pp.velz_p, 4.0 * p.uav.motor_max_thrust_n,
                pp.accz_i,
                p.vsl.length_m, p.uav.drag_n_per_m_s,
                1.0 / (math.sqrt(2.0 * bp.air_density * area) * bp.efficiency), bp.avionics_w)

    def _substep(self, h: float) -> None:
        """One sub-step, written plainly: the reference `_fly` (the fast path) is tested against."""
        if self.on_ground:
            self._ground_step(h)
            return
        (g, posxy_p, speed_max, velxy_i, imax, velxy_p, amax, land_speed, posz_p, dn_max, up_max,
         velz_i, accz_max, velz_p, tmax, accz_i, l_, drag, pow_k, avionics_w) = self._k
        yaw = self._yaw
        if yaw == 0.0:
            cy, sy = 1.0, 0.0
        else:
            cy, sy = math.cos(yaw), math.sin(yaw)
        qd0, qd1 = self._qd
        th0, th1 = self._th
        c0c1 = math.cos(th0) * math.cos(th1)
        mode = self._control if self._armed else "off"

        # ---- the autopilot's position controller, at CONTROL_HZ, outputs held in between
        if self.t >= self._next_ctrl:
            hc = self.t - self._last_ctrl if self._last_ctrl is not None else CONTROL_PERIOD_S
            hc = CONTROL_PERIOD_S if hc > 4.0 * CONTROL_PERIOD_S else hc
            self._last_ctrl = self.t
            self._next_ctrl = self.t + CONTROL_PERIOD_S - 1e-9
            spx, spy, spz = self._sp
            # horizontal (ArduPilot PSC: pos P -> vel PI -> lean angle)
            if mode == "position" or mode == "land":
                # world velocity from the heading frame: v_h = (-q'_pitch, q'_roll)
                # the kinematic target ArduPilot shapes from the setpoint (jerk- and
                # acceleration-limited, `shape_target`); its acceleration is fed forward
                ptx, pty = self._pt
                vtx, vty = self._vt
                atx, aty = self._at
                pos = self.params.position
                ptx, pty, vtx, vty, atx, aty = shape_target(spx, spy, ptx, pty, vtx, vty, atx, aty, speed_max,
                                                            pos.accel_xy_max, pos.jerk_xy_max, hc)
                self._pt, self._vt, self._at = (ptx, pty), (vtx, vty), (atx, aty)
                # PSC: velocity = target velocity + P x position error; accel = target accel +
                # P x velocity error + I (the target's acceleration is a feedforward)
                evx = vtx + posxy_p * (ptx - self._x) + cy * qd1 + sy * qd0
                evy = vty + posxy_p * (pty - self._y) + sy * qd1 - cy * qd0
                ivx, ivy = self._ivx, self._ivy
                ax = velxy_p * evx + ivx + atx
                ay = velxy_p * evy + ivy + aty
                if pos.velxy_d > 0.0:  # PSC_VELXY_D on the error's derivative, low-passed (FLTD)
                    dvx, dvy, ex0, ey0 = self._dv
                    if ex0 == INF:  # the first error after a reset: no derivative yet
                        ex0, ey0 = evx, evy
                    k = min(1.0, 2.0 * math.pi * pos.velxy_d_filt_hz * hc)  # as _flyer's kd
                    dvx += ((evx - ex0) / hc - dvx) * k
                    dvy += ((evy - ey0) / hc - dvy) * k
                    self._dv = (dvx, dvy, evx, evy)
                    ax += pos.velxy_d * dvx
                    ay += pos.velxy_d * dvy
                af, al_ = world_to_heading(cy, sy, ax, ay)
                amag = math.hypot(af, al_)
                if amag > amax:
                    af, al_ = af * amax / amag, al_ * amax / amag
                else:
                    # the integrator only runs while the lean angle is not limited (ArduPilot
                    # freezes it on a limit too): a wound-up I destabilises the loop
                    ivx += velxy_i * evx * hc
                    ivy += velxy_i * evy * hc
                    self._ivx = -imax if ivx < -imax else imax if ivx > imax else ivx
                    self._ivy = -imax if ivy < -imax else imax if ivy > imax else ivy
                u_roll = self._axis[0].kc * math.atan2(-al_, g)
                u_pitch = self._axis[1].kc * math.atan2(af, g)
            else:
                u_roll = u_pitch = 0.0
                # bumpless switch back: the target starts where the vehicle is
                self._pt = (self._x, self._y)
                self._dv = D_RESET
                self._at = (0.0, 0.0)
                self._vt = (-cy * qd1 - sy * qd0, -sy * qd1 + cy * qd0)
            # vertical: pos P -> vel PI -> accel I -> thrust
            if mode == "off":
                thrust = 0.0
            else:
                if mode == "land":
                    vzt = -land_speed
                else:
                    zt = spz if mode == "position" else self._alt_hold
                    vzt = posz_p * (zt - self._z)
                    vzt = -dn_max if vzt < -dn_max else up_max if vzt > up_max else vzt
                ez = vzt - self._vz
                ivz = self._ivz + velz_i * ez * hc
                ivz = -accz_max if ivz < -accz_max else accz_max if ivz > accz_max else ivz
                self._ivz = ivz
                azc = velz_p * ez + ivz
                azc = -accz_max if azc < -accz_max else accz_max if azc > accz_max else azc
                iaz = self._iaz + accz_i * (azc - self._az) * hc
                iaz = -g if iaz < -g else g if iaz > g else iaz
                self._iaz = iaz
                thrust = self._m_ctrl * (g + azc + iaz) / (c0c1 if c0c1 > 0.5 else 0.5)
                thrust = 0.0 if thrust < 0.0 else tmax if thrust > tmax else thrust
            self._thrust = thrust
            self._u = (u_roll, u_pitch)
        else:
            thrust = self._thrust
            u_roll, u_pitch = self._u

        # ---- generalised forces held over the sub-step: the tip force (on q and, times l, on
        # alpha), the nonlinear rests of thrust and gravity, the CoM offset's gravity torque
        al0, al1 = self._al
        w = self._w
        fq0 = w * th0 - thrust * math.sin(th0)
        fq1 = w * th1 - thrust * math.sin(th1)
        s_g = self._s * g
        fa0 = s_g * (al0 - math.sin(al0)) + self._com_torque[0]
        fa1 = s_g * (al1 - math.sin(al1)) + self._com_torque[1]
        fz = 0.0
        if self._fan_on:
            fx, fy, fz = self._fan_force(self.t)
            fh_x, fh_y = cy * fx + sy * fy, -sy * fx + cy * fy
            fq0 += fh_y
            fq1 -= fh_x
            fa0 += fh_y * l_
            fa1 -= fh_x * l_
        key = (self._sigma_idx, h, self._payload)
        if key != self._ckey:
            ax0, ax1 = self._axis
            self._c = (ax0.coefficients(self._sigma_idx, h), ax1.coefficients(self._sigma_idx, h))
            self._ckey = key
        c, d = self._c
        thd0, thd1 = self._thd
        ald0, ald1 = self._ald
        # the exact sub-step of both axes (Phi without its q column | Gamma), unrolled
        v = qd0
        dq0 = (c[0] * th0 + c[1] * al0 + c[2] * v + c[3] * thd0 + c[4] * ald0
               + c[5] * fq0 + c[6] * u_roll + c[7] * fa0)
        n_th = (c[8] * th0 + c[9] * al0 + c[10] * v + c[11] * thd0 + c[12] * ald0
                + c[13] * fq0 + c[14] * u_roll + c[15] * fa0)
        n_al = (c[16] * th0 + c[17] * al0 + c[18] * v + c[19] * thd0 + c[20] * ald0
                + c[21] * fq0 + c[22] * u_roll + c[23] * fa0)
        qd0 = (c[24] * th0 + c[25] * al0 + c[26] * v + c[27] * thd0 + c[28] * ald0
               + c[29] * fq0 + c[30] * u_roll + c[31] * fa0)
        n_thd = (c[32] * th0 + c[33] * al0 + c[34] * v + c[35] * thd0 + c[36] * ald0
                 + c[37] * fq0 + c[38] * u_roll + c[39] * fa0)
        ald0 = (c[40] * th0 + c[41] * al0 + c[42] * v + c[43] * thd0 + c[44] * ald0
                + c[45] * fq0 + c[46] * u_roll + c[47] * fa0)
        th0, al0, thd0 = n_th, n_al, n_thd
        v = qd1
        dq1 = (d[0] * th1 + d[1] * al1 + d[2] * v + d[3] * thd1 + d[4] * ald1
               + d[5] * fq1 + d[6] * u_pitch + d[7] * fa1)
        n_th = (d[8] * th1 + d[9] * al1 + d[10] * v + d[11] * thd1 + d[12] * ald1
                + d[13] * fq1 + d[14] * u_pitch + d[15] * fa1)
        n_al = (d[16] * th1 + d[17] * al1 + d[18] * v + d[19] * thd1 + d[20] * ald1
                + d[21] * fq1 + d[22] * u_pitch + d[23] * fa1)
        qd1 = (d[24] * th1 + d[25] * al1 + d[26] * v + d[27] * thd1 + d[28] * ald1
               + d[29] * fq1 + d[30] * u_pitch + d[31] * fa1)
        n_thd = (d[32] * th1 + d[33] * al1 + d[34] * v + d[35] * thd1 + d[36] * ald1
                 + d[37] * fq1 + d[38] * u_pitch + d[39] * fa1)
        ald1 = (d[40] * th1 + d[41] * al1 + d[42] * v + d[43] * thd1 + d[44] * ald1
                + d[45] * fq1 + d[46] * u_pitch + d[47] * fa1)
        th1, al1, thd1 = n_th, n_al, n_thd
        # heading-frame displacement (x_h, y_h) = (-dq_pitch, dq_roll) -> world
        dx, dy = heading_to_world(cy, sy, -dq1, dq0)
        self._x += dx
        self._y += dy

        # ---- vertical translation (whole vehicle + link as one mass)
        mt = self._mt
        vz = self._vz
        az = (thrust * c0c1 - mt * g + fz - drag * vz) / mt
        self._z += vz * h + 0.5 * az * h * h
        self._vz = vz + az * h
        self._az = az

        # ---- yaw hold (exact 2nd-order error dynamics). The link yaws with the frame: the
        # heading-frame velocity and tip deflection are re-expressed in the new heading.
        if mode != "off":
            e0 = self._yaw_sp - yaw
            if e0 != 0.0 or self._yaw_rate != 0.0:
                cyw = self._yaw_cache.get(h) or self._yaw_coefficients(h)
                e0 = wrap_pi(e0)
                ed0 = -self._yaw_rate
                e1 = cyw[0] * e0 + cyw[1] * ed0
                dyaw = e0 - e1
                self._yaw = wrap_pi(yaw + dyaw)
                self._yaw_rate = -(cyw[2] * e0 + cyw[3] * ed0)
                if abs(self._yaw_rate) < 1e-12 and abs(e1) < 1e-12:
                    self._yaw, self._yaw_rate = self._yaw_sp, 0.0  # settled: skip next time
                cd, sd = math.cos(dyaw), math.sin(dyaw)
                # a world-fixed vector's heading components rotate by -dyaw; q' = (v_yh, -v_xh)
                qd0, qd1 = -sd * (-qd1) + cd * qd0, -(cd * (-qd1) + sd * qd0)
                # tip displacement (x_h, y_h) ~ (-alpha_y, alpha_x)
                al0, al1 = cd * al0 + sd * al1, -sd * al0 + cd * al1
                ald0, ald1 = cd * ald0 + sd * ald1, -sd * ald0 + cd * ald1
        self._th = (th0, th1)
        self._thd = (thd0, thd1)
        self._al = (al0, al1)
        self._ald = (ald0, ald1)
        self._qd = (qd0, qd1)

        # ---- battery: momentum-theory power of the rotors + avionics
        self._energy_j += (thrust * math.sqrt(thrust) * pow_k + avionics_w) * h
        self.t += h

        # ---- touchdown
        if self._z <= 0.0 and self._vz <= 0.0:
            self._touchdown()

    # --------------------------------------------------------------- external control

    def set_external(self, thrust_n: float, torque_flu: VecLike) -> None:
        """Forces for control "external": total rotor thrust along the body's up axis, N, and
        the body torques (roll, pitch, yaw) FLU, N m, held until the next call.

        With it the autopilot's virtual spring (K_c, D_c) leaves the model: the attitude is
        whatever these torques make of it (a real autopilot closing its loops through
        `sim.motors`). Non-finite values are refused (counted in `rejected`).
        """
        try:
            tx, ty, tz = _vec(torque_flu, "torque_flu", (3,))
            t = float(thrust_n)
        except (TypeError, ValueError):
            t = math.nan
        if not math.isfinite(t):
            self.rejected += 1
            return
        self._ext = (max(t, 0.0), tx, ty, tz)

    def _external_coefficients(self, h: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Both axes' sub-step coefficients without the autopilot's spring (K_c = D_c = 0)."""
        key = (self._sigma_idx, h, self._payload)
        if key != self._ext_key:
            p, pv = self.params, self.params.vsl
            common = (self._mt, self._s, self._ip, p.g, pv.length_m, pv.c_p, pv.k_max, pv.c_max,
                      p.uav.drag_n_per_m_s)
            ax0 = _shared_axis((p.uav.inertia_xx, 0.0, 0.0) + common)
            ax1 = _shared_axis((p.uav.inertia_yy, 0.0, 0.0) + common)
            self._ext_c = (ax0.coefficients(self._sigma_idx, h), ax1.coefficients(self._sigma_idx, h))
            self._ext_key = key
        return self._ext_c

    def _external_substep(self, h: float) -> None:
        """One sub-step under control "external": `_substep`'s physics with the thrust and
        torques of `set_external` in place of the controller's (the same linear axes, without
        K_c and D_c), yaw driven by its torque through the yaw inertia."""
        if self.on_ground:
            self._ground_step(h)
            return
        (g, _, _, _, _, _, _, _, _, _, _, _, _, _, tmax, _, l_, drag, pow_k, avionics_w) = self._k
        thrust, u_roll, u_pitch, u_yaw = self._ext
        thrust = min(thrust, tmax * 1.5)
        self._thrust = thrust
        yaw = self._yaw
        cy, sy = math.cos(yaw), math.sin(yaw)
        qd0, qd1 = self._qd
        th0, th1 = self._th
        c0c1 = math.cos(th0) * math.cos(th1)
        al0, al1 = self._al
        w = self._w
        fq0 = w * th0 - thrust * math.sin(th0)
        fq1 = w * th1 - thrust * math.sin(th1)
        s_g = self._s * g
        fa0 = s_g * (al0 - math.sin(al0)) + self._com_torque[0]
        fa1 = s_g * (al1 - math.sin(al1)) + self._com_torque[1]
        fz = 0.0
        if self._fan_on:
            fx, fy, fz = self._fan_force(self.t)
            fh_x, fh_y = cy * fx + sy * fy, -sy * fx + cy * fy
            fq0 += fh_y
            fq1 -= fh_x
            fa0 += fh_y * l_
            fa1 -= fh_x * l_
        c, d = self._external_coefficients(h)
        thd0, thd1 = self._thd
        ald0, ald1 = self._ald
        state = []
        for k, (th, al, v, thd, ald, fq, u, fa) in zip((c, d), (
                (th0, al0, qd0, thd0, ald0, fq0, u_roll, fa0),
                (th1, al1, qd1, thd1, ald1, fq1, u_pitch, fa1)), strict=True):
            xs = (th, al, v, thd, ald, fq, u, fa)
            state.append([sum(k[8 * r + j] * xs[j] for j in range(8)) for r in range(6)])
        (dq0, th0, al0, qd0, thd0, ald0), (dq1, th1, al1, qd1, thd1, ald1) = state
        self._x += -cy * dq1 - sy * dq0
        self._y += -sy * dq1 + cy * dq0
        mt = self._mt
        vz = self._vz
        az = (thrust * c0c1 - mt * g + fz - drag * vz) / mt
        self._z += vz * h + 0.5 * az * h * h
        self._vz = vz + az * h
        self._az = az
        # yaw: I_zz r' = tau_z (the heading-frame quantities are re-expressed, as in `_substep`)
        r = self._yaw_rate + u_yaw / self.params.uav.inertia_zz * h
        dyaw = r * h
        self._yaw_rate = r
        if dyaw != 0.0:
            self._yaw = wrap_pi(yaw + dyaw)
            cd, sd = math.cos(dyaw), math.sin(dyaw)
            qd0, qd1 = -sd * (-qd1) + cd * qd0, -(cd * (-qd1) + sd * qd0)
            al0, al1 = cd * al0 + sd * al1, -sd * al0 + cd * al1
            ald0, ald1 = cd * ald0 + sd * ald1, -sd * ald0 + cd * ald1
        self._th = (th0, th1)
        self._thd = (thd0, thd1)
        self._al = (al0, al1)
        self._ald = (ald0, ald1)
        self._qd = (qd0, qd1)
        self._energy_j += (thrust * math.sqrt(thrust) * pow_k + avionics_w) * h
        self.t += h
        if self._z <= 0.0 and self._vz <= 0.0:
            self._touchdown()

    def _touchdown(self) -> None:
        self._pk = None
        self._z = 0.0
        self._vz = self._az = 0.0
        self.on_ground = True
        self._th = (0.0, 0.0)
        self._thd = (0.0, 0.0)
        self._al = (0.0, 0.0)
        self._ald = (0.0, 0.0)
        self._qd = (0.0, 0.0)
        self._yaw_rate = 0.0
        self._ivx = self._ivy = self._ivz = self._iaz = 0.0
        self._vt = (0.0, 0.0)
        self._pt = (self._x, self._y)
        self._dv = D_RESET
        self._at = (0.0, 0.0)
        if self._control == "land":
            self._armed = False  # ArduPilot disarms on landing detection in LAND

    def _ground_step(self, h: float) -> None:
        """Landed: nothing moves until the armed autopilot asks for more than the weight."""
        self._pk = None  # the thrust changes here
        p = self.params
        thrust = 0.0
        if self._control == "external":
            thrust = self._ext[0]
        elif self._armed and self._control in ("position", "attitude"):
            zt = self._sp[2] if self._control == "position" else self._alt_hold
            if zt > self._z + 0.05:
                vzt = min(p.position.posz_p * (zt - self._z), p.position.speed_up_max)
                azc = min(p.position.velz_p * vzt, p.position.accz_max)
                thrust = self._m_ctrl * (p.g + azc)
            else:
                thrust = 0.3 * self._mt * p.g  # spinning at idle on the ground
        self._thrust = thrust
        bp = p.battery
        power = 0.0
        if thrust > 0.0:
            area = 4.0 * math.pi * p.uav.rotor_radius_m ** 2
            power = thrust * math.sqrt(thrust / (2.0 * bp.air_density * area)) / bp.efficiency
        self._energy_j += (power + bp.avionics_w) * h
        self.t += h
        if thrust > self._mt * p.g:
            self.on_ground = False
            self._az = (thrust - self._mt * p.g) / self._mt
            self._vz = self._az * h
            self._z += 0.5 * self._az * h * h

    # --------------------------------------------------------------- outputs

    @property
    def position(self) -> np.ndarray:
        """UAV CoM, ENU m."""
        return np.array([self._x, self._y, self._z])

    @property
    def velocity(self) -> np.ndarray:
        """UAV CoM velocity, ENU m/s."""
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        vxh, vyh = -self._qd[1], self._qd[0]
        return np.array([c * vxh - s * vyh, s * vxh + c * vyh, self._vz])

    @property
    def attitude(self) -> np.ndarray:
        """(roll, pitch, yaw), FLU rad: roll right-side-down +, pitch nose-down +, yaw CCW from east."""
        return np.array([self._th[0], self._th[1], self._yaw])

    @property
    def rates(self) -> np.ndarray:
        """Body rates (p, q, r), FLU rad/s, from the Euler-angle rates."""
        phi, th = self._th
        dphi, dth = self._thd
        dpsi = self._yaw_rate
        return np.array([
            dphi - dpsi * math.sin(th),
            dth * math.cos(phi) + dpsi * math.sin(phi) * math.cos(th),
            -dth * math.sin(phi) + dpsi * math.cos(phi) * math.cos(th),
        ])

    @property
    def alpha(self) -> np.ndarray:
        """[alpha_x, alpha_y] rad: the link's angle from the vertical (docs/frames.md)."""
        return np.array(self._al)

    @property
    def alpha_dot(self) -> np.ndarray:
        return np.array(self._ald)

    @property
    def thrust_n(self) -> float:
        """Total rotor thrust commanded in the last sub-step, N."""
        return self._thrust

    @property
    def mass_kg(self) -> float:
        """UAV + VSL + payload, kg."""
        return self._mt

    def _link_dir_heading(self) -> tuple[float, float, float]:
        ux, uy = -math.tan(self._al[1]), math.tan(self._al[0])
        n = math.sqrt(ux * ux + uy * uy + 1.0)
        return ux / n, uy / n, -1.0 / n

    def tip_position(self) -> np.ndarray:
        """The VSL tip (payload attachment), ENU m; a tip that would be below the floor lies on it."""
        dx, dy, dz = self._link_dir_heading()
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        pv = self.params.vsl
        l_ = pv.length_m
        z = self._z + pv.attach_offset_z_m + l_ * dz
        return np.array([self._x + l_ * (c * dx - s * dy), self._y + l_ * (s * dx + c * dy), max(z, 0.0)])

    def tip_velocity(self) -> np.ndarray:
        """Velocity of the tip, ENU m/s."""
        if self.on_ground:
            return np.zeros(3)
        ax, ay = self._al
        ux, uy = -math.tan(ay), math.tan(ax)
        dux, duy = -self._ald[1] / math.cos(ay) ** 2, self._ald[0] / math.cos(ax) ** 2
        n2 = ux * ux + uy * uy + 1.0
        n = math.sqrt(n2)
        dot = ux * dux + uy * duy
        l_ = self.params.vsl.length_m
        dh = [l_ * (dux / n - ux * dot / (n2 * n)), l_ * (duy / n - uy * dot / (n2 * n)),
              l_ * (dot / (n2 * n))]
        c, s = math.cos(self._yaw), math.sin(self._yaw)
        r = self._yaw_rate
        px, py = l_ * ux / n, l_ * uy / n  # heading-frame horizontal offset, for yaw rate x r
        vx = c * (dh[0] - r * py) - s * (dh[1] + r * px)
        vy = s * (dh[0] - r * py) + c * (dh[1] + r * px)
        return self.velocity + np.array([vx, vy, dh[2]])

    def uav_quaternion(self) -> np.ndarray:
        """(w, x, y, z) of the UAV body (FLU) in the world (ENU)."""
        return np.array(quat_from_euler(self._th[0], self._th[1], self._yaw))

    def tip_quaternion(self) -> np.ndarray:
        """(w, x, y, z) of the link frame: its -z axis along the link (attachment -> tip)."""
        dx, dy, dz = self._link_dir_heading()
        return np.array(quat_from_euler(math.asin(max(-1.0, min(1.0, dy))), math.atan2(-dx, -dz), self._yaw))

    def link_tension_n(self) -> float:
        """Axial force the link pulls the frame with (what the load cell reads), N.

        The link and payload weight under the vehicle's vertical acceleration, projected on
        the link, plus the centripetal pull of the swing; 0 when landed (payload resting).
        """
        if self.on_ground:
            return 0.0
        ax, ay = self._al
        cos_a = 1.0 / math.sqrt(1.0 + math.tan(ax) ** 2 + math.tan(ay) ** 2)
        swing = self._s * (self._ald[0] ** 2 + self._ald[1] ** 2)
        return max(self._mlink * (self.params.g + self._az) * cos_a + swing, 0.0)

    def battery_fraction(self) -> float:
        """Remaining charge, 0..1."""
        return max(0.0, 1.0 - self._energy_j / (self.params.battery.capacity_wh * 3600.0))

    def snapshot(self) -> dict[str, float]:
        """Every scalar of the state in one flat dict (traces, debugging)."""
        pos, att, tip = self.position, self.attitude, self.tip_position()
        return {
            "t": self.t, "sigma": self._sigma, "x": pos[0], "y": pos[1], "z": pos[2],
            "roll": att[0], "pitch": att[1], "yaw": att[2],
            "tip_x": tip[0], "tip_y": tip[1], "tip_z": tip[2],
            "alpha_x": self._al[0], "alpha_y": self._al[1],
            "alpha_x_dot": self._ald[0], "alpha_y_dot": self._ald[1],
            "thrust_n": self._thrust, "tension_n": self.link_tension_n(),
            "battery": self.battery_fraction(),
        }
