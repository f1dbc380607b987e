"""Every example mission, end to end: one `groundstation demo` (simulator + ground station +
embedded broker, every endpoint on an ephemeral port) shared by the module, each mission run in
turn as `groundstation mission run examples/X.py` in quick mode (`GS_MISSION_QUICK=1`: fewer
impacts, shorter holds, the same structure), then `groundstation report` on the logs the
missions recorded. Asserts the paper's directions where the quick mode keeps them meaningful."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests import ROOT, TRANSITION_MAX_S, TRANSITION_MIN_S
from tests.brokers import free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

EXAMPLES = ROOT / "examples"
ENV = dict(os.environ, PYTHONUNBUFFERED="1", GS_MISSION_QUICK="1")
RESULTS: dict[str, dict[str, Any]] = {}  # mission -> its returned report (later tests read the logs)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _state(base: str) -> dict[str, Any] | None:
    try:
        with urllib.request.urlopen(base + "/api/state", timeout=3) as r:
            return json.loads(r.read())  # type: ignore[no-any-return]
    except OSError:
        return None


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """The demo, its recordings in a temporary directory (its working directory)."""
    cwd = tmp_path_factory.mktemp("demo")
    udp = {k: free_udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    http, viser, mqtt = free_port(), free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "demo", "--vehicle", "ex",
         "--mavlink", f"udpin:127.0.0.1:{udp['mav']}", "--leader", f"127.0.0.1:{udp['leader']}",
         "--licas", f"127.0.0.1:{udp['licas']}", "--licas-feedback", f"127.0.0.1:{udp['fb']}",
         "--licas-keepalive", f"127.0.0.1:{udp['ka']}", "--mqtt", f"embedded://127.0.0.1:{mqtt}",
         "--http", f"127.0.0.1:{http}", "--viser", f"127.0.0.1:{viser}", "--duration", "1500"],
        cwd=cwd, env=ENV, stdout=open(cwd / "demo.log", "w"), stderr=subprocess.STDOUT)  # noqa: SIM115
    base = f"http://127.0.0.1:{http}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        s = _state(base)
        if s and s["vehicle"]["connected"] and s["vehicle"]["position"] is not None and s["vsl"]["sigma"] is not None:
            break
        assert proc.poll() is None, (cwd / "demo.log").read_text()[-3000:]
        time.sleep(0.2)
    else:
        raise AssertionError("the demo did not come up: " + (cwd / "demo.log").read_text()[-3000:])
    try:
        yield {"base": base, "cwd": cwd}
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def run_mission(demo: dict[str, Any], name: str, timeout_s: float = 240) -> dict[str, Any]:
    """`groundstation mission run examples/NAME.py`; asserts exit 0, returns its JSON report."""
    p = subprocess.run([sys.executable, "-m", "groundstation", "mission", "run", str(EXAMPLES / f"{name}.py"),
                        "--url", demo["base"]], env=ENV, capture_output=True, text=True, timeout=timeout_s)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{name} exited {p.returncode}:\n{out[-4000:]}"
    lines = p.stdout.splitlines()
    start = lines.index("{")
    end = len(lines) - 1 - lines[::-1].index("}")
    result: dict[str, Any] = json.loads("\n".join(lines[start:end + 1]))
    RESULTS[name] = result
    return result


def report(log: str, out: Path) -> dict[str, Any]:
    """`groundstation report LOG -o OUT`; its metrics.json."""
    p = subprocess.run([sys.executable, "-m", "groundstation", "report", log, "-o", str(out)],
                       env=ENV, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    for png in ("positions.png", "attitude.png", "sigma.png", "load.png"):
        assert (out / png).stat().st_size > 10_000, png
    return json.loads((out / "metrics.json").read_text())  # type: ignore[no-any-return]


def test_hover_impacts(demo: dict[str, Any]) -> None:
    res = run_mission(demo, "hover_impacts")
    f, r = res["results"]["flexible"], res["results"]["rigid"]
    assert f["samples"] > 20 and r["samples"] > 20
    # The paper: the impacts reach the UAV's attitude when rigid; the flexible link bends instead.
    assert r["uav_tilt_rms_deg"] > f["uav_tilt_rms_deg"]
    assert f["tip_bend_rms_deg"] > r["tip_bend_rms_deg"]
    assert Path(res["log"]).is_file() and Path(res["log"]).parent.parent == demo["cwd"]


def test_hover_impacts_report(tmp_path: Path) -> None:
    """The issue-7 report on the hover_impacts log: transitions, segments, ratios."""
    if "hover_impacts" not in RESULTS:
        pytest.skip("hover_impacts did not run")
    m = report(RESULTS["hover_impacts"]["log"], tmp_path)
    trans = m["transitions"]
    assert [t["to"] for t in trans][-1] == "rigid" and all(t["complete"] for t in trans)
    # ~7.8 s in the paper; within what the product accepts without a vsl.timeout alarm
    for t in trans:
        assert TRANSITION_MIN_S < t["duration_s"] < TRANSITION_MAX_S, t
    modes = {s["mode"] for s in m["segments"]}
    assert {"flexible", "rigid"} <= modes
    rigid_impacts = [d for d in m["disturbances"] if d["mode"] == "rigid"]
    flex_impacts = [d for d in m["disturbances"] if d["mode"] == "flexible"]
    assert rigid_impacts and flex_impacts
    ratios = m["ratios"]
    assert ratios["attitude_response_rigid_over_flexible"] > 1.0  # the paper's direction
    claims = {c["metric"].split(" ")[0]: c for c in m["claims"]}
    assert claims["attitude_response_rigid_over_flexible"]["holds"] is True
    assert TRANSITION_MIN_S < claims["transition_mean_s"]["value"] < TRANSITION_MAX_S
    assert any("impact" in mk["text"] for mk in m["markers"])
    # the simulator's commanded impacts (cmd/sim in the log): 2 per configuration in quick mode
    by_mode = [e["mode"] for e in m["impacts"]]
    assert by_mode.count("flexible") == 2 and by_mode.count("rigid") == 2, by_mode
    assert ratios["impact_response_rigid_over_flexible"] > 1.0


def test_fans(demo: dict[str, Any]) -> None:
    res = run_mission(demo, "fans")
    f, r = res["results"]["flexible"], res["results"]["rigid"]
    assert f["samples"] > 20 and r["samples"] > 20
    # The paper: the fans' force is transmitted to the UAV's attitude when rigid.
    assert r["uav_tilt_rms_deg"] > f["uav_tilt_rms_deg"]


def test_pick_and_place_vsl(demo: dict[str, Any]) -> None:
    res = run_mission(demo, "pick_and_place_vsl")
    f, c = res["results"]["flexible"], res["results"]["combined"]
    # The paper: combined (rigid at pick-up) reduces the tip's oscillation there.
    assert c["tip_alpha_rms_pickup_deg"] < f["tip_alpha_rms_pickup_deg"]


def test_pick_and_place_scheduler(demo: dict[str, Any]) -> None:
    res = run_mission(demo, "pick_and_place")
    f, s = res["results"]["flexible"], res["results"]["scheduler"]
    assert s["tip_alpha_rms_pickup_deg"] < f["tip_alpha_rms_pickup_deg"]
    # both fly the transit flexible: the peak tilt equal within one live flight's noise
    assert s["uav_tilt_max_transit_deg"] <= 1.25 * f["uav_tilt_max_transit_deg"]
    # the scheduler did the switching, the mission never commanded the stiffness
    assert any("rigid" in line for line in s["automatic_switches"])


def test_pick_and_place_report(tmp_path: Path) -> None:
    """The issue-8 report: per-phase windows from the mission's markers, flexible vs scheduler."""
    if "pick_and_place" not in RESULTS:
        pytest.skip("pick_and_place did not run")
    m = report(RESULTS["pick_and_place"]["log"], tmp_path)
    by = {(p["phase"], p["strategy"]): p for p in m["phases"]}
    assert {("pick-up", "flexible"), ("pick-up", "scheduler"), ("transit", "flexible"),
            ("transit", "scheduler"), ("release", "scheduler")} <= set(by)
    assert by[("pick-up", "scheduler")]["tip_swing_rms_m"] < by[("pick-up", "flexible")]["tip_swing_rms_m"]
    assert (by[("transit", "scheduler")]["attitude_max_rad"]
            <= 1.25 * by[("transit", "flexible")]["attitude_max_rad"])
    cmp = m["phase_ratios"]["scheduler_over_flexible"]
    assert cmp["pick-up"]["tip_swing_rms_m"] < 1.0
    claims = {c["metric"]: c for c in m["claims"]}
    assert claims["phase_ratios.scheduler_over_flexible.pick-up.tip_swing_rms_m"]["holds"] is True
    assert claims["phase_ratios.scheduler_over_flexible.transit.attitude_max_rad"]["holds"] is True
    assert TRANSITION_MIN_S < claims["transition_mean_s (to 95 %)"]["value"] < TRANSITION_MAX_S


