"""`groundstation sweep`: the spec, the runner (part files, resume), the summary, the command."""

from __future__ import annotations

import io
import math
from pathlib import Path

import pytest

from groundstation.cli import build_parser, main
from groundstation.sweep import runner, summary
from groundstation.sweep import spec as spec_mod
from groundstation.sweep.scenarios import Flight, RunParams
from groundstation.sweep.spec import SpecError, parse

pytest.importorskip("pyarrow")


def _small(**axes: object) -> dict[str, object]:
    base: dict[str, object] = {"policy": ["flexible", "scheduler"], "seed": {"start": 0, "stop": 3}}
    base.update(axes)
    return {"scenario": "hover_impacts", "batch": 2, "axes": base}


# ------------------------------------------------------------------ the spec


def test_spec_expands_axes_in_order() -> None:
    sp = parse({"scenario": "pickplace", "axes": {
        "policy": ["rigid", "scheduler"], "payload_kg": {"start": 0.0, "stop": 2.0, "num": 3},
        "seed": {"start": 0, "stop": 4, "step": 2}, "scheduler": {"attitude_on_rad": [0.08, 0.12]}}})
    runs = sp.runs()
    # rigid: 3 payloads x 2 seeds; scheduler: 2 thresholds x 3 x 2 (its axes only multiply its runs)
    assert len(runs) == 6 + 12
    assert [r.payload_kg for r in runs[:6]] == [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]
    assert [r.seed for r in runs[:2]] == [0, 2]  # the seed varies fastest
    assert runs[0].scheduler == () and dict(runs[6].scheduler) == {"attitude_on_rad": 0.08}
    assert dict(runs[-1].scheduler) == {"attitude_on_rad": 0.12}
    assert sp.digest() != parse({"axes": {"policy": ["rigid"]}}).digest()


@pytest.mark.parametrize(("data", "message"), [
    ({"axes": {"payload": [1.0]}}, r"axes\.payload: unknown axis \(did you mean 'payload_kg'\?\)"),
    ({"axis": {}}, r"unknown key 'axis' \(did you mean 'axes'\?\)"),
    ({"scenario": "pick"}, r"scenario: unknown scenario 'pick'"),
    ({"axes": {"seed": {"start": 5, "stop": 5}}}, r"axes\.seed: empty range"),
    ({"axes": {"gust_scale": {"start": 0, "stop": 1, "step": 0}}}, r"axes\.gust_scale\.step: must be a number > 0"),
    ({"axes": {"gust_scale": {"start": 0, "stop": 1, "num": 0}}}, r"axes\.gust_scale\.num: must be an integer >= 1"),
    ({"axes": {"gust_scale": {"start": 0, "end": 1}}}, r"axes\.gust_scale: unknown range key 'end'"),
    ({"axes": {"payload_kg": [30.0]}}, r"axes\.payload_kg: 30\.0 is out of range"),
    ({"axes": {"policy": ["stiff"]}}, r"axes\.policy: unknown policy 'stiff'"),
    ({"axes": {"seed": [1.5]}}, r"axes\.seed: must be integers >= 0"),
    ({"axes": {"seed": [1, 1]}}, r"axes\.seed: a value is listed twice"),
    ({"axes": {"transition_s": []}}, r"axes\.transition_s: an empty list"),
    ({"axes": {"scheduler": {"attitude_on": [0.1]}}}, r"axes\.scheduler\.attitude_on: not a setting.*attitude_on_rad"),
    ({"axes": {"scheduler": {"attitude_on_rad": [0.02]}}}, r"axes\.scheduler: .*attitude_off_rad"),
    ({"batch": 0}, r"batch: must be an integer"),
])
def test_bad_spec_names_the_key(data: dict[str, object], message: str) -> None:
    with pytest.raises(SpecError, match=message):
        parse(data)


def test_spec_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("scenario = \n")
    with pytest.raises(SpecError, match="bad.toml: not valid TOML"):
        spec_mod.load(bad)
    with pytest.raises(SpecError, match="cannot read"):
        spec_mod.load(tmp_path / "absent.toml")
    bad.write_text("[axes]\ngust = [1.0]\n")
    with pytest.raises(SpecError, match=r"bad.toml: axes\.gust: unknown axis"):
        spec_mod.load(bad)


def test_example_spec_is_ten_thousand_runs() -> None:
    sp = spec_mod.load(Path(__file__).resolve().parents[2] / "examples" / "sweep_pickplace.toml")
    assert len(sp.runs()) == 10_000


# ------------------------------------------------------------------ the runner


def test_rows_equal_the_plain_path_and_resume(tmp_path: Path) -> None:
    sp = parse(_small())
    want = runner.run_sweep(sp, None, executor=runner.local_executor(vectorised=False), progress=False)
    # the plain path is Flight itself
    assert want[4]["tilt_rms_deg"] == Flight(RunParams("hover_impacts", "scheduler", 1)).fly()["tilt_rms_deg"]
    out = tmp_path / "out"
    # interrupted after one batch: one part file, no rows
    assert runner.run_sweep(sp, out, progress=False, max_batches=1) == []
    assert sorted(p.name for p in (out / "parts").iterdir()) == ["part-000000.parquet"]
    bar = runner.Progress(6, stream=io.StringIO())
    rows = runner.run_sweep(sp, out, progress=bar)
    assert bar.start_done == 2 and bar.done == 6  # resumed: only the 4 runs left were computed
    assert [r["run"] for r in rows] == list(range(6))
    for a, b in zip(rows, want, strict=True):
        assert a["policy"] == b["policy"] and a["seed"] == b["seed"]
        for k in ("tilt_rms_deg", "tilt_max_deg", "alpha_rms_deg", "tip_swing_rms_m", "switches"):
            assert a[k] == pytest.approx(b[k], abs=1e-9)
    # a finished sweep run again computes nothing
    bar = runner.Progress(6, stream=io.StringIO())
    assert runner.run_sweep(sp, out, progress=bar) == rows and bar.start_done == 6
    # another spec in the same folder is refused, --restart discards
    other = parse(_small(gust_scale=[0.5]))
    with pytest.raises(runner.SweepError, match="another sweep"):
        runner.run_sweep(other, out, progress=False)
    assert len(runner.run_sweep(other, out, progress=False, restart=True)) == 6


