"""The flight report: a log's time series, the paper's figures, HTML, metrics and CSV tables.

`write_report(path, out_dir)` turns a log (read with `recording.reader.LogReader`) into the
paper's figures (PNG, matplotlib Agg), `report.html`, `metrics.json` and CSV tables
(`analysis.py` has the definitions).
"""

from __future__ import annotations

import csv
import html
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.devices.frames import alpha_from_vector
from groundstation.recording.export import flatten
from groundstation.recording.reader import LogError, LogReader, ProgressFn
from groundstation.report import analysis

# ------------------------------------------------------------------ log -> Flight


REPORT_TOPICS = ("vsl/state", "vehicle/attitude", "vehicle/pose", "vehicle/local_position",
                 "tip/state", "mocap/tip", "marker", "cmd/sim")


def _open(path: Path, strict: bool, progress: ProgressFn | None, salvage: bool,
          topic_map: str | None) -> LogReader:
    """Our MCAP's reader; a ROS bag's (`ros/bag_in.py`, the same records) for a bag."""
    if topic_map is None and not path.is_dir() and path.suffix != ".bag":
        return LogReader(path, strict, progress, salvage)
    from groundstation.ros.bag_in import open_log

    reader: LogReader = open_log(path, strict, salvage, progress, topic_map)
    return reader


def load_flight(reader: LogReader) -> analysis.Flight:
    """The report's time series from a log (times from its first message)."""
    cols: dict[str, list[Any]] = {k: [] for k in REPORT_TOPICS}
    first_ns: int | None = None
    for rec in reader.messages():
        if first_ns is None:
            first_ns = rec.log_ns
        if rec.topic in cols:
            try:
                d = rec.json()
            except ValueError:
                raise LogError(f"{reader.path}: message on {rec.topic} at log time "
                               f"{rec.log_ns / 1e9:.3f} is not valid JSON") from None
            if isinstance(d, dict):  # anything else is not one of our messages
                cols[rec.topic].append((rec.log_ns, d))
    if first_ns is None:
        where = reader.truncated or f"{reader.path}"
        raise LogError(f"{where}: no messages in the log")
    t0 = first_ns / 1e9

    def num(v: Any) -> float:
        return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan

    def vec(d: Any, key: str, n: int) -> list[float]:
        v = d.get(key) if isinstance(d, dict) else None
        if not isinstance(v, list) or len(v) != n:
            return [math.nan] * n
        return [num(x) for x in v]

    def times(rows: list[Any]) -> np.ndarray:
        """Each series on its source's clock (`t`: regular, so derivatives are clean), moved
        onto the log's clock by the median offset (so the series line up); reception times
        where a message has no usable `t`."""
        log_t = np.array([(r[0] - first_ns) / 1e9 for r in rows], dtype=float)
        src = np.array([num(r[1].get("t")) if isinstance(r[1], dict) else math.nan for r in rows],
                       dtype=float)
        if len(rows) < 2 or not np.all(np.isfinite(src)) or np.any(np.diff(src) < 0):
            return log_t
        offset = float(np.median(log_t - src))
        aligned = src + offset
        # a source clock that drifts from ours by more than a second is not to be trusted
        return aligned if np.max(np.abs(aligned - log_t)) < 1.0 else log_t

    f = analysis.Flight(t0=t0)
    vs = cols["vsl/state"]
    if vs:
        f.sigma_t = times(vs)
        f.sigma = np.array([num(d.get("sigma")) for _, d in vs])
        f.sigma_target = np.array([num(d.get("sigma_target")) for _, d in vs])
        f.load_n = np.array([num(d.get("load_n")) for _, d in vs])
    att = cols["vehicle/attitude"]
    if att:
        f.att_t = times(att)
        f.roll = np.array([num(d.get("roll")) for _, d in att])
        f.pitch = np.array([num(d.get("pitch")) for _, d in att])
        f.yaw = np.array([num(d.get("yaw")) for _, d in att])
    pose = cols["vehicle/pose"]
    if pose:
        f.uav_t = times(pose)
        f.uav_p = np.array([vec(d, "position", 3) for _, d in pose]).reshape(-1, 3)
    elif cols["vehicle/local_position"]:
        lp = cols["vehicle/local_position"]
        f.uav_t = times(lp)
        f.uav_p = np.array([[num(d.get("x")), num(d.get("y")), num(d.get("z"))] for _, d in lp])
    tip = cols["tip/state"]
    if tip:
        f.tip_t = times(tip)
        f.tip_p = np.array([vec(d, "position", 3) for _, d in tip]).reshape(-1, 3)
        f.alpha = np.array([vec(d, "alpha", 2) for _, d in tip]).reshape(-1, 2)
    elif cols["mocap/tip"] and len(f.uav_t):
        mt = cols["mocap/tip"]
        f.tip_t = times(mt)
        f.tip_p = np.array([vec(d, "p", 3) for _, d in mt]).reshape(-1, 3)
        f.alpha = alpha_from_positions(f.tip_t, f.tip_p, f.uav_t, f.uav_p, f.att_t, f.yaw)
    f.markers = [((ns - first_ns) / 1e9, str(d.get("text", ""))) for ns, d in cols["marker"]
                 if isinstance(d, dict)]
    for ns, d in cols["cmd/sim"]:
        args = d.get("args") if isinstance(d.get("args"), dict) else {}
        imp = args.get("impulse") if isinstance(args, dict) else None
        if d.get("cmd") == "impact" and isinstance(imp, list) and imp:
            f.impacts.append(((ns - first_ns) / 1e9, [num(x) for x in imp]))
    for name in ("sigma_t", "att_t", "uav_t", "tip_t"):  # drop rows with non-finite values
        _drop_nonfinite(f, name)
    return f


