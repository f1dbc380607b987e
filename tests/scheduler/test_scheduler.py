"""The stiffness scheduler: its pure policy on scripted traces, then the service on a live bus."""

from __future__ import annotations

import math
import time
from collections.abc import AsyncIterator

import pytest

from groundstation.core.messages import Attitude, TipState, VslCommand
from groundstation.devices.vsl.node import VslNodeSettings
from groundstation.scheduler.service import (
    Decision,
    Inputs,
    SchedulerService,
    SchedulerSettings,
    StiffnessPolicy,
    Target,
    swing_energy,
)
from tests import ROOT
from tests.brokers import BrokerHandle
from tests.devices.vsl.test_vsl_node import wait_for
from tests.vsl.test_stiffness import SERVICES, Chain, close_chain, make_chain

CALM = {"attitude": (0.0, 0.0), "alpha": (0.0, 0.0), "alpha_dot": (0.0, 0.0), "load_n": 20.0}


def run(policy: StiffnessPolicy, t0: float, t1: float, dt: float = 0.05, **kw: object) -> list[Decision]:
    """Feed a constant sample from t0 to t1; return the decisions."""
    out = []
    n = int(round((t1 - t0) / dt))
    for k in range(n):
        d = policy.step(Inputs(t=t0 + k * dt, **{**CALM, **kw}))  # type: ignore[arg-type]
        if d:
            out.append(d)
    return out


def test_swing_energy_matches_the_pendulum() -> None:
    # 0.1 rad at rest on a 1 m link: g l (1 - cos 0.1)
    assert swing_energy((0.1, 0.0), (0.0, 0.0), 1.0) == pytest.approx(9.81 * (1 - math.cos(0.1)))
    # 1 rad/s through the bottom: l^2 w^2 / 2
    assert swing_energy((0.0, 0.0), (0.0, 1.0), 1.0) == pytest.approx(0.5)


def test_phase_policy_rigid_at_pickup_flexible_in_transit() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="phase", min_dwell_s=9.0))
    assert run(p, 0, 1, phase=None, sigma=0.0) == []  # no phase: no opinion
    ds = run(p, 1, 2, phase="pickup")
    assert [d.mode for d in ds] == ["rigid"] and "pickup" in ds[0].reason
    # transit requested 2 s later: waits for the dwell, then goes flexible exactly once
    ds = run(p, 2, 9.5, phase="transit")
    assert ds == []
    ds = run(p, 9.5, 20, phase="transit")
    assert [d.mode for d in ds] == ["flexible"]
    assert ds[0].t >= 1.0 + 9.0 - 1e-9


def test_target_points_give_the_phase() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="phase", min_dwell_s=0.0),
                        [Target("pickup", 0, 0, 0, 0.5), Target("release", 5, 0, 0, 0.5)])
    p.commanded = "flexible"
    assert [d.mode for d in run(p, 0, 1, position=(0.2, 0.1, 1.5))] == ["rigid"]
    assert [d.mode for d in run(p, 1, 2, position=(2.5, 0, 1.5))] == ["flexible"]
    ds = run(p, 2, 3, position=(5.1, 0, 1.5))
    assert [d.mode for d in ds] == ["rigid"] and "release" in ds[0].reason


def test_disturbance_hysteresis_and_settling() -> None:
    c = SchedulerSettings(policy="disturbance", min_dwell_s=0.0, settle_s=2.0,
                        attitude_on_rad=0.10, attitude_off_rad=0.04)
    p = StiffnessPolicy(c)
    p.commanded = "rigid"
    assert run(p, 0, 1, attitude=(0.09, 0.0)) == []  # under the on-threshold
    ds = run(p, 1, 1.2, attitude=(0.08, 0.08))  # tilt 0.113 > 0.10
    assert [d.mode for d in ds] == ["flexible"] and "attitude" in ds[0].reason
    # between off and on: still disturbed, however long
    assert run(p, 1.2, 10, attitude=(0.06, 0.0)) == []
    # calm, but only 1.5 s: not settled
    assert run(p, 10, 11.5, attitude=(0.01, 0.0)) == []
    assert run(p, 11.5, 11.6, attitude=(0.06, 0.0)) == []  # a bump restarts the settle timer
    ds = run(p, 11.6, 14, attitude=(0.01, 0.0))
    assert [d.mode for d in ds] == ["rigid"]
    assert ds[0].t == pytest.approx(11.6 + 2.0, abs=0.06)


