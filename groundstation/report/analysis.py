"""The numbers of a flight report, from plain numpy arrays (no file format, no plotting).

Definitions (docs/recording.md has the long form):

- **Segments**: intervals of constant `sigma_target`; `rigid` if the target is >= 0.5, else
  `flexible`. A segment's metrics use its *settled* part: from the end of its transition (95 %
  of the step) to the next target change.
- **Transitions**: each change of `sigma_target`: `t_start` when the target changed,
  `duration_s` until the measured sigma first covers 95 % of the step (from the measured value
  at `t_start` to the new target), `rise_10_90_s` between 10 % and 90 %.
- **Attitude**: roll/pitch deviation from the window's mean; RMS and peak of its norm.
- **Swing**: the dominant alpha axis, mean removed; frequency and damping ratio from a damped
  sinusoid fitted to each impact-free stretch (seeded by zero crossings and log decrement).
- **Phases**: the mission's windows from its markers ("pick-up (scheduler)" to the next
  marker), with the UAV's attitude, alpha and the tip's oscillation relative to the UAV, and
  `phase_ratios` of each strategy over flexible only (see `phases`).
- **Claims**: the paper's statements this log speaks to, with the number and whether it holds.
- **Impacts**: the simulator's commanded impacts (`cmd/sim`), with the same UAV response as a
  disturbance's; `modes.*.impact_response_rad` and `impact_response_rigid_over_flexible`.
- **Disturbances**: spikes of the tip's angular acceleration |d2 alpha/dt2| (or of the
  load-cell rate) above `k` robust standard deviations, kept if the tip then moves by at least
  `min_alpha_response_rad` (where the tip is tracked); the UAV's response is the peak of the
  roll/pitch deviation from its pre-impact mean within the next `window_s`, and its settling time
  (after which it stays within max(20 % of the peak, 3 noise sigmas)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Array = np.ndarray
MIN_SWING_PTP_RAD = 0.005  # below this (0.3 deg) an alpha trace is sensor noise, not a swing


@dataclass
class Flight:
    """Time series of one flight, times in seconds from the start of the log.

    Args:
        t0: Unix time of the log's first message, s.
        sigma_t, sigma, sigma_target, load_n: from `vsl/state`.
        att_t, roll, pitch, yaw: from `vehicle/attitude`, rad.
        uav_t, uav_p: UAV position (N, 3), ENU m.
        tip_t, tip_p, alpha: tip position (N, 3) and deflection (N, 2), rad.
        markers: (t, text) operator markers.
        impacts: (t, impulse N s) impacts commanded to the SIMULATOR (`cmd/sim` "impact"):
            the ground truth the detected disturbances can be checked against.
    """

    t0: float = 0.0
    sigma_t: Array = field(default_factory=lambda: np.zeros(0))
    sigma: Array = field(default_factory=lambda: np.zeros(0))
    sigma_target: Array = field(default_factory=lambda: np.zeros(0))
    load_n: Array = field(default_factory=lambda: np.zeros(0))
    att_t: Array = field(default_factory=lambda: np.zeros(0))
    roll: Array = field(default_factory=lambda: np.zeros(0))
    pitch: Array = field(default_factory=lambda: np.zeros(0))
    yaw: Array = field(default_factory=lambda: np.zeros(0))
    uav_t: Array = field(default_factory=lambda: np.zeros(0))
    uav_p: Array = field(default_factory=lambda: np.zeros((0, 3)))
    tip_t: Array = field(default_factory=lambda: np.zeros(0))
    tip_p: Array = field(default_factory=lambda: np.zeros((0, 3)))
    alpha: Array = field(default_factory=lambda: np.zeros((0, 2)))
    markers: list[tuple[float, str]] = field(default_factory=list)
    impacts: list[tuple[float, list[float]]] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        ends = [a[-1] for a in (self.sigma_t, self.att_t, self.uav_t, self.tip_t) if len(a)]
        return float(max(ends)) if ends else 0.0


@dataclass
class Settings:
    """Tunables of the analysis.

    Args:
        rigid_threshold: a target sigma at or above this is `rigid`.
        impact_k: detection threshold in robust standard deviations.
        impact_min_rad_s2: and at least this tip angular acceleration.
        refractory_s: detections closer than this are one disturbance.
        window_s: the UAV response to a disturbance is looked for this long after it.
        min_alpha_response_rad: a tip-motion detection that moves the tip less than this is
            sensor noise (motion-capture jitter differentiated twice), not an impact.
    """

    rigid_threshold: float = 0.5
    impact_k: float = 10.0
    impact_min_rad_s2: float = 10.0
    load_k: float = 12.0
    load_min_n_s: float = 50.0
    refractory_s: float = 1.0
    window_s: float = 5.0
    min_window_s: float = 1.0
    min_alpha_response_rad: float = 0.01


def _f(x: Any) -> float | None:
    """A JSON-ready float: None for missing or non-finite."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def mode_of(target: float, rigid_threshold: float = 0.5) -> str:
    return "rigid" if target >= rigid_threshold else "flexible"