def alpha_from_positions(tip_t: np.ndarray, tip_p: np.ndarray, uav_t: np.ndarray, uav_p: np.ndarray,
                         att_t: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """alpha from the tip and UAV positions and the heading (docs/frames.md)."""
    up = np.column_stack([np.interp(tip_t, uav_t, uav_p[:, j]) for j in range(3)])
    psi = np.interp(tip_t, att_t, np.unwrap(yaw)) if len(att_t) else np.zeros(len(tip_t))
    d = tip_p - up
    ax, ay = alpha_from_vector((d[:, 0], d[:, 1], d[:, 2]), psi, atan2=np.arctan2, cos=np.cos, sin=np.sin)
    return np.column_stack([ax, ay])


_SERIES = {
    "sigma_t": ("sigma", "sigma_target", "load_n"),
    "att_t": ("roll", "pitch", "yaw"),
    "uav_t": ("uav_p",),
    "tip_t": ("tip_p", "alpha"),
}


def _drop_nonfinite(f: analysis.Flight, tname: str) -> None:
    t = getattr(f, tname)
    if not len(t):
        return
    ok = np.isfinite(t)
    for name in _SERIES[tname]:
        if name == "load_n":
            continue  # a missing load cell reading must not drop the sigma sample
        v = getattr(f, name)
        ok &= np.isfinite(v) if v.ndim == 1 else np.all(np.isfinite(v), axis=1)
    order = np.argsort(t[ok], kind="stable")
    setattr(f, tname, t[ok][order])
    for name in _SERIES[tname]:
        setattr(f, name, getattr(f, name)[ok][order])


# ------------------------------------------------------------------ figures

FLEX_COLOR, RIGID_COLOR, TRANS_COLOR = "#4c72b0", "#c44e52", "#9b59b6"


def _bands(ax: Any, metrics: dict[str, Any]) -> None:
    """Flexible (blue) and rigid (red) backgrounds; transitions lighter."""
    for seg in metrics["segments"]:
        color = RIGID_COLOR if seg["mode"] == "rigid" else FLEX_COLOR if seg["mode"] == "flexible" else None
        if color is None:
            continue
        settled = seg["t_settled"] if seg["t_settled"] is not None else seg["t_end"]
        if settled > seg["t_start"]:
            ax.axvspan(seg["t_start"], settled, color=TRANS_COLOR, alpha=0.12, lw=0)
        ax.axvspan(settled, seg["t_end"], color=color, alpha=0.18, lw=0)
    for ev in metrics["disturbances"]:
        ax.axvline(ev["t"], color="k", lw=0.6, ls=":", alpha=0.6)
    for mk in metrics["markers"]:
        if not mk["text"].startswith("phase: "):  # phases are in the HTML's list; events are drawn
            ax.axvline(mk["t"], color="#2ca02c", lw=0.8, ls="--", alpha=0.8)


def _band_legend(fig: Any, metrics: dict[str, Any]) -> None:
    """The key to the backgrounds and vertical lines, once per figure, above the plots."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles: list[Any] = [Patch(color=FLEX_COLOR, alpha=0.35, label="flexible (settled)"),
               Patch(color=RIGID_COLOR, alpha=0.35, label="rigid (settled)"),
               Patch(color=TRANS_COLOR, alpha=0.25, label="transition")]
    if metrics["disturbances"]:
        handles.append(Line2D([], [], color="k", lw=0.8, ls=":", label="detected disturbance"))
    if any(not m["text"].startswith("phase: ") for m in metrics["markers"]):
        handles.append(Line2D([], [], color="#2ca02c", lw=0.8, ls="--", label="operator marker (impact, phase window)"))
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, 1.0))


def _marker_labels(ax: Any, metrics: dict[str, Any]) -> None:
    """Short names of the operator markers along the top of `ax` (not the phase announcements)."""
    import matplotlib.transforms as mtransforms

    trans = mtransforms.blended_transform_factory(ax.transData, ax.transAxes)
    for mk in metrics["markers"]:
        if mk["text"].startswith(("phase: ", "end of ")):
            continue
        ax.text(mk["t"], 0.98, " " + mk["text"][:28], transform=trans, rotation=90, va="top", ha="right",
                fontsize=6, color="#2ca02c")


def _min_span(ax: Any, span: float) -> None:
    """At least `span` of range on the y axis, so sensor noise is not drawn as motion."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = (lo + hi) / 2
        ax.set_ylim(mid - span / 2, mid + span / 2)


def figures(f: analysis.Flight, metrics: dict[str, Any], out: Path) -> list[tuple[str, str]]:
    """Write the PNGs; returns (file name, caption) for each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[str, str]] = []

    def save(fig: Any, name: str, caption: str) -> None:
        _band_legend(fig, metrics)
        fig.tight_layout(rect=(0, 0, 1, 0.94 if fig.get_figheight() < 5 else 0.965))
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        made.append((name, caption))

    if len(f.uav_t) or len(f.tip_t):
        fig, axes = plt.subplots(3, 1, figsize=(11, 7.5), sharex=True)
        for j, (ax, lab) in enumerate(zip(axes, "xyz", strict=False)):
            if len(f.uav_t):
                ax.plot(f.uav_t, f.uav_p[:, j], color="k", lw=1.0, label="UAV")
            if len(f.tip_t):
                ax.plot(f.tip_t, f.tip_p[:, j], color="#ff7f0e", lw=1.0, label="VSL tip")
            ax.set_ylabel(f"{lab} (m)")
            _min_span(ax, 0.2)
            _bands(ax, metrics)
        axes[0].legend(loc="upper right")
        _marker_labels(axes[0], metrics)
        axes[-1].set_xlabel("time (s)")
        save(fig, "positions.png", "UAV and VSL tip positions (ENU); blue flexible, red rigid, "
                                   "violet transition; dotted: detected disturbances; green dashed: "
                                   "operator markers (impacts, pick-up / transit / release windows)")
    if len(f.att_t):
        fig, ax = plt.subplots(figsize=(11, 3.8))
        ax.plot(f.att_t, np.degrees(f.roll), lw=0.9, label="roll")
        ax.plot(f.att_t, np.degrees(f.pitch), lw=0.9, label="pitch")
        ax.set_ylabel("attitude (deg)")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper right")
        _min_span(ax, 2.0)
        _bands(ax, metrics)
        _marker_labels(ax, metrics)
        save(fig, "attitude.png", "UAV attitude (FLU roll, pitch): an impact reaches it when the link is rigid")
    if len(f.tip_t):
        fig, ax = plt.subplots(figsize=(11, 3.8))
        ax.plot(f.tip_t, np.degrees(f.alpha[:, 0]), lw=0.9, label="alpha_x")
        ax.plot(f.tip_t, np.degrees(f.alpha[:, 1]), lw=0.9, label="alpha_y")
        ax.set_ylabel("tip deflection (deg)")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper right")
        _bands(ax, metrics)
        save(fig, "alpha.png", "VSL tip deflection alpha (link angle from the vertical, heading frame; "
                               "when rigid it follows the UAV's attitude)")
    if len(f.sigma_t):
        fig, ax = plt.subplots(figsize=(11, 3.8))
        ax.plot(f.sigma_t, f.sigma_target, color="k", lw=1.2, ls="--", label="target")
        ax.plot(f.sigma_t, f.sigma, color="#d62728", lw=1.2, label="measured")
        for tr in metrics["transitions"]:
            ax.axvline(tr["t_start"], color="grey", lw=0.8)
            if tr["t_end"] is not None:
                ax.axvline(tr["t_end"], color="grey", lw=0.8, ls=":")
                ax.annotate(f"{tr['duration_s']:.1f} s", (tr["t_start"], 0.5), xytext=(3, 0),
                            textcoords="offset points", fontsize=8)
        ax.set_ylim(-0.05, 1.1)
        _bands(ax, metrics)
        ax.set_ylabel("sigma")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper right")
        save(fig, "sigma.png", "Stiffness sigma: target and measured; each transition's start "
                               "(solid) and 95 % (dotted) with its duration")
        if np.any(np.isfinite(f.load_n)):
            fig, ax = plt.subplots(figsize=(11, 3.2))
            ax.plot(f.sigma_t, f.load_n, color="#8c564b", lw=0.9)
            ax.set_ylabel("load cell (N)")
            ax.set_xlabel("time (s)")
            _bands(ax, metrics)
            save(fig, "load.png", "Load cell between the frame and the VSL")
    events = [e for e in metrics["disturbances"] if e["attitude_peak_rad"] is not None][:12]
    if events and len(f.att_t):
        cols = min(4, len(events))
        rows = (len(events) + cols - 1) // cols
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False, sharey=True)
        for ax, ev in zip(axes.flat, events, strict=False):
            t = ev["t"]
            color = RIGID_COLOR if ev["mode"] == "rigid" else FLEX_COLOR if ev["mode"] == "flexible" else TRANS_COLOR
            # the same window as the metric: until the next disturbance or stiffness change
            later = [e["t"] for e in metrics["disturbances"] if e["t"] > t]
            later += [tr["t_start"] for tr in metrics["transitions"] if tr["t_start"] > t]
            w = (f.att_t >= t - 1.0) & (f.att_t < min([t + 5.0] + later))
            pre = (f.att_t >= t - 0.6) & (f.att_t < t - 0.05)
            r0 = float(np.mean(f.roll[pre])) if pre.any() else 0.0
            p0 = float(np.mean(f.pitch[pre])) if pre.any() else 0.0
            dev = np.degrees(np.hypot(f.roll[w] - r0, f.pitch[w] - p0))
            ax.plot(f.att_t[w] - t, dev, color=color, lw=1.0)
            ax.axvline(0.0, color="k", lw=0.6, ls=":")
            ax.set_title(f"{t:.1f} s, {ev['mode']}", fontsize=9, color=color)
            ax.tick_params(labelsize=8)
        for ax in list(axes.flat)[len(events):]:
            ax.set_visible(False)
        for ax in axes[:, 0]:
            ax.set_ylabel("attitude dev. (deg)", fontsize=8)
        for ax in axes[-1, :]:
            ax.set_xlabel("s after the disturbance", fontsize=8)
        save(fig, "disturbances.png", "UAV attitude deviation (roll/pitch norm, from its pre-impact mean) "
                                      "after each detected disturbance; blue flexible, red rigid")
    return made


# ------------------------------------------------------------------ outputs


def _fmt(v: Any, unit: str = "") -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if unit == "deg":
            return f"{math.degrees(v):.2f}"
        return f"{v:.3g}"
    return html.escape(str(v))


SEGMENT_COLUMNS = ["mode", "sigma_target", "t_start", "t_settled", "t_end", "window_s", "attitude_rms_rad",
                   "attitude_peak_rad", "roll_rms_rad", "pitch_rms_rad", "position_dev_rms_m",
                   "position_dev_max_m", "alpha_rms_rad", "alpha_ptp_rad", "swing_freq_hz",
                   "swing_damping_ratio", "disturbances"]
TRANSITION_COLUMNS = ["from", "to", "sigma_from", "sigma_to", "t_start", "duration_s", "rise_10_90_s",
                      "t_end", "complete"]
PHASE_COLUMNS = ["phase", "strategy", "t_start", "t_end", "window_s", "sigma_mean", "attitude_rms_rad",
                 "attitude_max_rad", "alpha_rms_rad", "tip_swing_rms_m", "tip_world_rms_m", "uav_pos_rms_m"]
DISTURBANCE_COLUMNS = ["t", "mode", "sources", "alpha_acc_rad_s2", "attitude_peak_rad",
                       "attitude_t_peak_s", "settling_s", "alpha_peak_rad"]


def _csv(path: Path, columns: list[str], rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r.get(c) is None else "+".join(r[c]) if isinstance(r.get(c), list)
                        else r.get(c) for c in columns])


def _table(columns: list[str], rows: list[dict[str, Any]]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{_fmt('+'.join(r[c]) if isinstance(r.get(c), list) else r.get(c))}</td>"
                         for c in columns) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _html(log: Path, metrics: dict[str, Any], figs: list[tuple[str, str]], note: str | None) -> str:
    ratios = "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>"
                     for k, v in metrics["ratios"].items())
    modes = _table(["mode", "time_s", "attitude_rms_rad", "attitude_response_rad", "settling_s",
                    "position_dev_rms_m", "alpha_rms_rad", "alpha_ptp_rad", "swing_freq_hz",
                    "swing_damping_ratio", "disturbances"],
                   [{"mode": k, **v} for k, v in metrics["modes"].items()])
    imgs = "".join(f'<figure><img src="{html.escape(n)}" alt="{html.escape(c)}"><figcaption>'
                   f"{html.escape(c)}</figcaption></figure>" for n, c in figs)
    markers = "".join(f"<li>{m['t']:.1f} s: {html.escape(m['text'])}</li>" for m in metrics["markers"])
    claims = "".join(
        f"<tr><td style='text-align:left'>{html.escape(c['claim'])}</td><td style='text-align:left'>"
        f"{html.escape(c['metric'])}</td><td>{_fmt(c['value'])}</td>"
        f"<td>{'yes' if c['holds'] else 'no' if c['holds'] is not None else '–'}</td></tr>"
        for c in metrics.get("claims", []))
    claims_html = ("<h2>The paper's claims, in numbers</h2><table><tr><th>claim</th><th>metric</th>"
                   f"<th>value</th><th>holds here</th></tr>{claims}</table>") if claims else ""
    impacts_html = ("<h2>Impacts commanded to the simulator</h2>"
                    + _table(["t", "mode", "impulse_n_s", "attitude_peak_rad", "attitude_t_peak_s", "settling_s",
                              "alpha_peak_rad"],
                             [{**e, "impulse_n_s": " ".join(f"{x:g}" for x in e["impulse_n_s"] if x is not None)}
                              for e in metrics["impacts"]])) if metrics.get("impacts") else ""
    phase_html = (f"<h2>Mission phases (from the markers)</h2>{_table(PHASE_COLUMNS, metrics['phases'])}"
                  if metrics.get("phases") else "")
    warn = f'<p class="warn">{html.escape(note)}</p>' if note else ""
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(metrics["t0"]))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Flight report: {html.escape(log.name)}</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}}table{{border-collapse:collapse;
margin:1em 0;font-size:90%}}td,th{{border:1px solid #ccc;padding:3px 7px;text-align:right}}
th{{background:#f3f3f3}}img{{max-width:100%}}.warn{{color:#a33}}figcaption{{color:#555}}</style>
</head><body>
<h1>Flight report</h1>
<p><b>{html.escape(str(log))}</b>, started {started}, {metrics['duration_s']:.1f} s.
Transitions: {len(metrics['transitions'])} (mean {_fmt(metrics['transition_mean_s'])} s);
disturbances: {len(metrics['disturbances'])}.</p>{warn}
{claims_html}{phase_html}
<h2>Rigid / flexible</h2><table>{ratios}</table>{modes}
{imgs}
<h2>Transitions</h2>{_table(TRANSITION_COLUMNS, metrics['transitions'])}
<h2>Segments</h2>{_table(SEGMENT_COLUMNS, metrics['segments'])}
{impacts_html}<h2>Disturbances (detected)</h2>{_table(DISTURBANCE_COLUMNS, metrics['disturbances'])}
<h2>Markers</h2><ul>{markers}</ul>
<p>Angles in rad, times in s from the start of the log. Definitions: docs/recording.md.</p>
</body></html>
"""


def write_report(log: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, strict: bool = False,
                 progress: ProgressFn | None = None, figures_too: bool = True,
                 salvage: bool = False, topic_map: str | None = None) -> dict[str, Any]:
    """Analyse a log and write `metrics.json`, the CSV tables, the PNGs and `report.html`.

    Args:
        log: the `.mcap` file.
        out_dir: created if missing.
        strict: a truncated log is an error (default: use what is there and say so).
        progress: called with (bytes read, file size).
        figures_too: False skips the PNGs (the numbers only).
        salvage: use a file cut inside a record up to the cut.
        topic_map: for a ROS bag (`.bag`, or a ROS 2 bag folder), its `--topic-map` file.
    """
    path = Path(log)
    out = Path(out_dir)
    reader = _open(path, strict, progress, salvage, topic_map)
    flight = load_flight(reader)
    metrics = analysis.clean(analysis.analyse(flight))
    metrics["log"] = str(path)
    metrics["truncated"] = reader.truncated
    metrics["metadata"] = reader.metadata.get("groundstation", {})
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"{out}: cannot create the output directory: {exc.strerror}") from None
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2), encoding="utf-8")
    _metrics_csv(out / "metrics.csv", metrics)
    _csv(out / "transitions.csv", TRANSITION_COLUMNS, metrics["transitions"])
    _csv(out / "segments.csv", SEGMENT_COLUMNS, metrics["segments"])
    _csv(out / "disturbances.csv", DISTURBANCE_COLUMNS, metrics["disturbances"])
    if metrics.get("phases"):
        _csv(out / "phases.csv", PHASE_COLUMNS, metrics["phases"])
    figs = figures(flight, metrics, out) if figures_too else []
    (out / "report.html").write_text(_html(path, metrics, figs, reader.truncated), encoding="utf-8")
    return metrics


def _metrics_csv(path: Path, metrics: dict[str, Any]) -> None:
    """`metrics.csv`: the headline numbers of `metrics.json` as `metric,value` rows (per-mode
    means, the rigid/flexible ratios, durations, the fit method), for a spreadsheet."""
    keys = ("duration_s", "transition_mean_s", "fit_method", "modes", "ratios")
    flat = flatten({k: metrics.get(k) for k in keys})
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["metric", "value"])
        for k, v in flat.items():
            w.writerow([k, "" if v is None else v])
