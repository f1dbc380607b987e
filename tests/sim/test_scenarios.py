"""sim.scenarios: the headless traces (format parsed back, contents checked) and the CLI errors."""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.sim.dynamics import PaperModel
from groundstation.sim.params import PaperParams
from groundstation.sim.scenarios import (
    FULL_COLUMNS,
    PAPER_COLUMNS,
    add_headless_arguments,
    run_headless,
)

PAPER_KEYS = {"J", "Dc", "Kc", "m_p", "l", "c_p", "k_max", "c_max", "g"}


def parse_args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_headless_arguments(p)
    return p.parse_args(list(argv))


def read_trace(path: Path) -> tuple[dict, list[str], list[dict[str, float]]]:
    with open(path, encoding="utf-8") as f:
        first = f.readline()
        assert first.startswith("# params: ")
        params = json.loads(first[len("# params: "):])
        reader = csv.reader(f)
        header = next(reader)
        rows = [dict(zip(header, map(float, r), strict=True)) for r in reader]
    return params, header, rows


def test_paper_trace_format_and_contents(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "paper.csv"
    rc = run_headless(parse_args("--headless", "--scenario", "paper", "--sigma", "1", "--duration", "3",
                                 "--trace", str(out)))
    assert rc == 0
    summary = capsys.readouterr().out.strip().splitlines()
    assert len(summary) == 1 and "1201 rows" in summary[0] and "real time" in summary[0]
    params, header, rows = read_trace(out)
    assert PAPER_KEYS <= set(params)
    assert header[:8] == list(PAPER_COLUMNS)
    assert len(rows) == 1201
    assert rows[0]["t"] == 0.0 and all(rows[0][c] == 0.0 for c in ("theta", "alpha", "theta_dot"))  # rest
    ts = [r["t"] for r in rows]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))
    assert rows[-1]["t"] == pytest.approx(3.0)
    assert all(r["sigma"] == 1.0 for r in rows)
    pulse = [r for r in rows if r["tau_d"] != 0.0]
    assert pulse and pulse[0]["t"] == pytest.approx(1.0) and pulse[0]["tau_d"] == 2.0
    # re-integrate from the header's own parameters: the trace is the paper's model
    p = PaperParams(**{k: params[k] for k in PAPER_KEYS})
    m = PaperModel(p, sigma=1.0)
    for r0, r1 in zip(rows, rows[1:], strict=False):
        m.step(r1["t"] - r0["t"], r0["tau_w"], r0["tau_d"])
        assert m.theta == pytest.approx(r1["theta"], abs=1e-9)
        assert m.alpha == pytest.approx(r1["alpha"], abs=1e-9)
    peak_theta = max(abs(r["theta"]) for r in rows)
    assert peak_theta > 1e-3
    assert max(abs(r["alpha"] - r["theta"]) for r in rows) < 0.1 * peak_theta  # rigid: alpha ~ theta


def test_paper_trace_flexible_attitude_untouched(tmp_path: Path) -> None:
    out = tmp_path / "flex.csv"
    assert run_headless(parse_args("--scenario", "paper", "--sigma", "0", "--duration", "4",
                                   "--trace", str(out))) == 0
    _, _, rows = read_trace(out)
    assert all(r["theta"] == 0.0 for r in rows)
    assert max(abs(r["alpha"]) for r in rows) > 0.01


def test_impacts_trace(tmp_path: Path) -> None:
    out = tmp_path / "impacts.csv"
    assert run_headless(parse_args("--scenario", "impacts", "--duration", "24", "--impact-every", "3",
                                   "--impulse", "1.5", "--trace", str(out))) == 0
    params, header, rows = read_trace(out)
    assert PAPER_KEYS <= set(params) and params["scenario"]["name"] == "impacts"
    assert header == list(FULL_COLUMNS)
    assert len(rows) == 24 * 100 + 1  # 100 Hz by default
    hits = params["scenario"]["impact_times_s"]
    assert hits[0] == 1.0 and len(hits) >= 4
    assert sum(r["impulse_n_s"] for r in rows) == pytest.approx(1.5 * len(hits))
    assert rows[0]["sigma"] == 0.0 and rows[-1]["sigma"] == 1.0  # flexible, then rigid
    assert rows[0]["z"] == pytest.approx(2.0) and rows[0]["tip_z"] == pytest.approx(1.0)

    def peak(col: str, lo: float, hi: float) -> float:
        return max(abs(r[col]) for r in rows if lo <= r["t"] < hi)
    flex_pitch, rigid_pitch = peak("pitch", 1, 10), peak("pitch", 20, 24)
    assert rigid_pitch > 1.5 * flex_pitch  # the paper's claim, in the trace
    assert peak("alpha_y", 1, 10) > 2 * flex_pitch  # flexible: the tip swings, the UAV does not
    assert all(math.isfinite(v) for r in rows for v in r.values())