# ------------------------------------------------------------------ transitions and segments


def transitions(f: Flight, s: Settings | None = None) -> list[dict[str, Any]]:
    """Every change of the stiffness target and how the measured sigma followed it."""
    s = s or Settings()
    t, sig, tgt = f.sigma_t, f.sigma, f.sigma_target
    out: list[dict[str, Any]] = []
    if len(t) < 2:
        return out
    change = np.flatnonzero(np.abs(np.diff(tgt)) > 0.02) + 1
    bounds = list(change) + [len(t)]
    for k, i in enumerate(change):
        end = bounds[k + 1]
        t_start = float(t[i])
        s0, target = float(sig[i - 1]), float(tgt[i])
        step = target - s0
        rec: dict[str, Any] = {
            "from": mode_of(float(tgt[i - 1]), s.rigid_threshold), "to": mode_of(target, s.rigid_threshold),
            "sigma_from": s0, "sigma_to": target, "t_start": t_start,
            "duration_s": None, "rise_10_90_s": None, "t_end": None, "complete": False,
        }
        if abs(step) >= 0.05:
            frac = (sig[i:end] - s0) / step
            tt = t[i:end]

            def first(level: float, frac: Array = frac, tt: Array = tt) -> float | None:
                idx = np.flatnonzero(frac >= level)
                return float(tt[idx[0]]) if len(idx) else None

            t10, t90, t95 = first(0.1), first(0.9), first(0.95)
            if t95 is not None:
                rec.update(duration_s=t95 - t_start, t_end=t95, complete=True)
            if t10 is not None and t90 is not None:
                rec["rise_10_90_s"] = t90 - t10
        out.append(rec)
    return out


def segments(f: Flight, trans: list[dict[str, Any]], s: Settings | None = None) -> list[dict[str, Any]]:
    """Constant-target intervals, each with its settled window `[t_settled, t_end)`."""
    s = s or Settings()
    end = f.duration_s
    if not len(f.sigma_t):
        return [{"mode": "unknown", "sigma_target": None, "t_start": 0.0, "t_end": end,
                 "t_settled": 0.0}]
    segs: list[dict[str, Any]] = [{"mode": mode_of(float(f.sigma_target[0]), s.rigid_threshold),
             "sigma_target": float(f.sigma_target[0]), "t_start": 0.0, "t_settled": 0.0}]
    for tr in trans:
        segs[-1]["t_end"] = tr["t_start"]
        settled = tr["t_end"] if tr["t_end"] is not None else math.inf
        segs.append({"mode": tr["to"], "sigma_target": tr["sigma_to"], "t_start": tr["t_start"],
                     "t_settled": settled})
    segs[-1]["t_end"] = end
    for seg in segs:
        seg["t_settled"] = min(seg["t_settled"], seg["t_end"])
    return segs


# ------------------------------------------------------------------ signal helpers


def _window(t: Array, a: float, b: float) -> Array:
    return (t >= a) & (t < b)


