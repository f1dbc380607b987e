"""The vectorised path (`groundstation.sweep.vector`) against the plain per-run path (`Flight`).

Each run of a batch must equal the same run stepped alone with its own `FullModel` to 1e-9 in
every metric, for every scenario and every policy, with the axes off their defaults too.
"""

from __future__ import annotations

import math

import pytest

from groundstation.sweep.scenarios import METRICS, POLICIES, SCENARIOS, Flight, RunParams
from groundstation.sweep.vector import VectorPolicy, run_batch


def _runs(scenario: str) -> list[RunParams]:
    runs = [RunParams(scenario=scenario, policy=p, seed=s) for p in POLICIES for s in (0, 7)]
    # axes off their defaults, in the same batch: payload, gust, blow, transition, thresholds
    runs += [RunParams(scenario=scenario, policy="scheduler", seed=3, payload_kg=0.5, gust_scale=2.0,
                       blow_scale=1.5, transition_s=4.0,
                       scheduler=(("attitude_on_rad", 0.06), ("swing_on_j_per_kg", 0.1))),
             RunParams(scenario=scenario, policy="combined", seed=4, payload_kg=1.0, gust_scale=0.0,
                       transition_s=12.0)]
    return runs


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_batch_equals_runs_stepped_alone(scenario: str) -> None:
    runs = _runs(scenario)
    batch = run_batch(runs)
    assert len(batch) == len(runs)
    for p, got in zip(runs, batch, strict=True):
        want = Flight(p).fly()
        assert list(got) == list(METRICS[scenario])
        for k in want:
            assert got[k] == pytest.approx(want[k], abs=1e-9, rel=0, nan_ok=True), (p, k)


def test_the_policies_differ() -> None:
    """A check that can fail: the policies do not all give the same numbers (the comparison
    is not of one thing with itself), and rigid swings the tip less at pick-up than flexible."""
    rows = run_batch([RunParams(policy=p, seed=1) for p in POLICIES])
    by = dict(zip(POLICIES, rows, strict=True))
    assert by["rigid"]["tip_osc_pickup_m"] < by["flexible"]["tip_osc_pickup_m"]
    assert by["flexible"]["tilt_max_transit_deg"] < by["rigid"]["tilt_max_transit_deg"]
    assert by["combined"]["switches"] == 3.0
    assert by["scheduler"]["switches"] >= 1


def test_batch_rejects_mixed_scenarios_and_unknown_policy() -> None:
    with pytest.raises(ValueError, match="one scenario"):
        run_batch([RunParams(scenario="fans"), RunParams(scenario="pickplace")])
    with pytest.raises(ValueError, match="unknown policy 'stiff'"):
        run_batch([RunParams(policy="stiff")])


def test_vector_policy_dwell_and_hysteresis() -> None:
    """The array policy on a scripted trace: a tilt over `attitude_on` turns two runs flexible
    at once, the dwell holds a switch back, calm for `settle_s` turns them rigid again."""
    import numpy as np

    from groundstation.scheduler.service import SchedulerSettings

    st = [SchedulerSettings(policy="disturbance", settle_s=1.0, min_dwell_s=2.0)] * 2
    vp = VectorPolicy(st, [])
    z = np.zeros((2, 2))
    calm = dict(al=z, ald=z, load=np.full(2, 20.0), x=np.zeros(2), y=np.zeros(2), sigma=np.ones(2))
    assert (vp.step(0.0, att=z, **calm) == -1).all()  # rigid already: nothing to do
    tilt = np.array([[0.2, 0.0], [0.0, 0.0]])  # run 0 tilted, run 1 calm
    assert vp.step(0.5, att=tilt, **calm).tolist() == [0, -1]
    for t in (0.6, 1.0, 1.6):
        assert vp.step(t, att=z, **calm).tolist() == [-1, -1]  # settling (1 s from 0.6)
    assert vp.step(2.0, att=z, **calm).tolist() == [-1, -1]  # settled, but the dwell: 2 s from 0.5
    assert vp.step(2.6, att=z, **calm).tolist() == [1, -1]


def test_batch_shrinks_as_its_runs_finish(monkeypatch: pytest.MonkeyPatch) -> None:
    """Runs that finished leave the batch (flexible's pick-and-place ends ~20 s before combined's);
    the rows of the runs that left and of those that stayed are still each run's own."""
    from groundstation.sim.batch import BatchModel

    sizes: list[int] = []
    keep = BatchModel.keep

    def spy(self: BatchModel, idx: object) -> None:
        sizes.append(len(idx))  # type: ignore[arg-type]
        keep(self, idx)  # type: ignore[arg-type]

    monkeypatch.setattr(BatchModel, "keep", spy)
    runs = [RunParams(policy=p, seed=s) for s in (2, 5) for p in ("flexible", "flexible", "flexible", "combined")]
    rows = run_batch(runs)
    assert sizes and sizes[0] < len(runs)
    for p, got in zip(runs, rows, strict=True):
        want = Flight(p).fly()
        for k in want:
            assert got[k] == pytest.approx(want[k], abs=1e-9, rel=0, nan_ok=True), (p, k)


def test_a_finished_run_stops_switching() -> None:
    """A scheduler run that has finished while a longer run of its batch flies on (combined
    with a 30 s actuator: three long waits for the link) keeps the switches it had at its end."""
    sched = RunParams(policy="scheduler", seed=31, payload_kg=0.0, gust_scale=0.5)
    long_run = RunParams(policy="combined", seed=21, transition_s=30.0)  # three long waits for the link
    got = run_batch([sched, long_run])
    want = [Flight(sched).fly(), Flight(long_run).fly()]
    assert want[1]["task_time_s"] > want[0]["task_time_s"] + 30
    for g, w in zip(got, want, strict=True):
        for k in w:
            assert g[k] == pytest.approx(w[k], abs=1e-9, rel=0, nan_ok=True), k


def test_a_crash_ends_the_run() -> None:
    """A rigid transit with the 2 kg box in a 2 x gust reaches the lean limit and hits the
    ground: both paths end the run there, NaN metrics and crashed = 1; its batch mate flies on."""
    crash = RunParams(policy="rigid", seed=64, payload_kg=2.0, gust_scale=2.0)
    mate = RunParams(policy="flexible", seed=64, payload_kg=2.0, gust_scale=2.0)
    want = Flight(crash).fly()
    assert want["crashed"] == 1.0 and math.isnan(want["task_time_s"])
    got = run_batch([crash, mate])
    assert got[0]["crashed"] == 1.0 and all(math.isnan(v) for k, v in got[0].items() if k != "crashed")
    assert got[1] == pytest.approx(Flight(mate).fly(), abs=1e-9, rel=0) and got[1]["crashed"] == 0.0