def test_progress_line() -> None:
    s = io.StringIO()
    bar = runner.Progress(100, stream=s)
    bar.t0 -= 2.0
    bar.update(50)
    line = s.getvalue()
    assert "50/100 runs" in line and "runs/s" in line and "left" in line
    assert float(line.split("runs  ")[1].split(" runs/s")[0]) == pytest.approx(25.0, rel=0.2)


# ------------------------------------------------------------------ the summary


def test_bootstrap_interval() -> None:
    import numpy as np

    rng = np.random.default_rng(1)
    x = rng.normal(10.0, 2.0, 400)
    m, lo, hi = summary.bootstrap_mean(x, np.random.default_rng(0))
    assert lo < m < hi and m == pytest.approx(x.mean())
    # about 1.96 standard errors each side
    assert (hi - lo) / 2 == pytest.approx(1.96 * x.std() / math.sqrt(x.size), rel=0.15)
    assert summary.bootstrap_mean(x, np.random.default_rng(0)) == (m, lo, hi)  # seeded
    _, lo10, hi10 = summary.bootstrap_mean(x[:10], np.random.default_rng(0))
    assert hi10 - lo10 > hi - lo


def test_pareto_front() -> None:
    cs = [{"a": 1.0, "b": 5.0}, {"a": 2.0, "b": 2.0}, {"a": 3.0, "b": 3.0}, {"a": 4.0, "b": 1.0},
          {"a": 2.0, "b": 2.0}]
    assert summary.pareto(cs, "a", "b") == [0, 1, 4, 3]  # (3, 3) is beaten by (2, 2)


# ------------------------------------------------------------------ the command


def test_command_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "pickplace"\nbatch = 3\n[axes]\npolicy = ["flexible", "combined"]\n'
                    'payload_kg = [1.0]\nseed = {start = 0, stop = 2}\n')
    out = tmp_path / "o"
    assert main(["sweep", str(spec), "-o", str(out), "--csv"]) == 0
    cap = capsys.readouterr()
    assert "4 runs" in cap.out and "Pareto front" in cap.out and "runs/s" in cap.err
    t = pq.read_table(out / "runs.parquet").to_pylist()
    assert [r["run"] for r in t] == [0, 1, 2, 3]
    assert t[2]["tip_osc_pickup_m"] == pytest.approx(
        Flight(RunParams("pickplace", "combined", 0, payload_kg=1.0)).fly()["tip_osc_pickup_m"], abs=1e-9)
    assert (out / "runs.csv").read_text().splitlines()[0].startswith("run,scenario,policy,seed")
    page = (out / "index.html").read_text()
    assert 'src="boxes.png"' in page and 'src="pareto.png"' in page and "Pareto front" in page
    for png in ("boxes.png", "pareto.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"
    rows = (out / "summary.csv").read_text().splitlines()
    assert len(rows) == 3  # header + 2 cells
    # a bad spec: exit 2, the key named, nothing written
    spec.write_text("[axes]\npolicy = ['rigid']\npayload = [1.0]\n")
    assert main(["sweep", str(spec), "-o", str(tmp_path / "bad")]) == 2
    assert "axes.payload: unknown axis (did you mean 'payload_kg'?)" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_help_teaches() -> None:
    sub = build_parser()._subparsers._group_actions[0].choices["sweep"]  # type: ignore[union-attr,index]
    text = sub.format_help()
    for needle in ("[axes]", "seed = {start = 0, stop = 100}", "--dask", "--workers", "runs.parquet",
                   "resume", "[axes.scheduler]", "bootstrap"):
        assert needle in text, needle


def test_progress_follows_the_runs_inside_a_batch() -> None:
    """In one process the bar moves while a batch flies (runs finished so far), and the batch's
    rows count once when they are written."""
    s = io.StringIO()
    bar = runner.Progress(10, stream=s)
    bar.t0 -= 1.0
    bar.in_batch(4)
    assert "4/10 runs" in s.getvalue() and bar.done == 0
    bar._last = 0.0
    bar.update(5)
    assert bar.done == 5 and bar.partial == 0 and s.getvalue().rstrip().endswith("left")
    seen: list[int] = []
    sp = parse(_small())
    bar2 = runner.Progress(len(sp.runs()), stream=io.StringIO())
    orig = bar2.in_batch

    def spy(k: int) -> None:
        seen.append(k)
        orig(k)

    bar2.in_batch = spy  # type: ignore[method-assign]
    sp.batch = 6
    runner.run_sweep(sp, None, progress=bar2)
    assert seen and max(seen) <= 6 and bar2.done == 6
