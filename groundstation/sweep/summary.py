"""A sweep's summary: per cell (every axis but the seed) the mean of each metric with a 95 %
bootstrap interval, box plots per policy, the Pareto front, and an HTML index (the flight
report's style, groundstation/report/report.py)."""

from __future__ import annotations

import csv
import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.sweep import scenarios as sc
from groundstation.sweep.spec import Spec

BOOT = 2000  # bootstrap resamples
BOOT_SEED = 20261224
# the Pareto front's two metrics per scenario: (x, y), both smaller-is-better
PARETO = {"pickplace": ("tip_osc_pickup_m", "tilt_rms_transit_deg"),
          "hover_impacts": ("tip_swing_rms_m", "tilt_rms_deg"),
          "fans": ("tip_swing_rms_m", "tilt_rms_deg")}


def bootstrap_mean(x: np.ndarray, rng: np.random.Generator, n_boot: int = BOOT) -> tuple[float, float, float]:
    """(mean, low, high): the 95 % percentile bootstrap interval of the mean (of the finite
    values: a crashed run's metrics are NaN)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    m = float(x.mean())
    if x.size == 1:
        return m, m, m
    idx = rng.integers(0, x.size, size=(n_boot, x.size))
    means = x[idx].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return m, float(lo), float(hi)


def design_axes(spec: Spec) -> list[str]:
    """What a lab chooses (the policy, the scheduler's settings), not the conditions it meets."""
    return ["policy"] + [f"scheduler.{k}" for k in spec.scheduler_axes]


def cells(rows: Sequence[dict[str, Any]], spec: Spec, keys: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """One entry per cell: its axes, `n` (runs), and per metric mean / lo / hi.

    Args:
        keys: the axes that make a cell (default: every axis but the seed); `design_axes(spec)`
            pools the conditions (payload, gust, blow, transition) with the seeds.
    """
    keys = list(keys) if keys is not None else spec.cell_axes()
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        k = tuple("" if isinstance(r[c], float) and math.isnan(r[c]) else r[c] for c in keys)
        groups.setdefault(k, []).append(r)
    rng = np.random.default_rng(BOOT_SEED)
    out = []
    for k, rs in groups.items():
        c: dict[str, Any] = dict(zip(keys, k, strict=True))
        c["n"] = len(rs)
        for m in sc.METRICS[spec.scenario]:
            mean, lo, hi = bootstrap_mean(np.array([r[m] for r in rs]), rng)
            c[m], c[f"{m}_lo"], c[f"{m}_hi"] = mean, lo, hi
        out.append(c)
    return out


def pareto(cs: Sequence[dict[str, Any]], x: str, y: str) -> list[int]:
    """Indices of the cells no other cell beats in both `x` and `y` (smaller is better), by x."""
    front = []
    ok = [c for c in cs if math.isfinite(c[x]) and math.isfinite(c[y])]
    for i, a in enumerate(cs):
        if a not in ok:
            continue
        dominated = any((b[x] <= a[x] and b[y] <= a[y]) and (b[x] < a[x] or b[y] < a[y]) for b in ok)
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: cs[i][x])


def cell_name(c: dict[str, Any], spec: Spec) -> str:
    """A cell's axes that vary in this sweep, as `policy payload_kg=1 ...`."""
    parts = [str(c["policy"])]
    for k in spec.cell_axes()[1:]:
        if k not in c:
            continue
        short = k.removeprefix("scheduler.")
        varies = (len(spec.scheduler_axes.get(short, [])) > 1 if k.startswith("scheduler.")
                  else len(spec.axes.get(k, [])) > 1)
        if varies and c[k] != "":
            parts.append(f"{short}={c[k]:g}")
    return " ".join(parts)


def write_summary(out: Path, cs: list[dict[str, Any]], spec: Spec) -> Path:
    path = out / "summary.csv"
    cols = list(cs[0]) if cs else []
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for c in cs:
            w.writerow([c[k] for k in cols])
    return path


def _fmt(v: float, nd: int = 3) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{nd}g}"


