"""The version floors in pyproject.toml are the versions whose API we use (issue 22): a fresh venv
(no system site-packages) with `pymavlink` and `mcap` at exactly their floors, the other
dependencies as declared, imports the ground station and records a short flight of
`groundstation sim` (`run --record`: an `.mcap` and a `.tlog`, read back there by that mcap and
that pymavlink). The controls: one release below each floor breaks what the floor is for
(pymavlink 2.4.49 has no MAV_TYPE_ILLUMINATOR, used at import; mcap 1.4 has no Writer.flush)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests import ROOT
from tests.e2e.harness import GsProcess, Ports, Process, env, sim_args, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]

FLOORS = {"pymavlink": "2.4.50", "mcap": "1.5.0"}
BELOW = {"pymavlink": "2.4.49", "mcap": "1.4.0"}

# run in the venv: the recording read back with the venv's own mcap and pymavlink
CHECK = r"""
import json, sys
import mcap, pymavlink
from importlib.metadata import version
from mcap.reader import make_reader
from pymavlink import mavutil
from groundstation.recording.chunk_index import mcap_version, version_known
mcap_path, tlog_path = sys.argv[1], sys.argv[2]
with open(mcap_path, "rb") as f:
    reader = make_reader(f)
    summary = reader.get_summary()
    topics = sorted({c.topic for c in summary.channels.values()})
    n = sum(summary.statistics.channel_message_counts.values())
conn = mavutil.mavlink_connection(tlog_path)
kinds = {}
while (m := conn.recv_match(blocking=False)) is not None:
    kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
print(json.dumps({"pymavlink": version("pymavlink"), "mcap": version("mcap"), "known": version_known(mcap_version()),
                  "topics": topics, "messages": n, "tlog": kinds, "chunks": len(summary.chunk_indexes)}))
"""


def _declared() -> dict[str, str]:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    out = {}
    for d in deps:
        name, spec = re.match(r"([A-Za-z0-9_.-]+)\s*(.*)", d).groups()  # type: ignore[union-attr]
        out[name.lower()] = spec.split(";")[0].strip()
    return out


def test_the_floors_are_declared() -> None:
    declared = _declared()
    assert declared["pymavlink"] == f">={FLOORS['pymavlink']}"
    assert declared["mcap"] in (">=1.5", ">=1.5.0")


def _pip(venv: Path, *args: str, timeout: float = 240) -> None:
    r = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", *args],
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]


def _py(venv: Path, code: str, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(venv / "bin" / "python"), "-c", code, *args], capture_output=True, text=True,
                          timeout=120, env=env(), cwd=cwd)


def test_a_venv_at_the_floors_imports_and_records_a_flight(tmp_path: Path) -> None:
    venv = tmp_path / "venv"
    r = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    declared = _declared()
    reqs = [f"{n}=={FLOORS[n]}" if n in FLOORS else f"{n}{spec}" for n, spec in declared.items()]
    _pip(venv, *reqs)
    py = str(venv / "bin" / "python")
    r = _py(venv, "import sys; print(sys.prefix != sys.base_prefix, any('site-packages' in p and "
                  "not p.startswith(sys.prefix) for p in sys.path))", cwd=tmp_path)
    assert r.stdout.split() == ["True", "False"], r.stdout + r.stderr  # the venv's own packages only

    # a short flight, recorded: the ground station and the simulator both run on the venv's Python
    # (PYTHONPATH is the source tree: nothing is installed into the repository)
    p = Ports()
    rec = tmp_path / "rec"
    gs = GsProcess(p, tmp_path, vehicle="flr", extra=["--record", str(rec / "floor.mcap")])
    gs.args[0] = py
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", "flr", ["--leader", "none"]), tmp_path / "sim.log")
    sim.args[0] = py
    gs.start(timeout_s=90)
    sim.start()
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle, at the floors")
        wait_until(lambda: gs.state()["record"]["messages"] > 1500, 60, "a few seconds recorded")
    finally:
        sim.stop()
        code = gs.stop()
    assert code == 0, gs.output()[-3000:]
    r = _py(venv, CHECK, str(rec / "floor.mcap"), str(rec / "floor.tlog"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout)
    assert (got["pymavlink"], got["mcap"]) == (FLOORS["pymavlink"], FLOORS["mcap"])
    assert got["known"] is True  # mcap 1.5 takes the on-disk chunk index
    assert {"/vehicle/attitude", "/mavlink/raw", "/location", "/vsl/state"} <= set(got["topics"]), got["topics"]
    assert got["messages"] > 1500 and got["chunks"] >= 2
    assert got["tlog"].get("HEARTBEAT", 0) > 0 and got["tlog"].get("ATTITUDE", 0) > 50, got["tlog"]

    # the controls: one release below each floor breaks what the floor is for
    _pip(venv, "--no-deps", f"pymavlink=={BELOW['pymavlink']}")
    r = _py(venv, "import groundstation.vehicle.service", cwd=tmp_path)
    assert r.returncode != 0 and "MAV_TYPE_ILLUMINATOR" in r.stderr, r.stderr[-2000:]
    _pip(venv, "--no-deps", f"pymavlink=={FLOORS['pymavlink']}", f"mcap=={BELOW['mcap']}")
    r = _py(venv, "import sys\nfrom groundstation.recording.recorder import LogWriter\n"
                  "w = LogWriter(sys.argv[1])\nw.flush()", str(tmp_path / "old.mcap"), cwd=tmp_path)
    assert r.returncode != 0 and "flush" in r.stderr, r.stderr[-2000:]
