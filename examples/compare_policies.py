"""Flexible only, rigid only, operator-combined and the scheduler on the pick-and-place scenario.

Headless and reproducible: a thin call of `groundstation sweep` (groundstation/sweep/, docs/sweep.md)
with the four policies and seeds 0..N-1 at the paper's conditions. Each run is the simulator's
`FullModel` flown through the pick-and-place with the scheduler's pure `StiffnessPolicy`
deciding (exactly the decisions the ground station makes), no sockets; the sweep steps the runs
together as numpy arrays (`--serial`: one FullModel per run, the same numbers to 1e-9). Produces
the table of docs/comparison.md:

    python examples/compare_policies.py              # 5 seeds per strategy
    python examples/compare_policies.py --seeds 10 --csv runs.csv

The scenario (VSL standalone, as the paper's): hover at A, descend so the tip enters the box,
align for 5 s while the pilot nudges the position and the tip touches the box (small random
impulses), lift the 2 kg box, fly 3 m to B, descend; the box's edge hits the case (a 2-3 N s
blow at the tip, the paper's LiCAS collision test), release. A random gust (fans) blows
throughout. Each seed draws the nudges, the contacts and the gust.

The VSL is modelled as a sigma ramp at 1/7.8 per second (the paper's measured transition); a
strategy that waits for the link (combined, scheduler) waits for the measured sigma.
For more seeds, payloads, gusts, blows or scheduler thresholds: `groundstation sweep`
with a spec such as examples/sweep_pickplace.toml.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.sweep import runner, spec  # noqa: E402

STRATEGIES = ("flexible", "rigid", "combined", "scheduler")


@dataclass
class Run:
    strategy: str
    seed: int
    tip_osc_pickup_m: float  # RMS of the tip's horizontal motion relative to the UAV, at pick-up
    alpha_rms_pickup_deg: float
    tilt_rms_transit_deg: float  # UAV attitude deviation in transit
    tilt_max_transit_deg: float
    tilt_max_upset_deg: float  # UAV attitude after a blow at the tip over the release point
    tilt_rms_upset_deg: float  # ... RMS over the 8 s after it
    task_time_s: float
    switches: int


def compare(seeds: int, serial: bool = False) -> list[Run]:
    """The sweep of the four strategies x `seeds` seeds (in this process, nothing written)."""
    sp = spec.parse({"scenario": "pickplace", "axes": {"policy": list(STRATEGIES),
                                                       "seed": {"start": 0, "stop": seeds}}})
    rows = runner.run_sweep(sp, None, executor=runner.local_executor(not serial), progress=False)
    fields = [f for f in Run.__dataclass_fields__ if f not in ("strategy", "seed", "switches")]
    crashed = [r for r in rows if r["crashed"]]
    if crashed:  # none at the paper's conditions; the table is of the runs that finished
        which = ", ".join(f"{r['policy']} seed {r['seed']}" for r in crashed)
        print(f"({len(crashed)} runs crashed and are left out: {which})")
    return [Run(r["policy"], r["seed"], *(r[f] for f in fields), int(r["switches"]))
            for r in rows if not r["crashed"]]


def table(runs: list[Run]) -> str:
    def cell(xs: list[float], nd: int) -> str:
        return f"{statistics.mean(xs):.{nd}f} ± {statistics.pstdev(xs):.{nd}f}"

    lines = ["| strategy | tip oscillation at pick-up, RMS (mm) | tip alpha at pick-up, RMS (deg) | "
             "UAV attitude deviation in transit, RMS / max (deg) | UAV tilt for 8 s after a blow at "
             "release, RMS / max (deg) | task time (s) | switches |",
             "|---|---|---|---|---|---|---|"]
    for s in STRATEGIES:
        rs = [r for r in runs if r.strategy == s]
        lines.append(
            f"| {s} | {cell([1000 * r.tip_osc_pickup_m for r in rs], 1)} | "
            f"{cell([r.alpha_rms_pickup_deg for r in rs], 2)} | "
            f"{cell([r.tilt_rms_transit_deg for r in rs], 2)} / {cell([r.tilt_max_transit_deg for r in rs], 1)} | "
            f"{cell([r.tilt_rms_upset_deg for r in rs], 2)} / {cell([r.tilt_max_upset_deg for r in rs], 1)} | "
            f"{cell([r.task_time_s for r in rs], 1)} | {cell([float(r.switches) for r in rs], 1)} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="seeds per strategy (default 5)")
    ap.add_argument("--csv", help="also write every run to this CSV")
    ap.add_argument("--serial", action="store_true", help="one FullModel per run (the reference path)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    runs = compare(args.seeds, args.serial)
    print(table(runs))
    print(f"\n{len(runs)} runs ({args.seeds} seeds x {len(STRATEGIES)} strategies) in "
          f"{time.perf_counter() - t0:.1f} s wall; mean ± population std over seeds")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(Run.__dataclass_fields__))
            for r in runs:
                w.writerow([getattr(r, k) for k in Run.__dataclass_fields__])
    return 0


if __name__ == "__main__":
    sys.exit(main())
