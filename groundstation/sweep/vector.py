"""N runs of a scenario at once: `sim.batch.BatchModel` and the policies on arrays.

The same program as `scenarios.Flight` (see there), interpreted for every run of a batch: each
run has its own program counter; the steps that take no time (a label, a payload, a blow, the
operator's switch) are done per run in Python when the run reaches them, the waiting steps (fly
to a point, wait for the link, run for n steps) are checked on arrays after every 10 ms step of
the whole batch. A run that finished keeps being stepped with the others (its numbers are
frozen) until the batch's last run finishes. The scheduler's `StiffnessPolicy` is evaluated on
arrays (`VectorPolicy`: the same decisions, every run with its own settings).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from groundstation.scheduler.service import G, SchedulerSettings
from groundstation.sim.batch import BatchModel
from groundstation.sweep import scenarios as sc

RUN, GOTO, WAIT, DONE = 0, 1, 2, 3
PHASES = ("pickup", "release", "transit", "hover")  # codes 0..3; -1: no explicit phase


def _keep(obj: object, idx: np.ndarray, n: int) -> None:
    """Subset every per-run array of `obj` (last axis of length n) to `idx`."""
    for k, v in list(vars(obj).items()):
        if isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[-1] == n:
            setattr(obj, k, v[..., idx])


class VectorPolicy:
    """`StiffnessPolicy.step` for N runs (policy "combined"/"phase"/"disturbance", no operator
    override: the headless scenarios have none).

    Args:
        settings: one `SchedulerSettings` per run.
        targets: (kind code, x, y, radius) of the target points (shared by the runs).
    """

    def __init__(self, settings: Sequence[SchedulerSettings], targets: Sequence[tuple[int, float, float, float]]):
        n = len(settings)
        f = lambda k: np.array([float(getattr(s, k)) for s in settings])  # noqa: E731
        self.a_on, self.a_off = f("attitude_on_rad"), f("attitude_off_rad")
        self.s_on, self.s_off = f("swing_on_j_per_kg"), f("swing_off_j_per_kg")
        self.l_on, self.l_off = f("load_on_n"), f("load_off_n")
        self.tau, self.settle, self.dwell = f("load_baseline_tau_s"), f("settle_s"), f("min_dwell_s")
        self.length = f("link_length_m")
        pol = [s.policy for s in settings]
        self.use_dist = np.array([p in ("disturbance", "combined") for p in pol])
        self.dist_only = np.array([p == "disturbance" for p in pol])
        # which phases want rigid, per run
        self.rigid = np.array([[ph in s.rigid_phases for ph in PHASES] for s in settings]).T  # (4, N)
        self.targets = list(targets)
        self.phase = np.full(n, -1)
        self.commanded = np.full(n, -1)  # -1 not known, 0 flexible, 1 rigid
        self.last_switch = np.full(n, np.nan)
        self.disturbed = np.zeros(n, dtype=bool)
        self.calm_since = np.full(n, np.nan)
        self.baseline = np.full(n, np.nan)
        self.last_t: float | None = None

    def step(self, t: float, att: np.ndarray, al: np.ndarray, ald: np.ndarray, load: np.ndarray,
             x: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """One sample of every run; the mode each run must switch to now (-1: none)."""
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        unknown = self.commanded < 0
        self.commanded = np.where(unknown, np.where(sigma >= 0.5, 1, 0), self.commanded)
        # disturbance with hysteresis (StiffnessPolicy._disturbance)
        tilt = np.hypot(att[0], att[1])
        a = np.hypot(al[0], al[1])
        swing = G * self.length * (1.0 - np.cos(a)) + 0.5 * self.length ** 2 * (ald[0] ** 2 + ald[1] ** 2)
        fin = np.isfinite(load)
        self.baseline = np.where(fin & np.isnan(self.baseline), load, self.baseline)
        dev = np.abs(load - self.baseline)
        k = np.where(self.tau > 0, np.minimum(1.0, dt / np.where(self.tau > 0, self.tau, 1.0)), 0.0)
        self.baseline = np.where(fin & (self.tau > 0), self.baseline + k * (load - self.baseline), self.baseline)
        over = (tilt > self.a_on) | (swing > self.s_on) | (fin & (dev > self.l_on))
        calm = (tilt < self.a_off) & (swing < self.s_off) & (~fin | (dev < self.l_off))
        was = self.disturbed
        cs = self.calm_since
        settle_now = was & ~over & calm & ~np.isnan(cs) & (t - cs >= self.settle)
        new_cs = np.where(over, np.nan,
                          np.where(was, np.where(~calm, np.nan, np.where(np.isnan(cs), t, cs)), cs))
        self.calm_since = np.where(settle_now, np.nan, new_cs)
        self.disturbed = np.where(over, True, np.where(settle_now, False, was))
        # desired (StiffnessPolicy.desired)
        phase = self.phase.copy()
        if self.targets:
            tp = np.full(phase.shape, PHASES.index("transit"))
            found = np.zeros(phase.shape, dtype=bool)
            for kind, tx, ty, r in self.targets:
                inside = ~found & (np.hypot(x - tx, y - ty) <= r)
                tp = np.where(inside, kind, tp)
                found |= inside
            phase = np.where(phase < 0, tp, phase)
        has = phase >= 0
        want_phase = np.where(has, self.rigid[np.where(has, phase, 0), np.arange(phase.size)], False).astype(int)
        want = np.where(self.use_dist & self.disturbed, 0,
                        np.where(self.dist_only, 1, np.where(has, want_phase, -1)))
        ok = (want >= 0) & (want != self.commanded)
        ok &= np.isnan(self.last_switch) | ~(t - self.last_switch < self.dwell)
        self.commanded = np.where(ok, want, self.commanded)
        self.last_switch = np.where(ok, t, self.last_switch)
        return np.where(ok, want, -1)


class _Stats:
    """A measuring window's running sums per run (the sweep's rows need no traces)."""

    def __init__(self, n: int) -> None:
        self.n = np.zeros(n)
        self.ref = np.full((2, n), np.nan)  # the first sample: sums of (rel - ref) keep precision
        self.s = np.zeros((2, n))
        self.ss = np.zeros(n)
        self.a2 = np.zeros(n)
        self.t2 = np.zeros(n)
        self.tmax = np.full(n, -np.inf)

    def add(self, m: np.ndarray, relx: np.ndarray, rely: np.ndarray, alpha: np.ndarray, tilt: np.ndarray) -> None:
        first = m & (self.n == 0)
        self.ref[0] = np.where(first, relx, self.ref[0])
        self.ref[1] = np.where(first, rely, self.ref[1])
        dx = np.where(m, relx - self.ref[0], 0.0)
        dy = np.where(m, rely - self.ref[1], 0.0)
        self.n += m
        self.s[0] += dx
        self.s[1] += dy
        self.ss += dx * dx + dy * dy
        self.a2 += np.where(m, alpha * alpha, 0.0)
        self.t2 += np.where(m, tilt * tilt, 0.0)
        self.tmax = np.where(m, np.maximum(self.tmax, tilt), self.tmax)

    def swing(self) -> np.ndarray:
        n = np.maximum(self.n, 1)
        var = self.ss / n - (self.s[0] / n) ** 2 - (self.s[1] / n) ** 2
        return np.where(self.n > 0, np.sqrt(np.maximum(var, 0.0)), 0.0)

    def rms(self, which: np.ndarray) -> np.ndarray:
        return np.where(self.n > 0, np.sqrt(which / np.maximum(self.n, 1)), 0.0)

    def max(self) -> np.ndarray:
        return np.where(self.n > 0, self.tmax, 0.0)


def run_batch(runs: Sequence[sc.RunParams], on_done: Callable[[int], None] | None = None) -> list[dict[str, float]]:
    """Fly every run of `runs` (one scenario) at once; each run's metrics, as `Flight.fly`.

    Args:
        on_done: called now and then with how many of the runs have finished so far.
    """
    if not runs:
        return []
    scenario = runs[0].scenario
    if any(r.scenario != scenario for r in runs):
        raise ValueError("a batch holds one scenario")
    prog = sc.program(scenario)
    n = len(runs)
    pol = [r.policy for r in runs]
    bad = set(pol) - set(sc.POLICIES)
    if bad:
        raise ValueError(f"unknown policy {sorted(bad)[0]!r}")
    combined = np.array([p == "combined" for p in pol])
    sched_idx: np.ndarray = np.array([i for i, p in enumerate(pol) if p == "scheduler"], dtype=np.int64)
    rngs = [np.random.default_rng(r.seed) for r in runs]
    bm = BatchModel(n, [sc.initial_payload(r) for r in runs])
    bm.sp[0], bm.sp[1], bm.sp[2] = sc.A[0], sc.A[1], sc.CRUISE_Z
    for i, (r, g) in enumerate(zip(runs, rngs, strict=True)):
        gust_n = float(g.uniform(0.5, 1.2))
        gust_hz = float(g.uniform(0.3, 0.8))
        bm.set_fan(i, list(sc.FAN_N), gust_n * r.gust_scale, gust_hz, r.seed)
    target = np.array([sc.initial_sigma(scenario, p) for p in pol])
    bm.set_sigma(target.copy())
    rate = np.array([sc.DT / r.transition_s for r in runs])
    policy: VectorPolicy | None = None
    if sched_idx.size:
        tg = ([(0, *sc.A, sc.TARGET_RADIUS_M), (1, *sc.B, sc.TARGET_RADIUS_M)] if scenario == "pickplace" else [])
        policy = VectorPolicy([runs[i].settings() for i in sched_idx.tolist()], tg)
        if scenario != "pickplace":
            policy.phase[:] = PHASES.index("hover")
    switches = np.zeros(n)
    crashed = np.zeros(n, dtype=bool)
    labels: dict[str, _Stats] = {}
    lab = np.full(n, -1)  # the open window's code per run (-1: none)
    codes: dict[str, int] = {}
    pc = np.zeros(n, dtype=np.int64)
    kind = np.full(n, DONE)
    count = np.zeros(n, dtype=np.int64)
    t_end = np.zeros(n)
    tol = np.zeros(n)
    lo, hi = np.zeros(n), np.zeros(n)
    t0 = np.zeros(n)
    t_done = np.zeros(n)
    win_on = np.zeros(n, dtype=bool)
    win_end = np.zeros(n)
    win_base = np.zeros((3, n))

    def advance(i: int) -> None:
        """Run i's steps that take no time, up to its next waiting step."""
        r = runs[i]
        while True:
            op, *args = prog[pc[i]]
            t = bm.t
            if op == "run":
                if args[0] > 0:
                    kind[i], count[i] = RUN, args[0]
                    return
            elif op == "t0":
                t0[i] = t
            elif op == "goto":
                bm.sp[:, i] = args[:3]
                tol[i], t_end[i], kind[i] = args[3], t + sc.GOTO_TIMEOUT_S, GOTO
                return
            elif op == "operator":
                mode, phase = args
                if combined[i]:
                    target[i] = 1.0 if mode == "rigid" else 0.0
                    switches[i] += 1
                elif policy is not None and pol[i] == "scheduler":
                    j = int(np.searchsorted(sched_idx, i))
                    policy.phase[j] = -1 if phase is None else PHASES.index(phase)
                else:
                    pc[i] += 1
                    continue
                lo[i], hi[i] = (0.95, 1.0) if mode == "rigid" else (0.0, 0.05)
                t_end[i] = t + sc.WAIT_TIMEOUT_S
                if t < t_end[i] and not (lo[i] <= bm.sigma[i] <= hi[i]):
                    kind[i] = WAIT
                    return
            elif op == "label":
                if args[0] is None:
                    lab[i] = -1
                else:
                    if args[0] not in labels:
                        labels[args[0]] = _Stats(n)
                        codes[args[0]] = len(codes)
                    lab[i] = codes[args[0]]
            elif op == "window":
                if not win_on[i]:
                    win_on[i] = True
                    win_base[:, i] = bm.sp[:, i]
                    win_end[i] = t + args[0]
                if t < win_end[i]:
                    g = rngs[i]
                    nudge = g.normal(0.0, 0.04, 2)
                    bm.sp[:, i] = (win_base[0, i] + nudge[0], win_base[1, i] + nudge[1], win_base[2, i])
                    if g.random() < 0.5:
                        imp = g.normal(0.0, 0.4, 2)
                        bm.apply_tip_impulse(i, float(imp[0]), float(imp[1]))
                    kind[i], count[i] = RUN, 100
                    return  # back to this step after the 100 steps
                win_on[i] = False
                bm.sp[:, i] = win_base[:, i]
            elif op == "payload":
                bm.set_payload([i], r.payload_kg if args[0] == "box" else args[0])
            elif op == "blow":
                a, b, side = args
                g = rngs[i]
                bm.apply_tip_impulse(i, float(g.uniform(a, b)) * r.blow_scale, float(g.normal(0, side)) * r.blow_scale)
            elif op == "end":
                kind[i] = DONE
                t_done[i] = t
                return
            pc[i] += 1

    names = sc.METRICS[scenario]

    def metrics_now() -> dict[str, np.ndarray]:
        """Every metric of the runs now in the batch (final for those that are done)."""
        size = kind.size
        out = _metric_arrays(size)
        nan_row = crashed_row_arrays(size)
        return {k_: np.where(crashed, nan_row[k_], v) for k_, v in out.items()}

    def crashed_row_arrays(size: int) -> dict[str, np.ndarray]:
        return {k_: np.full(size, v) for k_, v in sc.crashed_row(scenario).items()}

    def _metric_arrays(size: int) -> dict[str, np.ndarray]:
        if scenario == "pickplace":
            pick, tr, up = (labels.get(k_, _Stats(size)) for k_ in ("pickup", "transit", "upset"))
            return {
                "tip_osc_pickup_m": pick.swing(), "alpha_rms_pickup_deg": np.degrees(pick.rms(pick.a2)),
                "tilt_rms_transit_deg": np.degrees(tr.rms(tr.t2)), "tilt_max_transit_deg": np.degrees(tr.max()),
                "tilt_max_upset_deg": np.degrees(up.max()), "tilt_rms_upset_deg": np.degrees(up.rms(up.t2)),
                "task_time_s": t_done - t0, "switches": switches, "crashed": np.zeros(size),
            }
        hv = labels.get("hover", _Stats(size))
        return {"tilt_rms_deg": np.degrees(hv.rms(hv.t2)), "tilt_max_deg": np.degrees(hv.max()),
                "alpha_rms_deg": np.degrees(hv.rms(hv.a2)), "tip_swing_rms_m": hv.swing(), "switches": switches,
                "crashed": np.zeros(size)}

    n_all = n
    orig = np.arange(n)  # the run (index in `runs`) at each position of the shrinking batch
    final_parts: list[tuple[np.ndarray, dict[str, np.ndarray]]] = []
    for i in range(n):
        advance(i)
    k = 0
    steps = 0
    while np.any(kind != DONE):
        sigma = bm.sigma
        bm.set_sigma(sigma + np.clip(target - sigma, -rate, rate))
        bm.step()
        steps += 1
        k += 1
        t = bm.t
        down = bm.landed() & (kind != DONE)
        if down.any():  # Flight: Crash (the run ends, its row is crashed_row)
            idx = np.nonzero(down)[0]
            kind[idx] = DONE
            crashed[idx] = True
            bm.park(idx)
        if policy is not None and k % (100 // sc.POLICY_HZ) == 0:
            s = sched_idx
            d = policy.step(t, bm.th[:, s], bm.al[:, s], bm.ald[:, s], bm.link_tension_n()[s], bm.x[s], bm.y[s],
                            bm.sigma[s])
            hit = (d >= 0) & (kind[s] != DONE)  # a run that finished has stopped switching
            target[s[hit]] = d[hit].astype(float)
            switches[s[hit]] += 1
        if (lab >= 0).any():
            relx, rely = bm.tip_rel()
            alpha = np.sqrt(bm.al[0] * bm.al[0] + bm.al[1] * bm.al[1])  # hypot, 4x faster
            tilt = np.sqrt(bm.th[0] * bm.th[0] + bm.th[1] * bm.th[1])
            for name, st in labels.items():
                m = lab == codes[name]
                if m.any():
                    st.add(m, relx, rely, alpha, tilt)
        # the waiting steps
        finished = np.zeros(n, dtype=bool)
        run = kind == RUN
        count[run] -= 1
        finished |= run & (count <= 0)
        go = kind == GOTO
        if go.any():
            dx, dy, dz = bm.x - bm.sp[0], bm.y - bm.sp[1], bm.z - bm.sp[2]
            conv = (np.sqrt(dx * dx + dy * dy + dz * dz) < tol) & (bm.velocity_norm() < 0.15)
            finished |= go & (conv | ~(t < t_end))
        wt = kind == WAIT
        if wt.any():
            finished |= wt & (~(t < t_end) | ((lo <= bm.sigma) & (bm.sigma <= hi)))
        for i in np.nonzero(finished)[0].tolist():
            if not (prog[pc[i]][0] == "window" and kind[i] == RUN):
                pc[i] += 1
            advance(i)
        if steps % 50 == 0:
            done_now = kind == DONE
            n_done = int(np.count_nonzero(done_now))
            if on_done is not None and steps % 100 == 0:
                on_done(n_all - kind.size + n_done)
            if 0 < n_done and kind.size - n_done <= kind.size // 2:
                # half the batch has finished: its rows are final; step only the others
                keep = np.nonzero(~done_now)[0]
                gone = np.nonzero(done_now)[0]
                m_now = metrics_now()
                final_parts.append((orig[gone], {k_: v[gone] for k_, v in m_now.items()}))
                orig = orig[keep]
                size = kind.size
                bm.keep(keep)
                for st in labels.values():
                    _keep(st, keep, size)
                if policy is not None:
                    s_kept = np.isin(sched_idx, keep)
                    _keep(policy, np.nonzero(s_kept)[0], sched_idx.size)
                    sched_idx = np.searchsorted(keep, sched_idx[s_kept])
                combined, target, rate, switches = combined[keep], target[keep], rate[keep], switches[keep]
                crashed = crashed[keep]
                pc, kind, count, lab = pc[keep], kind[keep], count[keep], lab[keep]
                t_end, tol, lo, hi, t0, t_done = t_end[keep], tol[keep], lo[keep], hi[keep], t0[keep], t_done[keep]
                win_on, win_end = win_on[keep], win_end[keep]
                win_base = win_base[:, keep]
                runs = [runs[j] for j in keep.tolist()]
                rngs = [rngs[j] for j in keep.tolist()]
                pol = [pol[j] for j in keep.tolist()]
                n = kind.size
    final = {k_: np.zeros(n_all) for k_ in names}
    for where, vals in final_parts + [(orig, metrics_now())]:
        for k_, v in vals.items():
            final[k_][where] = v
    cols = [final[k_].tolist() for k_ in names]
    return [dict(zip(names, vals, strict=True)) for vals in zip(*cols, strict=True)]
