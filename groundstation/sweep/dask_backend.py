"""The sweep's batches on a Dask distributed cluster (`--dask ADDRESS`, or `--workers N` local).

Each pending batch is one task (`runner.compute_batch`), gathered as it completes; the gatherer
writes its part file, so the progress bar and the resume are the local ones. A worker lost
mid-batch costs that batch only: the scheduler computes it again on another worker (up to
`distributed.scheduler.allowed-failures` times), and a batch is written once, when its first
result arrives. Needs the `sweep` extra (`pip install 'groundstation[sweep]'`) here and on the
workers, with the same groundstation version.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Iterator
from typing import Any

from groundstation.sweep.runner import Executor, Plan, Progress, SweepError, compute_batch


def dask_executor(address: str | None = None, workers: int | None = None, vectorised: bool = True,
                  connect_timeout_s: float = 20.0) -> Executor:
    """An executor on the cluster at `address` (tcp://HOST:8786), or on a local cluster of
    `workers` processes (one thread each) started for the sweep and closed after it."""
    try:
        import dask
        import distributed
    except ImportError:
        raise SweepError("--dask and --workers need dask[distributed]: pip install 'groundstation[sweep]'") from None

    def run(plan: Plan, pending: list[int], bar: Progress) -> Iterator[tuple[int, list[dict[str, Any]]]]:
        if not pending:
            return
        # the cluster's own INFO lines (workers joining, leaving) would bury the progress bar
        logging.getLogger("distributed").setLevel(max(logging.WARNING, logging.getLogger().level))
        cluster: Any = None
        try:
            if address is None:
                # its diagnostics page on a free loopback port (None still means :8787); no
                # statistical profiler in the workers: its thread takes the GIL every 10 ms from a
                # batch that is one long Python loop (on a loaded machine that costs up to 2x)
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    cluster = distributed.LocalCluster(n_workers=workers or 1, threads_per_worker=1,
                                                       processes=True, dashboard_address="127.0.0.1:0",
                                                       host="127.0.0.1")
                client = distributed.Client(cluster)
            else:
                client = distributed.Client(address, timeout=connect_timeout_s)
        except (OSError, TimeoutError) as exc:
            if cluster is not None:
                cluster.close()
            raise SweepError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        try:
            token = uuid.uuid4().hex[:8]
            keys = list(plan.spec.scheduler_axes)
            futures = []
            for b in pending:
                first, runs = plan.batch(b)
                futures.append(client.submit(compute_batch, first, runs, keys, vectorised,
                                             key=f"sweep-{plan.spec.digest()}-{token}-{b:06d}", pure=False))
            batch_of = {f.key: b for f, b in zip(futures, pending, strict=True)}
            for fut in distributed.as_completed(futures):
                b = batch_of[fut.key]
                try:
                    rows = fut.result()
                except distributed.KilledWorker as exc:
                    raise SweepError(f"batch {b} killed every worker it ran on ({exc}); the part files "
                                     "written so far are kept: run the sweep again to resume") from None
                yield b, rows
                fut.release()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()

    return run

