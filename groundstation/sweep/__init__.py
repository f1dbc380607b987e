"""Stiffness policies studied at scale: `groundstation sweep SPEC.toml` (docs/sweep.md).

- `scenarios`: the headless scenarios (programs), the per-run reference path (`Flight`).
- `vector`: the same programs for N runs at once on `sim.batch.BatchModel`, policies on arrays.
- `spec`: the sweep's TOML spec, its axes and the runs they expand to.
- `runner`: batches, part files (resume), the progress bar, local or Dask execution.
- `summary`: per-cell means with bootstrap intervals, box plots, the Pareto front, index.html.
"""