def _uniform(t: Array, x: Array, dt: float | None = None) -> tuple[Array, Array]:
    """Resample to a uniform grid (the recorded times jitter)."""
    if len(t) < 3:
        return t, x
    if dt is None:
        dt = float(np.median(np.diff(t)))
    dt = max(dt, 1e-4)
    tu = np.arange(t[0], t[-1], dt)
    if x.ndim == 1:
        return tu, np.interp(tu, t, x)
    return tu, np.column_stack([np.interp(tu, t, x[:, j]) for j in range(x.shape[1])])


def _near_gap(t: Array, grid: Array, max_dt: float) -> Array:
    """For each grid time, whether it lies in or next to an interval of `t` longer than max_dt."""
    gaps = np.diff(t) > max_dt
    if not len(gaps):
        return np.zeros(len(grid), bool)
    i = np.clip(np.searchsorted(t, grid) - 1, 0, len(gaps) - 1)
    last = len(gaps) - 1
    return gaps[i] | gaps[np.clip(i - 1, 0, last)] | gaps[np.clip(i + 1, 0, last)]


def _robust_std(x: Array) -> float:
    med = np.median(x)
    return float(1.4826 * np.median(np.abs(x - med)))


def fit_method() -> str:
    """How `damped_fit` gets swing frequency and damping here, for `metrics.json` ("fit_method").

    With scipy (the `report` extra) a damped sinusoid is fitted by least squares over the
    zero-crossing / log-decrement estimate; without it the estimate stands, and the numbers
    differ slightly, so the report says which.
    """
    try:
        import scipy
    except ImportError:
        return "zero crossings + log decrement (scipy not installed: pip install 'groundstation[report]')"
    return f"damped-sine least squares (scipy {scipy.__version__} curve_fit) over zero crossings + log decrement"