def test_swing_and_load_triggers() -> None:
    c = SchedulerSettings(policy="disturbance", min_dwell_s=0.0)
    p = StiffnessPolicy(c)
    p.commanded = "rigid"
    ds = run(p, 0, 0.1, alpha=(0.0, 0.0), alpha_dot=(0.0, 1.0))  # 0.5 J/kg > 0.25
    assert [d.mode for d in ds] == ["flexible"] and "swing" in ds[0].reason
    p2 = StiffnessPolicy(c)
    p2.commanded = "rigid"
    assert run(p2, 0, 5, load_n=20.0) == []  # the baseline learns the steady pull
    assert run(p2, 5, 5.1, load_n=46.0) == []  # a parcel's ~26 N more is no disturbance
    p2 = StiffnessPolicy(c)
    p2.commanded = "rigid"
    run(p2, 0, 5, load_n=20.0)
    ds = run(p2, 5, 5.1, load_n=65.0)  # a snag: 45 N more
    assert [d.mode for d in ds] == ["flexible"] and "load" in ds[0].reason
    # the baseline follows the new steady load, so a parcel that stays on settles again
    assert [d.mode for d in run(p2, 5.1, 40, load_n=65.0)] == ["rigid"]


def test_dwell_blocks_a_fast_reversal() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="combined", min_dwell_s=9.0))
    p.commanded = "flexible"
    assert [d.mode for d in run(p, 0, 0.1, phase="pickup")] == ["rigid"]
    # an impact 2 s later: flexible is wanted, but the link is still moving
    ds = run(p, 2, 9.0, phase="pickup", attitude=(0.2, 0.0))
    assert ds == []
    ds = run(p, 9.0, 9.2, phase="pickup", attitude=(0.2, 0.0))
    assert [d.mode for d in ds] == ["flexible"] and "disturbance" in ds[0].reason


def test_combined_does_not_go_rigid_in_transit_after_settling() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="combined", min_dwell_s=0.0, settle_s=1.0))
    p.commanded = "flexible"
    assert run(p, 0, 5, phase="transit", attitude=(0.3, 0.0)) == []  # already flexible
    assert run(p, 5, 10, phase="transit") == []  # settled, but transit wants flexible
    assert [d.mode for d in run(p, 10, 11, phase="release")] == ["rigid"]


def test_operator_override_suspends_then_expires() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="phase", min_dwell_s=0.0, override_s=30.0))
    p.commanded = "flexible"
    p.step(Inputs(t=0.0, phase="transit", operator=True))
    assert p.overridden(1.0)
    assert run(p, 0.05, 29.9, phase="pickup") == []  # the operator's word holds
    ds = run(p, 30.0, 31.0, phase="pickup")
    assert [d.mode for d in ds] == ["rigid"]


def test_override_until_reenabled() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="phase", min_dwell_s=0.0, override_s=0.0))
    p.commanded = "flexible"
    p.operator_command(0.0, "flexible")
    assert run(p, 0, 1000, dt=1.0, phase="pickup") == []
    p.resume()
    assert [d.mode for d in run(p, 1000, 1001, phase="pickup")] == ["rigid"]


def test_disabled_only_observes() -> None:
    p = StiffnessPolicy(SchedulerSettings(policy="phase", min_dwell_s=0.0))
    p.commanded = "flexible"
    assert p.step(Inputs(t=0, phase="pickup"), act=False) is None
    assert p.commanded == "flexible" and p.switches == 0


def test_config_rejects_inverted_hysteresis() -> None:
    with pytest.raises(ValueError, match="hysteresis"):
        StiffnessPolicy(SchedulerSettings(attitude_on_rad=0.05, attitude_off_rad=0.1))
    with pytest.raises(ValueError, match="policy"):
        StiffnessPolicy(SchedulerSettings(policy="random"))


# ---------------------------------------------------------------- the service, on a live bus
# The real stiffness service (groundstation.vsl) behind `cmd/vsl`, the real VSL node on the
# simulated Arduino, over the embedded broker (tests/vsl/test_stiffness.py's chain), at the real
# link's pace: 7.8 s flexible -> rigid. A shorter calibration is not an honest link: the
# firmware's PID, tuned for 58000 counts, overshoots a short one into the ropes' saturation
# (about 100 N of pull at 8000 counts against 66 N), and the load cell's jump reads as a snag.
# So the tests wait for what they need (a target taken, sigma past 0.5), not for a whole step.

