"""Property-based fuzzing of the whole HTTP API from its own OpenAPI schema (schemathesis, from
pip) against a real `groundstation run` with its services: no 500 anywhere, every invalid
request rejected, an invalid request changes nothing, and every answer's status and media type
is one the schema declares for that route (each error an `application/problem+json` problem).
Bounded: a few examples per operation and a time budget per run."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.harness import GsProcess, Ports

pytestmark = pytest.mark.slow

pytest.importorskip("schemathesis", reason="pip install schemathesis (the test extra)")

def observable(gs: GsProcess) -> dict[str, Any]:
    """What an accepted command would change. (Not the recorder: `POST /api/record/start` with
    no body is a valid "record with the defaults", and the negative run sends that too.)"""
    s = gs.state()
    sched = gs.get("/api/scheduler")[1]
    return {
        "teleop": s["teleop"]["state"],
        "vsl_target": s["vsl"]["sigma_target"],
        "scheduler": {k: sched.get(k) for k in ("enabled", "policy", "phase")},
        # link-health alarms follow the links (none is connected here), not the requests
        "alarms": sorted(a["id"] for a in s["alarms"] if a["active"] and not a["id"].endswith(".lost")),
        "opcodes": s["teleop_stats"]["opcodes"],
    }


# 503 (the device is not there: no vehicle, no VSL node, no simulator) and 504 (it did not
# answer) are the API's designed answers (docs/architecture.md); any other 5xx is a bug
CONFIG = """
[checks.not_a_server_error]
expected-statuses = ["2xx", "3xx", "4xx", "503", "504"]
"""


def schemathesis(gs: GsProcess, tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cfg = tmp / "schemathesis.toml"
    cfg.write_text(CONFIG)
    cmd = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(cfg), "run", f"{gs.base}/openapi.json",
           "--no-color", "--seed", "14", "--request-timeout", "20", "--workers", "1",
           "--generation-database", "none", "--suppress-health-check", "all",
           "--report-dir", str(tmp / "st-report"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=tmp)


@pytest.fixture
def gs(tmp_path: Path):
    work = tmp_path / "cwd"  # a fuzzed recording path lands here, not in the repository
    work.mkdir()
    g = GsProcess(Ports(), tmp_path, vehicle="st", cwd=work).start()
    try:
        yield g
    finally:
        g.stop()
        shutil.rmtree(work, ignore_errors=True)


def test_invalid_requests_are_rejected_and_change_nothing(gs: GsProcess, tmp_path: Path) -> None:
    before = observable(gs)
    r = schemathesis(gs, tmp_path, "--mode", "negative", "--checks", "not_a_server_error,negative_data_rejection,"
                     "status_code_conformance,content_type_conformance",
                     "--max-examples", "15", "--phases", "examples,coverage,fuzzing", "--max-time", "50")
    print(r.stdout[-4000:])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert gs.alive()
    assert observable(gs) == before
    # whatever the recorder was asked, it wrote only below the station's working directory
    rec = gs.get("/api/record")[1]
    assert all(Path(f).is_relative_to(tmp_path / "cwd") for f in rec["files"]), rec["files"]


def test_no_server_error_anywhere(gs: GsProcess, tmp_path: Path) -> None:
    # record/start with a fuzzed path would write wherever the path points: its bodies are
    # fuzzed in the negative run above; here it is left out
    r = schemathesis(gs, tmp_path, "--mode", "all", "--checks",
                     "not_a_server_error,status_code_conformance,content_type_conformance",
                     "--max-examples", "10", "--phases", "examples,coverage,fuzzing", "--max-time", "50",
                     "--exclude-path", "/api/record/start")
    print(r.stdout[-4000:])
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert gs.alive()