def test_licas_pick_and_place(demo: dict[str, Any]) -> None:
    res = run_mission(demo, "licas_pick_and_place", timeout_s=300)
    f, c = res["results"]["flexible"], res["results"]["combined"]
    # The paper finds only a "limited improvement" with LiCAS: only that both flights measured.
    assert f["tip_alpha_rms_pickup_deg"] is not None and c["tip_alpha_rms_pickup_deg"] is not None
    assert res["pickup_oscillation_reduction_by_combining"] is not None


def test_compare_policies_headless(tmp_path: Path) -> None:
    out = tmp_path / "runs.csv"
    p = subprocess.run([sys.executable, str(EXAMPLES / "compare_policies.py"), "--seeds", "2", "--csv", str(out)],
                       env=ENV, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stdout + p.stderr
    import csv

    runs = list(csv.DictReader(out.open()))
    assert len(runs) == 8

    def mean(strategy: str, key: str) -> float:
        xs = [float(r[key]) for r in runs if r["strategy"] == strategy]
        return sum(xs) / len(xs)

    # rigid at pick-up: less tip oscillation; flexible in transit: less attitude deviation
    for s in ("combined", "scheduler"):
        assert mean(s, "tip_osc_pickup_m") < mean("flexible", "tip_osc_pickup_m")
        assert mean(s, "tilt_rms_transit_deg") < mean("rigid", "tilt_rms_transit_deg")


def test_phases_and_claims_from_markers() -> None:
    """`analysis.phases` on a hand-made flight: windows from the markers, numbers by hand."""
    import numpy as np

    from groundstation.report import analysis

    t = np.arange(0.0, 20.0, 0.01)
    f = analysis.Flight(sigma_t=t, sigma=np.zeros_like(t), sigma_target=np.zeros_like(t),
                        load_n=np.zeros_like(t), att_t=t, roll=np.zeros_like(t), pitch=np.zeros_like(t),
                        yaw=np.zeros_like(t), uav_t=t, uav_p=np.zeros((len(t), 3)), tip_t=t,
                        tip_p=np.zeros((len(t), 3)), alpha=np.zeros((len(t), 2)))
    f.pitch[(t >= 12) & (t < 16)] = 0.1  # 0.1 rad tilt in the scheduler's transit only
    # the tip swings +-0.05 m in x relative to the UAV during the flexible pick-up only
    w = (t >= 1) & (t < 5)
    f.tip_p[w, 0] = 0.05 * np.sign(np.sin(2 * np.pi * t[w]))
    f.markers = [(1.0, "pick-up (flexible)"), (5.0, "end of pick-up (flexible)"),
                 (6.0, "transit (flexible)"), (10.0, "end of transit (flexible)"),
                 (11.0, "pick-up (scheduler)"), (11.5, "end of pick-up (scheduler)"),
                 (12.0, "transit (scheduler)"), (16.0, "phase: scheduler: descend")]
    m = analysis.analyse(f)
    by = {(p["phase"], p["strategy"]): p for p in m["phases"]}
    assert set(by) == {("pick-up", "flexible"), ("transit", "flexible"), ("pick-up", "scheduler"),
                       ("transit", "scheduler")}
    assert by[("pick-up", "flexible")]["tip_swing_rms_m"] == pytest.approx(0.05, rel=0.02)
    assert by[("pick-up", "scheduler")]["tip_swing_rms_m"] == pytest.approx(0.0, abs=1e-9)
    assert by[("transit", "scheduler")]["attitude_max_rad"] == pytest.approx(0.1)
    assert by[("transit", "scheduler")]["window_s"] == pytest.approx(4.0)  # ends at the next marker
    r = m["phase_ratios"]["scheduler_over_flexible"]
    assert r["pick-up"]["tip_swing_rms_m"] == 0.0
    assert r["transit"]["attitude_max_rad"] is None  # flexible's transit was level: no ratio
    claims = {c["metric"]: c for c in m["claims"]}
    assert claims["phase_ratios.scheduler_over_flexible.pick-up.tip_swing_rms_m"]["holds"] is True