SCHED = {"min_dwell_s": 0.5, "settle_s": 0.3, "override_s": 0.0}
LINK_S = 20.0  # a wait on the link: up to a 7.8 s transition and the 10 Hz mirror, under load
RIGID = VslNodeSettings().counts_for_sigma(1.0)


@pytest.fixture
async def chain(embedded_broker: BrokerHandle) -> AsyncIterator[Chain]:
    c = await make_chain(embedded_broker, services=SERVICES + ["groundstation.scheduler"],
                         scheduler=SCHED)
    try:
        yield c
    finally:
        await close_chain(c)


def sent_log(c: Chain) -> list[VslCommand]:
    """Every `cmd/vsl` request on the bus, the scheduler's and the operator's, in order."""
    got: list[VslCommand] = []
    c.gs.bus.listen("cmd/vsl", lambda _t, cmd: got.append(cmd) if isinstance(cmd, VslCommand) else None)
    return got


async def at_least(c: Chain, sigma: float, cmd_id: str) -> None:
    """The node reports `cmd_id` taken and the link's stiffness at `sigma` or more."""
    await wait_for(lambda: (s := c.gs.bus.latest("vsl/state")) is not None and s.last_cmd_id == cmd_id
                   and s.sigma >= sigma, LINK_S,
                   what=lambda: f"{cmd_id} and sigma >= {sigma} ({c.gs.bus.latest('vsl/state')})")


async def taken(c: Chain, counts: int, cmd_id: str) -> None:
    """The Arduino's target is `counts` and the node's state names `cmd_id`."""
    await wait_for(lambda: c.hw.target == counts and (s := c.gs.bus.latest("vsl/state")) is not None
                   and s.last_cmd_id == cmd_id, 10,
                   what=lambda: f"target {counts} for {cmd_id} (Arduino {c.hw.target}, "
                                f"{c.gs.bus.latest('vsl/state')})")


async def test_service_switches_logs_and_yields_to_operator(chain: Chain) -> None:
    gs, http, svc = chain.gs, chain.http, chain.gs.services.get("scheduler", SchedulerService)
    assert svc is not None
    got = sent_log(chain)
    gs.bus.publish("vehicle/attitude", Attitude(0, 0, 0, 0, 0, 0, 0))
    r = await http.post("/api/scheduler", json={"enabled": True, "policy": "bogus"})
    assert r.status_code == 422
    r = await http.post("/api/scheduler", json={"enabled": True, "policy": "combined"})
    assert r.status_code == 200 and r.json()["enabled"] is True
    r = await http.post("/api/scheduler/phase", json={"phase": "pickup"})
    assert r.status_code == 200
    await wait_for(lambda: svc.history and svc.history[-1]["result"] is not None, 10, what="the switch answered")
    assert [(c.mode, c.source) for c in got] == [("rigid", "scheduler")] and "pickup" in got[0].reason
    assert svc.history[-1]["result"] == "accepted", svc.history
    # the node took it: the Arduino's target is the rigid twist, and the link is on its way
    await taken(chain, RIGID, got[0].id)
    await wait_for(lambda: (s := gs.bus.latest("vsl/state")) and s.moving and s.sigma_target > 0.999,
                   what="the link moving towards rigid")
    alarms = [a for a in gs.alarms.listed() if a.id == "scheduler.switch"]
    assert alarms and "rigid" in alarms[0].text
    state = (await http.get("/api/state")).json()["scheduler"]
    assert state["enabled"] and state["history"][-1]["mode"] == "rigid"
    # an operator's command wins: it suspends the scheduler until re-enabled (in pickup it would
    # go rigid again once the dwell is over)
    res = await gs.bus.request("cmd/vsl", VslCommand("op1", time.time(), mode="flexible", source="api"))
    assert res.ok, res
    await taken(chain, 0, "op1")
    await wait_for(lambda: (t := svc.policy.last_switch_t) is not None
                   and time.monotonic() > t + 2 * SCHED["min_dwell_s"],
                   what="twice the dwell since the operator's command")
    assert [c.source for c in got] == ["scheduler", "api"], got
    assert (await http.get("/api/scheduler")).json()["overridden"] is True
    # the operator makes it rigid again; a disturbance while in pickup then switches it flexible,
    # once the scheduler is re-enabled and has read the link's real stiffness
    res = await gs.bus.request("cmd/vsl", VslCommand("op2", time.time(), mode="rigid", source="api"))
    assert res.ok, res
    await at_least(chain, 0.6, "op2")  # what the scheduler reads as rigid (sigma >= 0.5)
    gs.bus.publish("tip/state", TipState(time.time(), (0, 0, 0), (0.3, 0.0)))
    gs.bus.publish("vehicle/attitude", Attitude(0, 0.25, 0, 0, 0, 0, 0))
    n = len(got)
    r = await http.post("/api/scheduler", json={"enabled": True})
    assert r.status_code == 200
    await wait_for(lambda: len(got) > n and svc.history[-1]["result"] is not None, 10,
                   what="the scheduler's switch after re-enabling")
    assert got[-1].source == "scheduler" and got[-1].mode == "flexible" and "disturbance" in got[-1].reason
    assert svc.history[-1]["result"] == "accepted", svc.history
    await taken(chain, 0, got[-1].id)
    r = await http.post("/api/scheduler/phase", json={"targets": [{"kind": "pickup", "x": "nan", "y": 0}]})
    assert r.status_code == 422