def damped_fit(t: Array, x: Array) -> tuple[float | None, float | None]:
    """Frequency (Hz) and damping ratio of a free oscillation `x(t)`.

    Zero crossings and the log decrement of successive half-cycle peaks give the estimate; a
    damped sinusoid fitted with scipy refines it when the fit converges to something sane.
    """
    if len(t) < 10:
        return None, None
    x = x - np.median(x[len(x) // 2:])
    if np.ptp(x) < MIN_SWING_PTP_RAD:
        return None, None
    sign = np.signbit(x)
    cross = np.flatnonzero(sign[1:] != sign[:-1])
    if len(cross) < 3:
        return None, None
    tc = t[cross]
    half = np.diff(tc)
    if float(np.std(half)) > 0.3 * float(np.median(half)):
        return None, None  # irregular crossings: noise, not a swing
    freq = 1.0 / (2.0 * float(np.median(half)))
    peaks = np.array([np.max(np.abs(x[a:b + 1])) for a, b in zip(cross[:-1], cross[1:], strict=False)])
    peaks = peaks[peaks > 0]
    zeta = None
    if len(peaks) >= 2:
        ratios = peaks[:-1] / peaks[1:]
        ratios = ratios[ratios > 0]
        if len(ratios):
            delta = 2.0 * float(np.mean(np.log(ratios)))  # per full period
            zeta = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2) if delta > 0 else 0.0
    try:
        from scipy.optimize import curve_fit

        w0 = 2 * math.pi * freq
        z0 = zeta if zeta is not None else 0.05

        def model(tt: Array, a: float, z: float, w: float, ph: float, c: float) -> Array:
            return a * np.exp(-z * w * tt) * np.cos(w * math.sqrt(max(1 - z * z, 1e-9)) * tt + ph) + c

        tt = t - t[0]
        with np.errstate(over="ignore", invalid="ignore"):  # wild trial points of the fit
            p, _ = curve_fit(model, tt, x, p0=[float(np.max(np.abs(x))), z0, w0, 0.0, 0.0], maxfev=4000)
        a, z, w = p[0], p[1], p[2]
        resid = np.sqrt(np.mean((model(tt, *p) - x) ** 2))
        if 0 <= z < 1 and 0.3 * w0 < w < 3 * w0 and resid < 0.5 * np.std(x) and a != 0:
            freq = w * math.sqrt(1 - z * z) / (2 * math.pi)
            zeta = float(z)
    except Exception:  # a fit that does not converge leaves the estimate
        pass
    return freq, zeta


# ------------------------------------------------------------------ disturbances


def disturbances(f: Flight, segs: list[dict[str, Any]], trans: list[dict[str, Any]],
                 s: Settings | None = None) -> list[dict[str, Any]]:
    """Impacts at the tip (alpha acceleration or load-cell spikes) and the UAV's response."""
    s = s or Settings()
    found: list[tuple[float, str, float]] = []
    if len(f.tip_t) > 10:
        tu, au = _uniform(f.tip_t, f.alpha)
        dt = float(tu[1] - tu[0])
        acc = np.gradient(np.gradient(au, dt, axis=0), dt, axis=0)
        mag = np.linalg.norm(acc, axis=1)
        # a gap in the samples (a stalled link) makes a kink in the resampled trace, no impact
        mag[_near_gap(f.tip_t, tu, 3 * dt)] = 0.0
        thr = max(s.impact_k * _robust_std(mag), s.impact_min_rad_s2)
        for i in np.flatnonzero(mag > thr):
            found.append((float(tu[i]), "alpha", float(mag[i])))
    if len(f.sigma_t) > 10 and np.any(np.isfinite(f.load_n)):
        tl, lu = _uniform(f.sigma_t, np.nan_to_num(f.load_n))
        dtl = float(tl[1] - tl[0])
        rate = np.abs(np.gradient(lu, dtl))
        moving = np.zeros(len(tl), bool)
        for tr in trans:  # the motor's own effort, until well after 95 %, is no impact
            moving |= _window(tl, tr["t_start"], (tr["t_end"] or tr["t_start"] + 10.0) + 3.0)
        moving |= _near_gap(f.sigma_t, tl, 3 * dtl)
        thr = max(s.load_k * _robust_std(rate[~moving]) if np.any(~moving) else 0.0, s.load_min_n_s)
        for i in np.flatnonzero((rate > thr) & ~moving):
            found.append((float(tl[i]), "load", float(rate[i])))
    found.sort()
    events: list[dict[str, Any]] = []
    for t, src, mag in found:
        if events and t - events[-1]["t"] < s.refractory_s:
            ev = events[-1]
            if src not in ev["sources"]:
                ev["sources"].append(src)
            if src == "alpha":
                ev["alpha_acc_rad_s2"] = max(ev["alpha_acc_rad_s2"] or 0.0, mag)
            continue
        events.append({"t": t, "sources": [src], "alpha_acc_rad_s2": mag if src == "alpha" else None})
    for k, ev in enumerate(events):
        t = ev["t"]
        nxt = events[k + 1]["t"] if k + 1 < len(events) else math.inf
        # the response ends at the next disturbance or the next stiffness change
        nxt = min([nxt] + [tr["t_start"] for tr in trans if tr["t_start"] > t])
        ev["mode"] = "transition"
        for seg in segs:
            if seg["t_start"] <= t < seg["t_end"]:
                ev["mode"] = seg["mode"] if t >= seg["t_settled"] else "transition"
        ev.update(_attitude_response(f, t, min(t + s.window_s, nxt - 0.05)))
    # an impact moves the tip: where the tip is tracked, that is the final test
    has_tip = len(f.tip_t) > 10
    return [e for e in events if (e["alpha_peak_rad"] is not None and e["alpha_peak_rad"] >= s.min_alpha_response_rad)
            or (not has_tip and "load" in e["sources"])]


def commanded_impacts(f: Flight, segs: list[dict[str, Any]], trans: list[dict[str, Any]],
                      s: Settings | None = None) -> list[dict[str, Any]]:
    """The simulator's commanded impacts (`Flight.impacts`) and the UAV's response to each.

    The same response as a detected disturbance's (window to the next impact or stiffness
    change, at most `window_s`), at the known time: in a hover experiment this is the paper's
    comparison of the attitude deviation after an impact, flexible against rigid.
    """
    s = s or Settings()
    out: list[dict[str, Any]] = []
    times = [t for t, _ in f.impacts]
    for k, (t, impulse) in enumerate(f.impacts):
        nxt = min([times[k + 1] if k + 1 < len(times) else math.inf]
                  + [tr["t_start"] for tr in trans if tr["t_start"] > t])
        mode = "transition"
        for seg in segs:
            if seg["t_start"] <= t < seg["t_end"]:
                mode = seg["mode"] if t >= seg["t_settled"] else "transition"
        ev: dict[str, Any] = {"t": t, "impulse_n_s": impulse, "mode": mode}
        ev.update(_attitude_response(f, t, min(t + s.window_s, nxt - 0.05)))
        out.append(ev)
    return out


def _attitude_response(f: Flight, t: float, t_stop: float) -> dict[str, Any]:
    out: dict[str, Any] = {"attitude_peak_rad": None, "attitude_t_peak_s": None,
                           "settling_s": None, "alpha_peak_rad": None}
    pre = _window(f.att_t, t - 0.6, t - 0.05)
    post = _window(f.att_t, t, t_stop)
    if pre.sum() < 3 or post.sum() < 3:
        return out
    r0, p0 = float(np.mean(f.roll[pre])), float(np.mean(f.pitch[pre]))
    noise = float(np.std(np.hypot(f.roll[pre] - r0, f.pitch[pre] - p0)))
    tt = f.att_t[post]
    dev = np.hypot(f.roll[post] - r0, f.pitch[post] - p0)
    i = int(np.argmax(dev))
    peak = float(dev[i])
    band = max(0.2 * peak, 3 * noise, 1e-4)
    outside = np.flatnonzero(dev > band)
    settled = outside[-1] + 1 < len(dev) if len(outside) else True
    out.update(attitude_peak_rad=peak, attitude_t_peak_s=float(tt[i] - t),
               settling_s=(float(tt[outside[-1]] - t) if len(outside) else 0.0) if settled else None)
    tip = _window(f.tip_t, t, t_stop)
    tpre = _window(f.tip_t, t - 0.6, t - 0.05)
    if tip.sum() and tpre.sum():
        a0 = np.mean(f.alpha[tpre], axis=0)
        out["alpha_peak_rad"] = float(np.max(np.linalg.norm(f.alpha[tip] - a0, axis=1)))
    return out


# ------------------------------------------------------------------ per segment


def segment_metrics(f: Flight, seg: dict[str, Any], events: list[dict[str, Any]],
                    s: Settings | None = None) -> dict[str, Any]:
    """Attitude, position, alpha and swing numbers over a segment's settled window."""
    s = s or Settings()
    a, b = seg["t_settled"], seg["t_end"]
    out: dict[str, Any] = dict(seg)
    out["t_settled"] = _f(a)
    out["window_s"] = max(0.0, b - a)
    keys = ("attitude_rms_rad", "attitude_peak_rad", "roll_rms_rad", "pitch_rms_rad",
            "position_dev_rms_m", "position_dev_max_m", "alpha_rms_rad", "alpha_ptp_rad",
            "swing_freq_hz", "swing_damping_ratio")
    out.update({k: None for k in keys})
    out["disturbances"] = sum(1 for e in events if a <= e["t"] < b)
    if b - a < s.min_window_s:
        return out
    w = _window(f.att_t, a, b)
    if w.sum() > 3:
        dr = f.roll[w] - np.mean(f.roll[w])
        dp = f.pitch[w] - np.mean(f.pitch[w])
        n = np.hypot(dr, dp)
        out.update(attitude_rms_rad=float(np.sqrt(np.mean(n ** 2))), attitude_peak_rad=float(n.max()),
                   roll_rms_rad=float(np.sqrt(np.mean(dr ** 2))), pitch_rms_rad=float(np.sqrt(np.mean(dp ** 2))))
    w = _window(f.uav_t, a, b)
    if w.sum() > 3:
        d = np.linalg.norm(f.uav_p[w] - np.mean(f.uav_p[w], axis=0), axis=1)
        out.update(position_dev_rms_m=float(np.sqrt(np.mean(d ** 2))), position_dev_max_m=float(d.max()))
    w = _window(f.tip_t, a, b)
    if w.sum() > 10:
        al = f.alpha[w]
        dev = al - np.mean(al, axis=0)
        out["alpha_rms_rad"] = float(np.sqrt(np.mean(np.sum(dev ** 2, axis=1))))
        out["alpha_ptp_rad"] = float(np.max(np.ptp(al, axis=0)))
        axis = int(np.argmax(np.var(al, axis=0)))
        cuts = [a] + [e["t"] for e in events if a < e["t"] < b] + [b]
        fits = []
        for c0, c1 in zip(cuts[:-1], cuts[1:], strict=False):
            ww = _window(f.tip_t, c0 + 0.05, c1 - 0.05)
            if c1 - c0 >= 2.0 and ww.sum() > 20:
                tu, xu = _uniform(f.tip_t[ww], f.alpha[ww, axis])
                fr, z = damped_fit(tu, xu)
                if fr is not None:
                    fits.append((fr, z))
        if fits:
            out["swing_freq_hz"] = float(np.median([x[0] for x in fits]))
            zs = [x[1] for x in fits if x[1] is not None]
            out["swing_damping_ratio"] = float(np.median(zs)) if zs else None
    return out


# ------------------------------------------------------------------ per mission phase

PHASES = ("pick-up", "transit", "release")
# The peak tilts of two flexible transits, one live flight each, differ by up to ~15 % (the UAV's
# and the tip's state when the leg starts): "no more attitude deviation in transit" allows 25 %.
TRANSIT_TOLERANCE = 1.25


def phases(f: Flight) -> list[dict[str, Any]]:
    """The mission's measuring windows, from its markers.

    A window opens at a marker whose text starts with a phase name (`PHASES`), e.g.
    "pick-up (scheduler)", and runs to the next marker (the missions put "end of pick-up
    (scheduler)" there); the word in parentheses is the strategy flown. Per window: the UAV's
    attitude deviation (norm of roll/pitch, RMS and max, about zero: level is the reference in
    transit too), the tip's deflection alpha (RMS of its norm) and the tip's oscillation: the
    RMS of the tip's horizontal position relative to the UAV, around its mean (what the
    examples' Sampler and examples/compare_policies.py call the tip oscillation); and, since a
    rigid link moves the tip with the UAV, the tip's and the UAV's horizontal position in the
    world around their means (`tip_world_rms_m`, `uav_pos_rms_m`).
    """
    out: list[dict[str, Any]] = []
    marks = sorted(f.markers)
    for k, (t, text) in enumerate(marks):
        name = next((ph for ph in PHASES if text.lower().startswith(ph)), None)
        if name is None:
            continue
        end = marks[k + 1][0] if k + 1 < len(marks) else f.duration_s
        strategy = text[text.find("(") + 1:text.rfind(")")].strip() if "(" in text and ")" in text else ""
        row: dict[str, Any] = {"phase": name, "strategy": strategy, "marker": text, "t_start": float(t),
                               "t_end": float(end), "window_s": float(end - t),
                               "sigma_mean": None, "attitude_rms_rad": None, "attitude_max_rad": None,
                               "alpha_rms_rad": None, "tip_swing_rms_m": None, "tip_world_rms_m": None,
                               "uav_pos_rms_m": None}
        w = _window(f.sigma_t, t, end)
        if w.sum():
            row["sigma_mean"] = float(np.mean(f.sigma[w]))
        w = _window(f.att_t, t, end)
        if w.sum() > 3:
            n = np.hypot(f.roll[w], f.pitch[w])
            row.update(attitude_rms_rad=float(np.sqrt(np.mean(n ** 2))), attitude_max_rad=float(n.max()))
        w = _window(f.tip_t, t, end)
        if w.sum() > 3:
            row["alpha_rms_rad"] = float(np.sqrt(np.mean(np.sum(f.alpha[w] ** 2, axis=1))))
            if len(f.uav_t) > 1:
                tt = f.tip_t[w]
                rel = np.stack([f.tip_p[w, i] - np.interp(tt, f.uav_t, f.uav_p[:, i]) for i in (0, 1)], axis=1)
                d = np.linalg.norm(rel - rel.mean(axis=0), axis=1)
                row["tip_swing_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
            xy = f.tip_p[w, :2]
            d = np.linalg.norm(xy - xy.mean(axis=0), axis=1)
            row["tip_world_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
        w = _window(f.uav_t, t, end)
        if w.sum() > 3:
            xy = f.uav_p[w, :2]
            d = np.linalg.norm(xy - xy.mean(axis=0), axis=1)
            row["uav_pos_rms_m"] = float(np.sqrt(np.mean(d ** 2)))
        out.append(row)
    return out


def phase_ratios(rows: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, float | None]]]:
    """`<strategy>_over_flexible` -> phase -> metric: each strategy against flexible only.

    Args:
        rows: from `phases`; a strategy flown more than once is averaged.
    """
    keys = ("attitude_rms_rad", "attitude_max_rad", "alpha_rms_rad", "tip_swing_rms_m", "tip_world_rms_m",
            "uav_pos_rms_m")

    def mean(strategy: str, phase: str, key: str) -> float | None:
        xs = [r[key] for r in rows if r["strategy"] == strategy and r["phase"] == phase and r[key] is not None]
        return float(np.mean(xs)) if xs else None

    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for strategy in sorted({r["strategy"] for r in rows} - {"flexible", ""}):
        out[f"{strategy}_over_flexible"] = {
            ph: {k: _ratio(mean(strategy, ph, k), mean("flexible", ph, k)) for k in keys} for ph in PHASES}
    return out


def claims(m: dict[str, Any]) -> list[dict[str, Any]]:
    """The paper's claims, each with this flight's number and whether it holds here.

    Only the claims this log can speak to are listed (a hover with impacts has no pick-up).

    Args:
        m: what `analyse` computed (transitions, ratios, phase_ratios).
    """
    out: list[dict[str, Any]] = []

    def add(claim: str, metric: str, value: float | None, holds: bool | None) -> None:
        out.append({"claim": claim, "metric": metric, "value": value, "holds": holds})

    done = [t["duration_s"] for t in m["transitions"] if t["duration_s"] is not None]
    if done:
        mean = float(np.mean(done))
        add("a stiffness transition takes ~7.8 s", "transition_mean_s (to 95 %)", mean, 5.0 <= mean <= 12.0)
    r = m["ratios"]
    if r.get("impact_response_rigid_over_flexible") is not None:
        v = r["impact_response_rigid_over_flexible"]
        add("impacts at the tip reach the UAV's attitude more when rigid (commanded impacts)",
            "impact_response_rigid_over_flexible (median peak attitude deviation after each)", v, v > 1.0)
    # Detected disturbances compare like with like only in a hover experiment; in a mission with
    # phase windows they are mostly manoeuvres and contacts of different kinds per mode.
    if r.get("attitude_response_rigid_over_flexible") is not None and not m.get("phases"):
        v = r["attitude_response_rigid_over_flexible"]
        add("impacts at the tip reach the UAV's attitude more when rigid",
            "attitude_response_rigid_over_flexible (median peak after a disturbance)", v, v > 1.0)
    for strategy, by in m.get("phase_ratios", {}).items():
        name = strategy.removesuffix("_over_flexible")
        pick = by.get("pick-up", {}).get("tip_swing_rms_m")
        if pick is not None:
            add(f"{name}: less tip oscillation at pick-up than flexible only",
                f"phase_ratios.{strategy}.pick-up.tip_swing_rms_m", pick, pick < 1.0)
        world = by.get("pick-up", {}).get("tip_world_rms_m")
        if world is not None:  # the rigid tip moves with the UAV: smaller gain in the world frame
            add(f"{name}: less tip oscillation at pick-up than flexible only, tip in the world frame",
                f"phase_ratios.{strategy}.pick-up.tip_world_rms_m", world, world < 1.0)
        # the peak: the RMS over the leg also depends on how long the goto takes to settle
        transit = by.get("transit", {}).get("attitude_max_rad")
        if transit is not None:
            add(f"{name}: no more UAV attitude deviation (peak tilt) in transit than flexible only "
                f"(within {round(100 * (TRANSIT_TOLERANCE - 1))} %: both fly the transit flexible)",
                f"phase_ratios.{strategy}.transit.attitude_max_rad", transit, transit <= TRANSIT_TOLERANCE)
    return out


def _mode_mean(rows: list[dict[str, Any]], key: str) -> float | None:
    vals = [(r[key], r["window_s"]) for r in rows if r.get(key) is not None]
    if not vals:
        return None
    total = sum(w for _, w in vals)
    return float(sum(v * w for v, w in vals) / total) if total > 0 else float(np.mean([v for v, _ in vals]))


def _median(xs: list[Any]) -> float | None:
    vals = [x for x in xs if x is not None]
    return float(np.median(vals)) if vals else None


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    return _f(a / b)


def analyse(f: Flight, s: Settings | None = None) -> dict[str, Any]:
    """Everything in `metrics.json`: transitions, segments, disturbances, per-mode means, ratios."""
    s = s or Settings()
    trans = transitions(f, s)
    segs = segments(f, trans, s)
    events = disturbances(f, segs, trans, s)
    impacts = commanded_impacts(f, segs, trans, s)
    rows = [segment_metrics(f, seg, events, s) for seg in segs]
    keys = ("attitude_rms_rad", "attitude_peak_rad", "position_dev_rms_m", "position_dev_max_m",
            "alpha_rms_rad", "alpha_ptp_rad", "swing_freq_hz", "swing_damping_ratio")
    modes: dict[str, dict[str, Any]] = {}
    for mode in ("flexible", "rigid"):
        mrows = [r for r in rows if r["mode"] == mode]
        evs = [e for e in events if e["mode"] == mode and e["attitude_peak_rad"] is not None]
        settle = [e["settling_s"] for e in evs if e["settling_s"] is not None]
        modes[mode] = {
            "segments": len(mrows), "time_s": float(sum(r["window_s"] for r in mrows)),
            **{k: _mode_mean(mrows, k) for k in keys},
            "disturbances": len(evs),
            "attitude_response_rad": float(np.median([e["attitude_peak_rad"] for e in evs])) if evs else None,
            "settling_s": float(np.median(settle)) if settle else None,
            "impacts": len([e for e in impacts if e["mode"] == mode]),
            "impact_response_rad": _median([e["attitude_peak_rad"] for e in impacts if e["mode"] == mode]),
        }
    fx, rg = modes["flexible"], modes["rigid"]
    ratios = {
        "attitude_response_rigid_over_flexible": _ratio(rg["attitude_response_rad"], fx["attitude_response_rad"]),
        "impact_response_rigid_over_flexible": _ratio(rg["impact_response_rad"], fx["impact_response_rad"]),
        "attitude_rms_rigid_over_flexible": _ratio(rg["attitude_rms_rad"], fx["attitude_rms_rad"]),
        "position_dev_rigid_over_flexible": _ratio(rg["position_dev_rms_m"], fx["position_dev_rms_m"]),
        "alpha_rms_rigid_over_flexible": _ratio(rg["alpha_rms_rad"], fx["alpha_rms_rad"]),
        "alpha_ptp_rigid_over_flexible": _ratio(rg["alpha_ptp_rad"], fx["alpha_ptp_rad"]),
        "swing_freq_rigid_over_flexible": _ratio(rg["swing_freq_hz"], fx["swing_freq_hz"]),
    }
    done = [tr["duration_s"] for tr in trans if tr["duration_s"] is not None]
    phase_rows = phases(f)
    out = {
        "t0": f.t0,
        "duration_s": f.duration_s,
        "fit_method": fit_method(),
        "transitions": trans,
        "transition_mean_s": float(np.mean(done)) if done else None,
        "segments": rows,
        "disturbances": events,
        "impacts": impacts,
        "modes": modes,
        "ratios": ratios,
        "markers": [{"t": t, "text": text} for t, text in f.markers],
        "phases": phase_rows,
        "phase_ratios": phase_ratios(phase_rows),
    }
    out["claims"] = claims(out)
    return out


def clean(value: Any) -> Any:
    """JSON-ready copy: numpy scalars to floats, non-finite to None."""
    if isinstance(value, dict):
        return {k: clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [clean(v) for v in value]
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return _f(value)
    return value