def plots(out: Path, rows: Sequence[dict[str, Any]], cs: list[dict[str, Any]], spec: Spec) -> list[tuple[str, str]]:
    """boxes.png (every metric, a box per policy) and pareto.png (`cs`: the design cells);
    [(file, caption)]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metrics = [m for m in sc.METRICS[spec.scenario] if m not in ("switches", "crashed")]
    policies = [p for p in sc.POLICIES if any(r["policy"] == p for r in rows)]
    cols = 3
    nrow = math.ceil(len(metrics) / cols)
    fig, axs = plt.subplots(nrow, cols, figsize=(11, 3.0 * nrow), squeeze=False)
    for ax, m in zip(axs.ravel(), metrics, strict=False):
        data = [[r[m] for r in rows if r["policy"] == p and math.isfinite(r[m])] or [math.nan] for p in policies]
        ax.boxplot(data, showfliers=False)
        ax.set_xticks(range(1, len(policies) + 1), policies, fontsize=8)
        ax.set_title(m, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axs.ravel()[len(metrics):]:
        ax.axis("off")
    fig.suptitle(f"{spec.scenario}: every run, per policy ({len(rows)} runs)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "boxes.png", dpi=70)
    plt.close(fig)
    x, y = PARETO[spec.scenario]
    front = pareto(cs, x, y)
    fig, (ax, zx) = plt.subplots(1, 2, figsize=(12, 5.0))
    colors = dict(zip(sc.POLICIES, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=True))

    def draw(a: Any, pts_of: Sequence[str], label: bool) -> None:
        for p in pts_of:
            pts = [c for c in cs if c["policy"] == p]
            a.errorbar([c[x] for c in pts], [c[y] for c in pts],
                       xerr=[[c[x] - c[f"{x}_lo"] for c in pts], [c[f"{x}_hi"] - c[x] for c in pts]],
                       yerr=[[c[y] - c[f"{y}_lo"] for c in pts], [c[f"{y}_hi"] - c[y] for c in pts]],
                       fmt="o", ms=4, lw=0.6, alpha=0.7, color=colors[p], label=p)
            if label:
                for c in pts:
                    name = cell_name(c, spec).removeprefix(p).strip()
                    name = name.replace("attitude_on_rad=", "a=").replace("swing_on_j_per_kg=", "s=")
                    if name:
                        a.annotate(name, (c[x], c[y]), fontsize=6, xytext=(3, 2), textcoords="offset points")
        a.set_xlabel(f"{x} (mean, 95 % interval)")
        a.set_ylabel(f"{y} (mean, 95 % interval)")
        a.grid(alpha=0.3)

    draw(ax, policies, False)
    fx, fy = [cs[i][x] for i in front], [cs[i][y] for i in front]
    ax.step(fx, fy, where="post", color="k", lw=1, label="Pareto front")
    ax.legend(fontsize=8)
    ax.set_title(f"{spec.scenario}: {len(cs)} policies/settings, each over all its conditions and seeds;"
                 " smaller is better", fontsize=9)
    near = [p for p in ("combined", "scheduler") if p in policies]
    if near:
        draw(zx, near, True)
        zf = [i for i in front if cs[i]["policy"] in near]
        zx.plot([cs[i][x] for i in zf], [cs[i][y] for i in zf], "k-", lw=1)
        zx.set_title("zoom: combined and the scheduler's settings (front in black)", fontsize=9)
    else:
        zx.axis("off")
    fig.tight_layout()
    fig.savefig(out / "pareto.png", dpi=70)
    plt.close(fig)
    return [("boxes.png", "Every run's metrics, one box per policy (whiskers 1.5 IQR, outliers hidden)"),
            ("pareto.png", f"Mean {x} against mean {y} per policy and scheduler setting (over every "
                           "condition and seed), 95 % intervals, the Pareto front in black")]


def write_index(out: Path, rows: Sequence[dict[str, Any]], cs: list[dict[str, Any]], spec: Spec,
                figs: list[tuple[str, str]], wall_s: float | None, files: list[str],
                design: list[dict[str, Any]] | None = None) -> Path:
    """index.html: what ran, the front (of the `design` cells), the figures, every cell."""
    metrics = list(sc.METRICS[spec.scenario])
    x, y = PARETO[spec.scenario]
    design = design if design is not None else cells(rows, spec, design_axes(spec))
    front = pareto(design, x, y)

    def table(idx: Sequence[int], cs: list[dict[str, Any]] = cs) -> str:
        head = "<tr><th>cell</th><th>runs</th>" + "".join(f"<th>{html.escape(m)}</th>" for m in metrics) + "</tr>"
        body = []
        for i in idx:
            c = cs[i]
            tds = "".join(f"<td>{_fmt(c[m])} [{_fmt(c[m + '_lo'])}, {_fmt(c[m + '_hi'])}]</td>" for m in metrics)
            body.append(f"<tr><td style='text-align:left'>{html.escape(cell_name(c, spec))}</td>"
                        f"<td>{c['n']}</td>{tds}</tr>")
        return f"<table>{head}{''.join(body)}</table>"

    imgs = "".join(f'<figure><img src="{html.escape(n)}" alt="{html.escape(c)}"><figcaption>'
                   f"{html.escape(c)}</figcaption></figure>" for n, c in figs)
    axes = "".join(f"<li>{html.escape(k)}: {html.escape(', '.join(map(str, v[:12])))}"
                   f"{' ...' if len(v) > 12 else ''} ({len(v)})</li>" for k, v in spec.axes.items())
    axes += "".join(f"<li>scheduler.{html.escape(k)}: {html.escape(', '.join(map(str, v)))}</li>"
                    for k, v in spec.scheduler_axes.items())
    links = "".join(f'<li><a href="{html.escape(f)}">{html.escape(f)}</a></li>' for f in files)
    wall = f", {wall_s:.1f} s wall" if wall_s is not None else ""
    doc = "".join(f"<li><b>{html.escape(m)}</b>: {html.escape(sc.METRIC_DOC.get(m, ''))}</li>" for m in metrics)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Sweep: {html.escape(spec.title or spec.scenario)}</title>
<style>body{{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}}table{{border-collapse:collapse;
margin:1em 0;font-size:90%}}td,th{{border:1px solid #ccc;padding:3px 7px;text-align:right}}
th{{background:#f3f3f3}}img{{max-width:100%}}.warn{{color:#a33}}figcaption{{color:#555}}</style>
</head><body>
<h1>Sweep: {html.escape(spec.title or spec.scenario)}</h1>
<p>Scenario <b>{html.escape(spec.scenario)}</b>, {len(rows)} runs in {len(cs)} cells{wall}.
Each cell's value is the mean over its seeds, with its 95 % bootstrap interval
({BOOT} resamples, seeded).</p>
<h2>Axes</h2><ul>{axes}</ul>
<h2>Pareto front ({html.escape(x)} against {html.escape(y)})</h2>
<p>Per policy and scheduler setting, over every condition and seed of the sweep.</p>{table(front, design)}
<h2>Every policy and setting</h2>{table(range(len(design)), design)}
{imgs}
<h2>Every cell</h2>{table(range(len(cs)))}
<h2>Metrics</h2><ul>{doc}</ul>
<h2>Files</h2><ul>{links}</ul>
<p>Made by <code>groundstation sweep</code> (docs/sweep.md).</p>
</body></html>
"""
    path = out / "index.html"
    path.write_text(page)
    return path
