"""The sweep on a real Dask cluster: a `dask scheduler` and two `dask worker` processes on
loopback; one worker is killed (SIGKILL) while it computes a batch. Its batch is computed again
on the other worker and the rows are exactly the in-process sweep's rows (none lost, none twice),
and within 1e-9 of the plain per-run path's."""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from groundstation.sweep import runner
from groundstation.sweep.scenarios import Flight, RunParams
from groundstation.sweep.spec import parse
from tests.support.ports import free_tcp_port
from tests.support.waiting import wait_until

distributed = pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

pytestmark = pytest.mark.slow

SPEC = {"scenario": "hover_impacts", "batch": 2,
        "axes": {"policy": ["flexible", "rigid", "scheduler"], "seed": {"start": 0, "stop": 8}}}


@pytest.fixture
def cluster() -> Iterator[tuple[str, dict[str, subprocess.Popen[bytes]]]]:
    if shutil.which("dask") is None:
        pytest.skip("no `dask` command (pip install 'groundstation[sweep]')")
    port = free_tcp_port()
    addr = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    procs: dict[str, subprocess.Popen[bytes]] = {}
    try:
        procs["scheduler"] = subprocess.Popen(
            ["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        for name in ("w1", "w2"):
            # --no-nanny: the worker is this process (a nanny would restart a killed worker)
            procs[name] = subprocess.Popen(
                ["dask", "worker", addr, "--name", name, "--nthreads", "1", "--no-nanny", "--no-dashboard",
                 "--host", "127.0.0.1"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        with distributed.Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield addr, procs
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


class KillOnFirst(runner.Progress):
    """A progress bar that, on the first batch gathered, kills worker w1 while it computes."""

    def __init__(self, total: int, addr: str, proc: subprocess.Popen[bytes]) -> None:
        super().__init__(total, stream=io.StringIO())
        self.addr, self.proc = addr, proc
        self.killed_busy: bool | None = None

    def update(self, n: int) -> None:
        super().update(n)
        if self.killed_busy is not None:
            return
        with distributed.Client(self.addr, timeout=30) as c:
            w1 = next(a for a, w in c.scheduler_info()["workers"].items() if w["name"] == "w1")

            def busy() -> bool:
                return bool(c.processing(workers=[w1]).get(w1))

            wait_until(busy, timeout_s=30, what="worker w1 computing a batch")
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=30)
            self.killed_busy = True


def test_killed_worker_costs_only_its_batch(cluster: tuple[str, dict[str, subprocess.Popen[bytes]]],
                                            tmp_path: Path) -> None:
    from groundstation.sweep.dask_backend import dask_executor

    addr, procs = cluster
    sp = parse(SPEC)
    n = len(sp.runs())
    want = runner.run_sweep(sp, None, progress=False)  # in this process
    bar = KillOnFirst(n, addr, procs["w1"])
    got = runner.run_sweep(sp, tmp_path / "out", executor=dask_executor(addr), progress=bar)
    assert bar.killed_busy is True and procs["w1"].returncode == -signal.SIGKILL
    assert bar.done == n
    assert got == want  # exactly: every run once, in order, the same numbers
    parts = sorted(p.name for p in (tmp_path / "out" / "parts").iterdir())
    assert parts == [f"part-{b:06d}.parquet" for b in range(n // 2)]
    for r in got[::5]:
        ref = Flight(RunParams("hover_impacts", r["policy"], r["seed"])).fly()
        assert r["tilt_rms_deg"] == pytest.approx(ref["tilt_rms_deg"], abs=1e-9)
    # the same sweep again on what is left of the cluster: everything is resumed, nothing sent
    bar2 = runner.Progress(n, stream=io.StringIO())
    assert runner.run_sweep(sp, tmp_path / "out", executor=dask_executor(addr), progress=bar2) == want
    assert bar2.start_done == n


def test_local_cluster_workers_and_unreachable_scheduler(tmp_path: Path) -> None:
    from groundstation.sweep.dask_backend import dask_executor

    sp = parse({**SPEC, "axes": {"policy": ["rigid", "scheduler"], "seed": {"start": 0, "stop": 3}}})
    want = runner.run_sweep(sp, None, progress=False)
    assert runner.run_sweep(sp, None, executor=dask_executor(workers=2), progress=False) == want
    port = free_tcp_port()  # nobody listens there
    with pytest.raises(runner.SweepError, match="cannot reach the Dask scheduler"):
        runner.run_sweep(sp, None, executor=dask_executor(f"tcp://127.0.0.1:{port}", connect_timeout_s=2),
                         progress=False)
