"""Every example mission, end to end: each mission run as `groundstation mission run
examples/X.py` in quick mode (`GS_MISSION_QUICK=1`: fewer impacts, shorter holds, the same
structure) against a `groundstation demo` (simulator + ground station + embedded broker, every
endpoint on a free port), then `groundstation report` on the logs the missions recorded.
Asserts the paper's directions where the quick mode keeps them meaningful.

The missions fly in real time (one to one and a half minutes each): they fly at the same time,
in two demos started together by the module (`FLEETS`; each demo's missions one after the other
as before), and each test waits for its own mission's result. A report test waits for the mission whose log it reads (it fails if that
mission failed; it never skips).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import pytest

from tests import ROOT, TRANSITION_MAX_S, TRANSITION_MIN_S
from tests.support.procs import DemoProcess, Ports

pytestmark = pytest.mark.timeout(900)

EXAMPLES = ROOT / "examples"
ENV = dict(os.environ, PYTHONUNBUFFERED="1", GS_MISSION_QUICK="1")
# the demos flown at once, and the missions each flies in turn (about 2 and 2.6 min; a third
# demo would save half a minute and load the 2-core machine past what a real-time flight bears)
FLEETS = (("licas_pick_and_place", "fans"), ("pick_and_place", "pick_and_place_vsl", "hover_impacts"))
TIMEOUT_S = {"licas_pick_and_place": 300.0}


class Flights:
    """The demos and their missions, flying in background threads from the module's start."""

    def __init__(self, tmp: pytest.TempPathFactory) -> None:
        self.demos: list[DemoProcess] = []
        self.results: dict[str, Future[dict[str, Any]]] = {}
        self.cwd: dict[str, Path] = {}
        self._pool = ThreadPoolExecutor(2 * len(FLEETS), thread_name_prefix="demo")  # a start and a flight each
        for i, missions in enumerate(FLEETS):
            cwd = tmp.mktemp(f"demo{i}")
            demo = DemoProcess(Ports(), cwd, vehicle=f"ex{i}", extra=["--duration", "1500"],
                               environ={"GS_MISSION_QUICK": "1"})
            self.demos.append(demo)
            started: Future[None] = self._pool.submit(demo.start)  # type: ignore[arg-type]
            for name in missions:
                self.cwd[name] = cwd
            self._chain(demo, started, list(missions))

    def _chain(self, demo: DemoProcess, started: Future[Any], missions: list[str]) -> None:
        futs = {name: Future() for name in missions}  # type: ignore[var-annotated]
        self.results.update(futs)

        def fly() -> None:
            try:
                started.result()
            except BaseException as exc:  # noqa: BLE001 - every mission of this demo fails with it
                for f in futs.values():
                    f.set_exception(exc)
                return
            for name in missions:
                try:
                    futs[name].set_result(run_mission(demo.base, name, TIMEOUT_S.get(name, 240.0)))
                except BaseException as exc:  # noqa: BLE001 - the test of that mission raises it
                    futs[name].set_exception(exc)

        self._pool.submit(fly)

    def result(self, name: str) -> dict[str, Any]:
        """The mission's JSON report, once it has flown (its failure, raised, if it failed)."""
        return self.results[name].result(timeout=800)

    def close(self) -> None:
        for demo in self.demos:
            demo.stop(15)
        self._pool.shutdown(wait=False, cancel_futures=True)


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Flights]:
    fl = Flights(tmp_path_factory)
    try:
        yield fl
    finally:
        fl.close()


def run_mission(base: str, name: str, timeout_s: float = 240) -> dict[str, Any]:
    """`groundstation mission run examples/NAME.py`; asserts exit 0, returns its JSON report."""
    p = subprocess.run([sys.executable, "-m", "groundstation", "mission", "run", str(EXAMPLES / f"{name}.py"),
                        "--url", base], env=ENV, capture_output=True, text=True, timeout=timeout_s)
    out = p.stdout + p.stderr
    assert p.returncode == 0, f"{name} exited {p.returncode}:\n{out[-4000:]}"
    lines = p.stdout.splitlines()
    start = lines.index("{")
    end = len(lines) - 1 - lines[::-1].index("}")
    result: dict[str, Any] = json.loads("\n".join(lines[start:end + 1]))
    return result


def report(log: str, out: Path) -> dict[str, Any]:
    """`groundstation report LOG -o OUT`; its metrics.json."""
    p = subprocess.run([sys.executable, "-m", "groundstation", "report", log, "-o", str(out)],
                       env=ENV, capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    for png in ("positions.png", "attitude.png", "sigma.png", "load.png"):
        assert (out / png).stat().st_size > 10_000, png
    return json.loads((out / "metrics.json").read_text())  # type: ignore[no-any-return]


@pytest.mark.slow
def test_hover_impacts(flights: Flights) -> None:
    res = flights.result("hover_impacts")
    f, r = res["results"]["flexible"], res["results"]["rigid"]
    assert f["samples"] > 20 and r["samples"] > 20
    # The paper: the impacts reach the UAV's attitude when rigid; the flexible link bends instead.
    assert r["uav_tilt_rms_deg"] > f["uav_tilt_rms_deg"]
    assert f["tip_bend_rms_deg"] > r["tip_bend_rms_deg"]
    assert Path(res["log"]).is_file() and Path(res["log"]).parent.parent == flights.cwd["hover_impacts"]


@pytest.mark.slow
def test_hover_impacts_report(flights: Flights, tmp_path: Path) -> None:
    """The issue-7 report on the hover_impacts log: transitions, segments, ratios."""
    m = report(flights.result("hover_impacts")["log"], tmp_path)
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


@pytest.mark.slow
def test_fans(flights: Flights) -> None:
    res = flights.result("fans")
    f, r = res["results"]["flexible"], res["results"]["rigid"]
    assert f["samples"] > 20 and r["samples"] > 20
    # The paper: the fans' force is transmitted to the UAV's attitude when rigid.
    assert r["uav_tilt_rms_deg"] > f["uav_tilt_rms_deg"]


@pytest.mark.slow
def test_pick_and_place_vsl(flights: Flights) -> None:
    res = flights.result("pick_and_place_vsl")
    f, c = res["results"]["flexible"], res["results"]["combined"]
    # The paper: combined (rigid at pick-up) reduces the tip's oscillation there.
    assert c["tip_alpha_rms_pickup_deg"] < f["tip_alpha_rms_pickup_deg"]


@pytest.mark.slow
def test_pick_and_place_scheduler(flights: Flights) -> None:
    res = flights.result("pick_and_place")
    f, s = res["results"]["flexible"], res["results"]["scheduler"]
    assert s["tip_alpha_rms_pickup_deg"] < f["tip_alpha_rms_pickup_deg"]
    # both fly the transit flexible: the peak tilt equal within one live flight's noise
    assert s["uav_tilt_max_transit_deg"] <= 1.25 * f["uav_tilt_max_transit_deg"]
    # the scheduler did the switching, the mission never commanded the stiffness
    assert any("rigid" in line for line in s["automatic_switches"])


@pytest.mark.slow
def test_pick_and_place_report(flights: Flights, tmp_path: Path) -> None:
    """The issue-8 report: per-phase windows from the mission's markers, flexible vs scheduler."""
    m = report(flights.result("pick_and_place")["log"], tmp_path)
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


@pytest.mark.slow
def test_licas_pick_and_place(flights: Flights) -> None:
    res = flights.result("licas_pick_and_place")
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
