"""Run a scenario many times over a grid of policies and conditions; summarise with intervals.

    groundstation sweep examples/sweep_pickplace.toml            # ./sweep_pickplace.sweep/
    groundstation sweep SPEC.toml -o out/ --csv                  # also runs.csv
    groundstation sweep SPEC.toml --workers 2                    # a local Dask cluster
    groundstation sweep SPEC.toml --dask tcp://10.0.0.5:8786     # a lab's Dask cluster

The spec (TOML) names the scenario and the axes; each axis is a value, a list or a range:

    scenario = "pickplace"        # pickplace | hover_impacts | fans (headless, no sockets)
    [axes]
    policy = ["flexible", "rigid", "combined", "scheduler"]
    payload_kg = [0.5, 1.0, 2.0]                   # the box, kg
    gust_scale = {start = 0.5, stop = 2.0, num = 3}  # num values, both ends included
    blow_scale = 1.0                               # times the seed's blow at the tip
    transition_s = 7.8                             # the VSL's full transition, s
    seed = {start = 0, stop = 100}                 # stop excluded, step 1 (or step = ...)
    [axes.scheduler]                               # [scheduler] settings: scheduler runs only
    attitude_on_rad = [0.06, 0.10, 0.14]
    swing_on_j_per_kg = [0.1, 0.25, 0.4]

Runs are the product of the axes (the seed fastest), stepped N at once as numpy arrays
(`--serial`: one FullModel per run, the reference). The output folder gets:

    runs.parquet (runs.csv)   one row per run: its index, its axes, every metric
    summary.csv               per cell (every axis but the seed): mean, 95 % bootstrap interval
    boxes.png, pareto.png     box plots per policy; the Pareto front of the cell means
    index.html                all of it on one page
    parts/, plan.json         finished batches, to resume: a sweep interrupted (Ctrl-C, a lost
                              machine) and started again with the same spec and folder goes on
                              from where it stopped

Progress (runs done, runs/s, time left) goes to stderr. docs/sweep.md has the details, the
cost of a sweep and how to run one on a cluster.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

HELP = "many headless runs over a grid of policies and conditions (Parquet, intervals, plots)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("spec", metavar="SPEC.toml", help="the sweep's spec (see above)")
    p.add_argument("-o", "--out", metavar="DIR",
                   help="output folder (default: SPEC's name with .sweep, in the current folder)")
    p.add_argument("--csv", action="store_true", help="also write runs.csv")
    p.add_argument("--batch", type=int, metavar="N",
                   help="runs stepped together (default: the spec's `batch`, else 5000; bigger batches "
                        "amortise numpy's per-call cost)")
    p.add_argument("--restart", action="store_true",
                   help="discard the folder's finished batches of this spec and start over")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--dask", metavar="tcp://HOST:8786", help="send the batches to this Dask scheduler")
    where.add_argument("--workers", type=int, metavar="N", help="a local Dask cluster of N processes")
    p.add_argument("--serial", action="store_true",
                   help="the plain path: one FullModel per run (the reference; ~15x slower)")
    p.add_argument("--no-plots", action="store_true", help="no PNGs (the rest as usual)")
    p.add_argument("--progress", choices=["auto", "on", "off"], default="on",
                   help="progress bar on stderr (auto: on a terminal only)")


def main(args: argparse.Namespace) -> int:
    from groundstation.sweep import runner, summary
    from groundstation.sweep import spec as spec_mod

    try:
        spec = spec_mod.load(args.spec)
        if args.batch is not None:
            if not 1 <= args.batch <= 100_000:
                raise spec_mod.SpecError(f"--batch: must be in 1..100000, got {args.batch}")
            spec.batch = args.batch
    except spec_mod.SpecError as exc:
        print(f"groundstation sweep: {exc}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print("groundstation sweep: --workers: must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(Path(args.spec).stem + ".sweep")
    vectorised = not args.serial
    try:
        if args.dask or args.workers:
            from groundstation.sweep.dask_backend import dask_executor

            executor = dask_executor(args.dask, args.workers, vectorised)
        else:
            executor = runner.local_executor(vectorised)
        show = args.progress == "on" or (args.progress == "auto" and sys.stderr.isatty())
        bar = runner.Progress(len(spec.runs()), enabled=show)
        t0 = time.monotonic()
        rows = runner.run_sweep(spec, out, executor=executor, restart=args.restart, progress=bar)
        wall = time.monotonic() - t0
        files = [f.name for f in runner.write_results(out, rows, spec, args.csv)]
        cs = summary.cells(rows, spec)
        design = summary.cells(rows, spec, summary.design_axes(spec))
        files.append(summary.write_summary(out, cs, spec).name)
        figs = [] if args.no_plots else summary.plots(out, rows, design, spec)
        index = summary.write_index(out, rows, cs, spec, figs, wall, files, design)
    except (runner.SweepError, spec_mod.SpecError) as exc:
        print(f"groundstation sweep: {exc}", file=sys.stderr)
        return 2
    computed = bar.done - bar.start_done
    print(f"{len(rows)} runs ({computed} computed now, {len(rows) - computed} from earlier part files) in "
          f"{wall:.1f} s wall ({computed / wall if wall > 0 else 0:.1f} runs/s); {len(cs)} cells")
    x, y = summary.PARETO[spec.scenario]
    print(f"Pareto front ({x} against {y}; per policy and setting, over every condition and seed):")
    for i in summary.pareto(design, x, y):
        c = design[i]
        print(f"  {summary.cell_name(c, spec)}: {x} {c[x]:.4g} [{c[x + '_lo']:.4g}, {c[x + '_hi']:.4g}], "
              f"{y} {c[y]:.4g} [{c[y + '_lo']:.4g}, {c[y + '_hi']:.4g}]")
    print(f"wrote {index}")
    return 0
