"""`metrics.csv` (promised by docs/interfaces.md) and the fit method written into metrics.json."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest

from groundstation.report import analysis
from groundstation.report.report import write_report
from tests.report.test_report import synthesize


def test_metrics_csv_and_fit_method(tmp_path: Path) -> None:
    log = tmp_path / "flight.mcap"
    synthesize(log)
    metrics = write_report(log, tmp_path / "out", figures_too=False)
    saved = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert saved["fit_method"].startswith("damped-sine least squares (scipy")
    with open(tmp_path / "out" / "metrics.csv", newline="") as fh:
        rows = {r["metric"]: r["value"] for r in csv.DictReader(fh)}
    key = "ratios.attitude_response_rigid_over_flexible"
    assert float(rows[key]) == pytest.approx(metrics["ratios"]["attitude_response_rigid_over_flexible"])
    assert float(rows["modes.rigid.swing_freq_hz"]) == pytest.approx(metrics["modes"]["rigid"]["swing_freq_hz"])
    assert rows["fit_method"] == saved["fit_method"]


def test_without_scipy_the_report_says_so(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "scipy", None)  # `import scipy` now raises ImportError
    assert "scipy not installed" in analysis.fit_method()