def test_compare_policies_reproduces_the_ranking() -> None:
    """examples/compare_policies.py on one seed: the scheduler switches at A, in transit, at B,
    and rigid-at-pick-up beats flexible-only there (the paper's result)."""
    import importlib.util
    import sys

    path = ROOT / "examples" / "compare_policies.py"
    spec = importlib.util.spec_from_file_location("compare_policies", path)
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules["compare_policies"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    runs = {r.strategy: r for r in mod.compare(1, serial=True)}  # seed 0, one FullModel per run
    sched, flex = runs["scheduler"], runs["flexible"]
    assert sched.switches >= 3
    assert sched.tip_osc_pickup_m < 0.8 * flex.tip_osc_pickup_m


async def test_a_refused_switch_is_reported_and_retried_not_believed(chain: Chain) -> None:
    """The real node, its Arduino's port closed (a pulled USB cable: states go on with serial:
    false): the stiffness service refuses every switch (503 "unavailable"). The scheduler reports
    it, does not take the link as switched and retries; with the Arduino back, a retry lands."""
    gs, http, svc = chain.gs, chain.http, chain.gs.services.get("scheduler", SchedulerService)
    assert svc is not None
    port = int(chain.node.serial_url.rsplit(":", 1)[1])
    chain.hw.stop_serving()
    await wait_for(lambda: not gs.links.monitors["vsl"].up(), 10, what="the VSL link down (serial: false)")
    gs.bus.publish("vehicle/attitude", Attitude(0, 0, 0, 0, 0, 0, 0))
    r = await http.post("/api/scheduler", json={"enabled": True, "policy": "phase"})
    assert r.status_code == 200
    r = await http.post("/api/scheduler/phase", json={"phase": "pickup"})
    assert r.status_code == 200

    def done() -> list[dict]:
        return [e for e in svc.history if e["result"] is not None]

    await wait_for(lambda: len(done()) >= 2, 30, what=lambda: f"two answered switches ({svc.history})")
    assert all(e["mode"] == "rigid" and e["result"] == "unavailable" for e in done()), done()
    failed = [a for a in gs.alarms.listed() if a.id == "scheduler.failed"]
    assert failed and "unavailable" in failed[-1].text
    assert (await http.get("/api/scheduler")).json()["commanded"] != "rigid"
    assert chain.node.commands_ok == 0 and chain.hw.target == 0  # nothing reached the Arduino
    # the control: the cable back in, the node reconnects, and the next retry is taken
    chain.hw.serve_tcp(port=port)
    await wait_for(lambda: gs.links.monitors["vsl"].up(), 20, what="the VSL link up again")
    await wait_for(lambda: done()[-1]["result"] == "accepted", 30,
                   what=lambda: f"a retry accepted ({svc.history})")
    assert done()[-1]["mode"] == "rigid"
    await taken(chain, RIGID, done()[-1]["id"])
    assert (await http.get("/api/scheduler")).json()["commanded"] == "rigid"