def test_fans_trace_and_constant_sigma(tmp_path: Path) -> None:
    out = tmp_path / "fans.csv"
    assert run_headless(parse_args("--scenario", "fans", "--sigma", "0.5", "--duration", "6",
                                   "--fan-n", "2", "--gust-n", "0.5", "--trace-hz", "50",
                                   "--trace", str(out))) == 0
    params, header, rows = read_trace(out)
    assert params["scenario"]["payload_kg"] == 0.2  # the empty box by default
    assert len(rows) == 6 * 50 + 1
    assert all(r["sigma"] == 0.5 for r in rows)
    assert all(r["fan_n"] == 0.0 for r in rows if r["t"] < 1.0)
    blowing = [r["fan_n"] for r in rows if r["t"] > 1.05]
    assert min(blowing) > 1.4 and max(blowing) < 2.6 and max(blowing) - min(blowing) > 0.2
    late = [r["alpha_y"] for r in rows if r["t"] > 2.0]
    assert sum(late) / len(late) < -0.002  # blown forward (+x): alpha_y negative


@pytest.mark.parametrize("argv, flag", [
    (["--sigma", "1.5"], "--sigma"),
    (["--sigma", "-0.1"], "--sigma"),
    (["--sigma", "nan"], "--sigma"),
    (["--duration", "0"], "--duration"),
    (["--duration", "-3"], "--duration"),
    (["--duration", "inf"], "--duration"),
    (["--dt", "0.5"], "--dt"),
    (["--payload-kg", "-1"], "--payload-kg"),
    (["--scenario", "pickup-the-moon"], "--scenario"),
    (["--scenario", "impacts", "--impact-every", "0"], "--impact-every"),
    (["--scenario", "fans", "--gust-n", "-1"], "--gust-n"),
    (["--trace-hz", "0"], "--trace-hz"),
])
def test_cli_rejects_bad_values(argv: list[str], flag: str, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "never.csv"
    assert run_headless(parse_args(*argv, "--trace", str(out))) == 2
    err = capsys.readouterr().err
    assert flag in err
    assert not out.exists()  # nothing run, nothing written


def test_cli_unwritable_trace(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "no" / "such" / "dir" / "t.csv"
    assert run_headless(parse_args("--duration", "0.1", "--trace", str(bad))) == 1
    assert "cannot write trace" in capsys.readouterr().err


def test_add_headless_arguments_keeps_existing_flags() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--payload-kg", type=float, default=2.0)  # `groundstation sim` has it already
    add_headless_arguments(p)
    args = p.parse_args(["--headless", "--scenario", "fans"])
    assert args.headless and args.payload_kg == 2.0 and args.sigma is None


def test_module_entry_point_runs(tmp_path: Path) -> None:
    out = tmp_path / "p.csv"
    proc = subprocess.run([sys.executable, "-m", "groundstation.sim.scenarios", "--scenario", "paper", "--sigma", "0.3",
                           "--duration", "1", "--trace", str(out)], capture_output=True, text=True,
                          timeout=60, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "401 rows" in proc.stdout
    assert out.read_text().startswith("# params: {")
    proc = subprocess.run([sys.executable, "-m", "groundstation.sim.scenarios", "--sigma", "7"], capture_output=True,
                          text=True, timeout=60, check=False)
    assert proc.returncode == 2 and "--sigma must be in [0, 1]" in proc.stderr


def test_pickup_trace(tmp_path: Path) -> None:
    out = tmp_path / "pickup.csv"
    assert run_headless(parse_args("--scenario", "pickup", "--trace-hz", "20", "--trace", str(out))) == 0
    params, header, rows = read_trace(out)
    assert header == list(FULL_COLUMNS) and params["scenario"]["plan"][0][1] == "goto"
    assert rows[0]["payload_kg"] == 0.0 and max(r["payload_kg"] for r in rows) == 2.0
    assert rows[-1]["payload_kg"] == 0.0  # released
    lifted = [r for r in rows if 22.0 < r["t"] < 24.0]
    assert all(r["sigma"] == 1.0 for r in lifted)  # rigid while lifting the box
    transport = [r for r in rows if 32.0 < r["t"] < 38.0]
    assert all(r["sigma"] == 0.0 for r in transport)  # flexible while carrying it
    assert rows[-1]["x"] == pytest.approx(-2.0, abs=0.05) and rows[-1]["z"] == pytest.approx(2.0, abs=0.05)
    low = min(r["tip_z"] for r in rows if 18.0 < r["t"] < 20.0)
    assert low == pytest.approx(0.3, abs=0.05)  # the tip went down into the box
    assert max(abs(r["pitch"]) for r in rows) < 0.3


def test_groundstation_sim_headless_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The wired `groundstation sim --headless` command (docs/interfaces.md, "Model trace")."""
    from groundstation.cli import main

    out = tmp_path / "rigid.csv"
    assert main(["sim", "--headless", "--scenario", "paper", "--sigma", "1", "--duration", "2",
                 "--trace", str(out)]) == 0
    params, header, rows = read_trace(out)
    assert PAPER_KEYS <= set(params) and header[:8] == list(PAPER_COLUMNS) and len(rows) == 801
    assert main(["sim", "--headless", "--scenario", "paper", "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
