"""Running a sweep: batches, part files (resume), the progress bar, in-process or on Dask.

The runs (spec order) are cut into batches of `spec.batch` consecutive indices; batch b holds
runs [b * batch, (b + 1) * batch). A finished batch is written as `parts/part-<b>.parquet`
(to a temporary name, then renamed: a part file is whole or absent), so an interrupted sweep
started again with the same spec and output folder runs only the batches that have no part
file. The gatherer (this process) is the only writer: on Dask a batch lost with its worker is
computed again elsewhere and written once, when its result arrives.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from groundstation.sweep import scenarios as sc
from groundstation.sweep.spec import Spec, SpecError
from groundstation.sweep.vector import run_batch

PART_GLOB = "part-*.parquet"


class SweepError(RuntimeError):
    """The sweep cannot go on (a missing extra, another sweep's folder, a lost cluster)."""


def row_columns(spec: Spec) -> list[str]:
    """The columns of a row: the run's index, its axes, its metrics."""
    return (["run", "scenario", "policy", "seed", "payload_kg", "gust_scale", "blow_scale", "transition_s"]
            + [f"scheduler.{k}" for k in spec.scheduler_axes] + list(sc.METRICS[spec.scenario]))


def compute_batch(first: int, runs: Sequence[sc.RunParams], sched_keys: Sequence[str],
                  vectorised: bool = True, on_done: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """The rows of runs `first`, `first + 1`, ... (what a worker computes).

    Args:
        on_done: told how many of these runs have finished, now and then (a progress bar).
    """
    metrics = run_batch(runs, on_done) if vectorised else sc.run_serial(list(runs))
    rows = []
    for k, (p, m) in enumerate(zip(runs, metrics, strict=True)):
        sched = dict(p.scheduler)
        row: dict[str, Any] = {"run": first + k, "scenario": p.scenario, "policy": p.policy, "seed": p.seed,
                               "payload_kg": p.payload_kg, "gust_scale": p.gust_scale,
                               "blow_scale": p.blow_scale, "transition_s": p.transition_s}
        for key in sched_keys:
            row[f"scheduler.{key}"] = float(sched[key]) if key in sched else math.nan
        row.update(m)
        rows.append(row)
    return rows


def _pyarrow() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise SweepError("writing a sweep's results needs pyarrow: pip install 'groundstation[sweep]'") from None
    return pa, pq


def write_rows(path: Path, rows: list[dict[str, Any]], columns: list[str]) -> None:
    """Rows as a Parquet file, atomically (a temporary file renamed)."""
    pa, pq = _pyarrow()
    table = pa.table({c: [r[c] for r in rows] for c in columns})
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def read_rows(path: Path) -> list[dict[str, Any]]:
    _, pq = _pyarrow()
    return list(pq.read_table(path).to_pylist())


class Progress:
    """`runs done/total, runs/s, time left` on a stream (stderr), redrawn in place on a terminal."""

    def __init__(self, total: int, done: int = 0, stream: IO[str] | None = None, enabled: bool = True) -> None:
        self.total, self.done, self.start_done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.t0 = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = 0.0
        self.partial = 0  # runs finished in the batch being computed here (not yet written)

    def rate(self) -> float:
        dt = time.monotonic() - self.t0
        return (self.done + self.partial - self.start_done) / dt if dt > 0 else 0.0

    def line(self) -> str:
        rate = self.rate()
        done = self.done + self.partial
        left = (self.total - done) / rate if rate > 0 else math.inf
        width = 30
        filled = int(width * done / self.total) if self.total else width
        eta = "--:--" if not math.isfinite(left) else f"{int(left) // 60:d}:{int(left) % 60:02d}"
        return (f"sweep [{'#' * filled}{'.' * (width - filled)}] {done}/{self.total} runs  "
                f"{rate:.1f} runs/s  {eta} left")

    def update(self, n: int) -> None:
        """`n` more runs written."""
        self.done += n
        self.partial = 0
        self._draw()

    def in_batch(self, k: int) -> None:
        """`k` runs of the batch in progress have finished (shown, not counted as written)."""
        self.partial = k
        self._draw(final=False)

    def _draw(self, final: bool = True) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            self.stream.write("\r" + self.line())
        elif now - self._last >= 1.0 or (final and self.done >= self.total):
            self.stream.write(self.line() + "\n")
            self._last = now
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class Plan:
    """A sweep's runs cut into batches."""

    spec: Spec
    runs: list[sc.RunParams]

    @property
    def batches(self) -> int:
        return math.ceil(len(self.runs) / self.spec.batch)

    def batch(self, b: int) -> tuple[int, list[sc.RunParams]]:
        first = b * self.spec.batch
        return first, self.runs[first:first + self.spec.batch]


def _prepare(out: Path, spec: Spec, n: int, restart: bool) -> Path:
    parts = out / "parts"
    plan_file = out / "plan.json"
    plan = {"digest": spec.digest(), "runs": n, "batch": spec.batch, "scenario": spec.scenario}
    if plan_file.exists() and not restart:
        try:
            old = json.loads(plan_file.read_text())
        except (OSError, ValueError):
            old = {}
        if old.get("digest") != plan["digest"]:
            raise SweepError(f"{out} holds another sweep's results (its spec differs): choose another "
                             "--out, or --restart to discard them")
    if restart and parts.exists():
        shutil.rmtree(parts)
    parts.mkdir(parents=True, exist_ok=True)
    plan_file.write_text(json.dumps(plan, indent=1) + "\n")
    return parts


def part_path(parts: Path, b: int) -> Path:
    return parts / f"part-{b:06d}.parquet"


def done_batches(parts: Path, plan: Plan) -> set[int]:
    """The batches that have a whole part file (right rows, right indices)."""
    done = set()
    for b in range(plan.batches):
        p = part_path(parts, b)
        if not p.exists():
            continue
        first, runs = plan.batch(b)
        try:
            _, pq = _pyarrow()
            idx = pq.read_table(p, columns=["run"]).column("run").to_pylist()
        except Exception:  # noqa: BLE001 - an unreadable part is computed again
            continue
        if idx == list(range(first, first + len(runs))):
            done.add(b)
    return done


# (plan, pending batches, progress bar) -> (batch, rows) as they finish
Executor = Callable[[Plan, list[int], Progress], Iterator[tuple[int, list[dict[str, Any]]]]]


def local_executor(vectorised: bool = True) -> Executor:
    """Batches one after the other in this process (the bar follows the runs inside a batch)."""
    def run(plan: Plan, pending: list[int], bar: Progress) -> Iterator[tuple[int, list[dict[str, Any]]]]:
        keys = list(plan.spec.scheduler_axes)
        for b in pending:
            first, runs = plan.batch(b)
            yield b, compute_batch(first, runs, keys, vectorised, bar.in_batch)
    return run


def run_sweep(spec: Spec, out: str | Path | None = None, *, executor: Executor | None = None,
              restart: bool = False, progress: Progress | bool = True,
              max_batches: int | None = None) -> list[dict[str, Any]]:
    """Every run of `spec`; its rows in run order.

    Args:
        spec: the sweep.
        out: output folder for the part files (resume); None: nothing written, nothing resumed.
        executor: where the batches run (default: this process, vectorised).
        restart: discard the part files of an earlier run of this sweep.
        progress: a `Progress`, True for one on stderr, False for none.
        max_batches: stop after computing this many batches (tests: an interrupted sweep).
    """
    runs = spec.runs()
    if not runs:
        raise SpecError("the axes give no runs")
    plan = Plan(spec, runs)
    columns = row_columns(spec)
    executor = executor or local_executor()
    results: dict[int, list[dict[str, Any]]] = {}
    parts: Path | None = None
    done: set[int] = set()
    if out is not None:
        parts = _prepare(Path(out), spec, len(runs), restart)
        done = done_batches(parts, plan)
    pending = [b for b in range(plan.batches) if b not in done]
    already = sum(len(plan.batch(b)[1]) for b in done)
    bar = progress if isinstance(progress, Progress) else Progress(len(runs), already, enabled=bool(progress))
    bar.done = bar.start_done = already
    computed = 0
    try:
        for b, rows in executor(plan, pending, bar):
            if b in results or b in done:
                continue  # a batch delivered twice (a retried task): written once
            first, batch_runs = plan.batch(b)
            if [r["run"] for r in rows] != list(range(first, first + len(batch_runs))):
                raise SweepError(f"batch {b} came back with the wrong runs")
            if parts is not None:
                write_rows(part_path(parts, b), rows, columns)
            else:
                results[b] = rows
            done.add(b)
            bar.update(len(rows))
            computed += 1
            if max_batches is not None and computed >= max_batches:
                break
    finally:
        bar.close()
    if max_batches is not None and len(done) < plan.batches:
        return []
    if parts is not None:
        rows_all: list[dict[str, Any]] = []
        for b in range(plan.batches):
            rows_all += read_rows(part_path(parts, b))
    else:
        rows_all = [r for b in range(plan.batches) for r in results[b]]
    if [r["run"] for r in rows_all] != list(range(len(runs))):
        raise SweepError("the part files do not hold every run exactly once")
    return rows_all


def write_results(out: Path, rows: list[dict[str, Any]], spec: Spec, csv_too: bool = False) -> list[Path]:
    """`runs.parquet` (and `runs.csv`) in `out`: one row per run."""
    columns = row_columns(spec)
    files = [out / "runs.parquet"]
    write_rows(files[0], rows, columns)
    if csv_too:
        import csv

        files.append(out / "runs.csv")
        with open(files[1], "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(columns)
            for r in rows:
                w.writerow([r[c] for c in columns])
    return files
