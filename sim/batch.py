"""N runs of `sim.dynamics.FullModel` stepped at once as numpy arrays (state of shape (N,) / (2, N)).

The batch model is `FullModel`'s fast path (`_flyer`) with every scalar of a run's state turned
into an array over the runs, in the same arithmetic order, so each run of a batch follows the
trajectory that run's own `FullModel` flies (the sweep's tests hold the two to 1e-9 in every
metric). It uses the model's own matrix coefficients (`FullModel._axis[i].coefficients`, the
cached exact discretisation), looked up per run by (payload, quantised sigma).

What it covers is what the headless scenarios use (sweeps, `groundstation sweep`): airborne,
control "position", 10 ms sub-steps with the 100 Hz controller every sub-step, heading held at 0
(no yaw command), no CoM offset, fans with gusts, tip impulses, payload and sigma changing per
run. Anything else (landing, external control, yaw setpoints) is the plain `FullModel`'s job.

All runs step in lockstep: the time `t` is one float for the batch, as it is one float per
`FullModel` started at 0 and stepped by the same `dt`.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import numpy as np

from groundstation.sim.dynamics import CONTROL_PERIOD_S, INF, SIGMA_STEPS, FullModel
from groundstation.sim.params import SimParams

__all__ = ["BatchModel", "DT"]

DT = 0.01  # the one sub-step the batch model takes (the controller's period)


def _sin_cos(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin(x), cos(x) from t = tan(x / 2) (numpy's float64 tan is vectorised, its sin and cos are
    not: 3x faster here), within 2.3e-16 of np.sin / np.cos."""
    t = np.tan(0.5 * x)
    t2 = t * t
    d = 1.0 / (1.0 + t2)
    return 2.0 * t * d, (1.0 - t2) * d


def _sin(x: np.ndarray) -> np.ndarray:
    t = np.tan(0.5 * x)
    return 2.0 * t / (1.0 + t * t)


def _norm(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """hypot(x, y) for the magnitudes here (no overflow), 4x faster than np.hypot."""
    return np.sqrt(x * x + y * y)


def _clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.minimum(np.maximum(x, lo), hi)


def _sqrt_controller(err: np.ndarray, p: float, limit: float, dt: float) -> np.ndarray:
    linear = limit / (p * p)
    lin = err > linear
    out = np.where(lin, np.sqrt(np.where(lin, 2.0 * limit * (err - 0.5 * linear), 0.0)), err * p)
    return np.minimum(out, err / dt)


def shape_target(spx: np.ndarray, spy: np.ndarray, ptx: np.ndarray, pty: np.ndarray, vtx: np.ndarray,
                 vty: np.ndarray, atx: np.ndarray, aty: np.ndarray, speed_max: float, accel_max: float,
                 jerk_max: float, dt: float) -> tuple[np.ndarray, ...]:
    """`sim.dynamics.shape_target` on arrays (the same operations, branches as masks)."""
    ptx = ptx + vtx * dt + 0.5 * atx * dt * dt
    pty = pty + vty * dt + 0.5 * aty * dt * dt
    vtx = vtx + atx * dt
    vty = vty + aty * dt
    ex, ey = spx - ptx, spy - pty
    e = _norm(ex, ey)
    pos = e > 0.0
    es = np.where(pos, e, 1.0)
    sp_ = np.minimum(_sqrt_controller(es, 0.5 * jerk_max / accel_max, 0.5 * accel_max, dt), speed_max)
    vdx = np.where(pos, ex * sp_ / es, 0.0)
    vdy = np.where(pos, ey * sp_ / es, 0.0)
    dvx, dvy = vdx - vtx, vdy - vty
    dv = _norm(dvx, dvy)
    pos = dv > 0.0
    dvs = np.where(pos, dv, 1.0)
    a_ = np.minimum(_sqrt_controller(dvs, jerk_max / accel_max, jerk_max, dt), accel_max)
    adx = np.where(pos, dvx * a_ / dvs, 0.0)
    ady = np.where(pos, dvy * a_ / dvs, 0.0)
    dax, day = adx - atx, ady - aty
    da = _norm(dax, day)
    step = jerk_max * dt
    lim = da > step
    das = np.where(lim, da, 1.0)
    dax = np.where(lim, dax * step / das, dax)
    day = np.where(lim, day * step / das, day)
    return ptx, pty, vtx, vty, atx + dax, aty + day


class BatchModel:
    """N `FullModel(params, payload_kg=payload_kg[i], start="air")` runs stepped together.

    Args:
        n: number of runs.
        payload_kg: (N,) initial payload per run (also what each run's autopilot learnt as its
            hover mass, as `FullModel` does at construction).
        params: every constant, shared by the runs (default `SimParams()`).
    """

    def __init__(self, n: int, payload_kg: Sequence[float] | np.ndarray, params: SimParams | None = None) -> None:
        self.params = p = params or SimParams()
        self.n = n
        self._ref = FullModel(p, payload_kg=0.0, start="air")  # constants and coefficients
        self._k = self._ref._constants()
        self.t = 0.0
        self._last_ctrl: float | None = None
        z0 = np.full(n, p.hover_z_m)
        zeros = np.zeros
        self.x, self.y, self.z = zeros(n), zeros(n), z0
        self.vz, self.az = zeros(n), zeros(n)
        self.th, self.thd, self.al, self.ald, self.qd = (zeros((2, n)) for _ in range(5))
        self.ptx, self.pty, self.vtx, self.vty, self.atx, self.aty = (zeros(n) for _ in range(6))
        self.dvx, self.dvy = zeros(n), zeros(n)
        self.ex0, self.ey0 = np.full(n, INF), np.full(n, INF)
        self.ivx, self.ivy, self.ivz, self.iaz = (zeros(n) for _ in range(4))
        self.u = zeros((2, n))
        self.sp = np.stack([zeros(n), zeros(n), z0.copy()])  # (3, N) position setpoints
        self.sigma = zeros(n)
        self.sigma_idx = zeros(n, dtype=np.int64)
        # fans: steady force (3, N), gust amplitude (N,), (omega, phase, weight) x 3 (3, 3, N)
        self.fan = zeros((3, n))
        self.gust_n = zeros(n)
        self.gust = zeros((3, 3, n))
        self.gust_dir = np.stack([np.ones(n), zeros(n)])
        # payloads: each distinct mass gets a row of constants and a coefficient table
        self._masses: list[float] = []
        self._tables: list[np.ndarray] = []  # per mass: (SIGMA_STEPS + 1, 48, 2)
        self._consts: list[tuple[float, ...]] = []
        self.pidx = zeros(n, dtype=np.int64)
        payload = np.asarray(payload_kg, dtype=float)
        self._c = zeros((48, 2, n))
        self._cidx = np.full(n, -1, dtype=np.int64)
        self._set_payload_idx(np.arange(n), payload)
        self.m_ctrl = self.mt.copy()
        self.thrust = self.mt * p.g

    # ------------------------------------------------------------ inputs

    def _mass_index(self, kg: float) -> int:
        kg = float(kg)
        if kg in self._masses:
            return self._masses.index(kg)
        if not (0.0 <= kg <= 20.0):
            raise ValueError(f"payload_kg must be in [0, 20], got {kg!r}")
        m = FullModel(self.params, payload_kg=kg, start="air")
        ax0, ax1 = m._axis
        h = DT
        tab = np.empty((SIGMA_STEPS + 1, 48, 2))
        for s in range(SIGMA_STEPS + 1):
            tab[s, :, 0] = ax0.coefficients(s, h)
            tab[s, :, 1] = ax1.coefficients(s, h)
        self._masses.append(kg)
        self._tables.append(tab)
        g = self.params.g
        self._consts.append((m._mt, m._w, m._s * g, m._mlink, m._s, ax0.m2inv[0], ax0.m2inv[1], ax0.m2inv[2],
                             ax0.m2inv[3], ax1.m2inv[0], ax1.m2inv[1], ax1.m2inv[2], ax1.m2inv[3]))
        return len(self._masses) - 1

    def _set_payload_idx(self, idx: np.ndarray, kg: np.ndarray) -> None:
        if not hasattr(self, "mt"):
            n = self.n
            self.mt, self.w, self.s_g, self.mlink, self.s_ = (np.zeros(n) for _ in range(5))
            self.m2 = np.zeros((8, n))
        for i, v in zip(np.asarray(idx).tolist(), np.asarray(kg, dtype=float).tolist(), strict=True):
            k = self._mass_index(v)
            self.pidx[i] = k
            c = self._consts[k]
            self.mt[i], self.w[i], self.s_g[i], self.mlink[i], self.s_[i] = c[:5]
            self.m2[:, i] = c[5:]

    def set_payload(self, idx: Sequence[int] | np.ndarray, kg: float | Sequence[float] | np.ndarray) -> None:
        """Payload of the runs `idx` (as `FullModel.payload_kg = kg` on each)."""
        idx = np.atleast_1d(np.asarray(idx, dtype=np.int64))
        self._set_payload_idx(idx, np.broadcast_to(np.asarray(kg, dtype=float), idx.shape))

    def set_sigma(self, sigma: np.ndarray) -> None:
        """Every run's stiffness (as `FullModel.sigma = v`: clamped to [0, 1], quantised)."""
        v = np.where(sigma < 0.0, 0.0, np.where(sigma > 1.0, 1.0, sigma))
        self.sigma = v
        self.sigma_idx = np.rint(v * SIGMA_STEPS).astype(np.int64)

    def set_fan(self, i: int, force: Sequence[float], gust_n: float, gust_hz: float, seed: int) -> None:
        """Run `i`'s fan, as `FullModel.set_fan` (the gust's phases from `random.Random(seed)`)."""
        fx, fy, fz = (float(v) for v in (list(force) + [0.0])[:3])
        self.fan[:, i] = (fx, fy, fz)
        self.gust_n[i] = float(gust_n)
        rng = random.Random(seed)
        weights = (0.5, 1.0, 0.5)
        norm = sum(weights)
        for j, (f, w) in enumerate(zip((0.55, 1.0, 1.7), weights, strict=True)):
            self.gust[0, j, i] = 2.0 * math.pi * gust_hz * f
            self.gust[1, j, i] = rng.uniform(0.0, 2.0 * math.pi)
            self.gust[2, j, i] = w / norm
        horiz = math.hypot(fx, fy)
        self.gust_dir[:, i] = (fx / horiz, fy / horiz) if horiz > 1e-9 else (1.0, 0.0)

    def apply_tip_impulse(self, i: int, jx: float, jy: float) -> None:
        """An impact at run `i`'s tip, N s ENU (as `FullModel.apply_tip_impulse` at heading 0)."""
        jq = (jy, -jx)
        l_ = self.params.vsl.length_m
        m = self.m2[:, i]
        for a in (0, 1):
            self.qd[a, i] += m[4 * a] * jq[a] + m[4 * a + 1] * jq[a] * l_
            self.ald[a, i] += m[4 * a + 2] * jq[a] + m[4 * a + 3] * jq[a] * l_
        self.vz[i] += 0.0 / self.mt[i]

    def landed(self) -> np.ndarray:
        """Runs that touched the ground in the last step (where `FullModel` lands: z <= 0 while
        not climbing); the batch model has no ground: a headless run ends there."""
        return (self.z <= 0.0) & (self.vz <= 0.0)

    def park(self, idx: np.ndarray) -> None:
        """Hold the runs `idx` still in a hover at their position (runs that ended on the
        ground: their numbers no longer matter, and must not overflow)."""
        for a in (self.vz, self.az, self.ptx, self.pty, self.vtx, self.vty, self.atx, self.aty, self.dvx, self.dvy,
                  self.ivx, self.ivy, self.ivz, self.iaz):
            a[idx] = 0.0
        for b in (self.th, self.thd, self.al, self.ald, self.qd, self.u):
            b[:, idx] = 0.0
        self.ex0[idx] = self.ey0[idx] = INF
        self.z[idx] = self.params.hover_z_m
        self.sp[0, idx], self.sp[1, idx], self.sp[2, idx] = self.x[idx], self.y[idx], self.params.hover_z_m
        self.ptx[idx], self.pty[idx] = self.x[idx], self.y[idx]
        self.thrust[idx] = self.mt[idx] * self.params.g
        self.fan[:, idx] = 0.0
        self.gust_n[idx] = 0.0

    def keep(self, idx: np.ndarray) -> None:
        """Keep only the runs `idx` (in that order): the batch shrinks as its runs finish."""
        idx = np.asarray(idx, dtype=np.int64)
        for k, v in list(vars(self).items()):
            if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[-1] == self.n:
                setattr(self, k, v[..., idx])
        self.n = int(idx.size)

    # ------------------------------------------------------------ outputs

    def velocity_norm(self) -> np.ndarray:
        """|velocity| per run, m/s."""
        vx = -self.qd[1] - 0.0 * self.qd[0]
        vy = 0.0 * -self.qd[1] + self.qd[0]
        return np.sqrt(vx * vx + vy * vy + self.vz * self.vz)

    def tip_rel(self) -> tuple[np.ndarray, np.ndarray]:
        """The tip's horizontal position relative to the UAV's, ENU m (tip_position() - position)."""
        ux, uy = -np.tan(self.al[1]), np.tan(self.al[0])
        n = np.sqrt(ux * ux + uy * uy + 1.0)
        l_ = self.params.vsl.length_m
        return (self.x + l_ * (ux / n)) - self.x, (self.y + l_ * (uy / n)) - self.y

    def link_tension_n(self) -> np.ndarray:
        """`FullModel.link_tension_n()` per run, N."""
        ax, ay = self.al
        cos_a = 1.0 / np.sqrt(1.0 + np.tan(ax) ** 2 + np.tan(ay) ** 2)
        swing = self.s_ * (self.ald[0] ** 2 + self.ald[1] ** 2)
        return np.maximum(self.mlink * (self.params.g + self.az) * cos_a + swing, 0.0)

    # ------------------------------------------------------------ stepping

    def _coefficients(self) -> np.ndarray:
        key = self.pidx * (SIGMA_STEPS + 1) + self.sigma_idx
        changed = np.nonzero(key != self._cidx)[0]
        if changed.size:
            for k in np.unique(self.pidx[changed]).tolist():
                rows = changed[self.pidx[changed] == k]
                self._c[:, :, rows] = self._tables[k][self.sigma_idx[rows]].transpose(1, 2, 0)
            self._cidx[changed] = key[changed]
        return self._c

    def step(self) -> None:
        """One 10 ms sub-step of every run (`FullModel.step(0.01)`)."""
        (g, posxy_p, speed_max, velxy_i, imax, velxy_p, amax, _land, posz_p, dn_max, up_max, velz_i,
         accz_max, velz_p, tmax, accz_i, l_, drag, _pow_k, _av) = self._k
        pp = self.params.position
        h = DT
        t = self.t
        th, al = self.th, self.al
        qd0, qd1 = self.qd[0], self.qd[1]
        sin_th, cos_th = _sin_cos(th)
        c0c1 = cos_th[0] * cos_th[1]
        x, y, z, vz, az = self.x, self.y, self.z, self.vz, self.az
        # ---- the position controller (runs every 10 ms sub-step)
        hc = t - self._last_ctrl if self._last_ctrl is not None else CONTROL_PERIOD_S
        hc = CONTROL_PERIOD_S if hc > 4.0 * CONTROL_PERIOD_S else hc
        self._last_ctrl = t
        ptx, pty, vtx, vty, atx, aty = shape_target(self.sp[0], self.sp[1], self.ptx, self.pty, self.vtx,
                                                    self.vty, self.atx, self.aty, speed_max, pp.accel_xy_max,
                                                    pp.jerk_xy_max, hc)
        evx = vtx + posxy_p * (ptx - x) + qd1
        evy = vty + posxy_p * (pty - y) + 0.0 - qd0
        ax_ = velxy_p * evx + self.ivx + atx
        ay_ = velxy_p * evy + self.ivy + aty
        if pp.velxy_d > 0.0:
            first = self.ex0 == INF
            ex0 = np.where(first, evx, self.ex0)
            ey0 = np.where(first, evy, self.ey0)
            kd = 2.0 * math.pi * pp.velxy_d_filt_hz * hc
            kd = 1.0 if kd > 1.0 else kd
            self.dvx = self.dvx + ((evx - ex0) / hc - self.dvx) * kd
            self.dvy = self.dvy + ((evy - ey0) / hc - self.dvy) * kd
            self.ex0, self.ey0 = evx, evy
            ax_ = ax_ + pp.velxy_d * self.dvx
            ay_ = ay_ + pp.velxy_d * self.dvy
        af, al_ = ax_, ay_
        amag = _norm(af, al_)
        lim = amag > amax
        ams = np.where(lim, amag, 1.0)
        af = np.where(lim, af * amax / ams, af)
        al_ = np.where(lim, al_ * amax / ams, al_)
        ivx = _clip(self.ivx + velxy_i * evx * hc, -imax, imax)
        ivy = _clip(self.ivy + velxy_i * evy * hc, -imax, imax)
        self.ivx = np.where(lim, self.ivx, ivx)
        self.ivy = np.where(lim, self.ivy, ivy)
        kc0, kc1 = self._ref._axis[0].kc, self._ref._axis[1].kc
        u_roll = kc0 * np.arctan2(-al_, g)
        u_pitch = kc1 * np.arctan2(af, g)
        self.ptx, self.pty, self.vtx, self.vty, self.atx, self.aty = ptx, pty, vtx, vty, atx, aty
        vzt = _clip(posz_p * (self.sp[2] - z), -dn_max, up_max)
        ez = vzt - vz
        ivz = _clip(self.ivz + velz_i * ez * hc, -accz_max, accz_max)
        self.ivz = ivz
        azc = _clip(velz_p * ez + ivz, -accz_max, accz_max)
        iaz = _clip(self.iaz + accz_i * (azc - az) * hc, -g, g)
        self.iaz = iaz
        thrust = self.m_ctrl * (g + azc + iaz) / np.where(c0c1 > 0.5, c0c1, 0.5)
        thrust = _clip(thrust, 0.0, tmax)
        self.thrust = thrust
        self.u[0], self.u[1] = u_roll, u_pitch
        # ---- generalised forces held over the sub-step
        w = self.w
        fq = w * th - thrust * sin_th
        fa = self.s_g * (al - _sin(al))
        gst = self.gust
        gs = _sin(gst[0] * t + gst[1])
        gust = self.gust_n * (gst[2, 0] * gs[0] + gst[2, 1] * gs[1] + gst[2, 2] * gs[2])
        fx = self.fan[0] + gust * self.gust_dir[0]
        fy = self.fan[1] + gust * self.gust_dir[1]
        fz = self.fan[2]
        fq[0] += fy
        fq[1] -= fx
        fa[0] += fy * l_
        fa[1] -= fx * l_
        # ---- the exact sub-step of both axes (rows of Phi without its q column | Gamma)
        c = self._coefficients().reshape(6, 8, 2, self.n)
        # x' = (Phi without its q column | Gamma) x (th, al, q', th', al', f_q, u, f_al), both axes
        xs = np.stack([th, al, self.qd, self.thd, self.ald, fq, self.u, fa])
        dq, self.th, self.al, self.qd, self.thd, self.ald = np.einsum("rjan,jan->ran", c, xs)
        self.x = x + -dq[1]
        self.y = y + dq[0]
        # ---- vertical translation
        mt = self.mt
        az = (thrust * c0c1 - mt * g + fz - drag * vz) / mt
        self.z = z + (vz * h + 0.5 * az * h * h)
        self.vz = vz + az * h
        self.az = az
        self.t = t + h
