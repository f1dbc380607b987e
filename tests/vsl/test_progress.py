"""The stiffness service's step bookkeeping, fed states by hand: the races a slow machine finds."""

from __future__ import annotations

import time

from groundstation.core.config import Config
from groundstation.core.station import Station
from groundstation.devices.vsl.payloads import VslState
from groundstation.vsl.service import Stiffness


def state(target: float, sigma: float, moving: bool = False, cmd: str | None = None) -> VslState:
    return VslState(time.time(), target, sigma, 0, 0, 9.8, moving, None, cmd)


def service(**stiffness: float) -> tuple[Station, Stiffness]:
    gs = Station(Config(sections={"stiffness": dict(stiffness)}))
    svc = Stiffness(gs)
    gs.bus.listen("vsl/state", svc._on_state)
    return gs, svc


def test_a_state_from_before_the_command_does_not_finish_the_step() -> None:
    gs, svc = service(transition_s=0.2, min_timeout_s=0.3)
    gs.bus.publish("vsl/state", state(0.0, 0.0))
    svc._begin(1.0, "c1")
    # the progress tick runs before the node's next state: the latest state still shows the
    # old target, at rest and "reached"; the step is not done
    p = svc.progress()
    assert p is not None and p.sigma_target == 1.0 and p.progress < 1.0
    assert svc.step is not None and not svc.step.reached
    # the node confirms and does not move: late after the limit
    gs.bus.publish("vsl/state", state(1.0, 0.0, moving=True, cmd="c1"))
    assert svc.step.confirmed
    svc.step.t0 -= 0.31
    svc.progress()
    assert gs.alarms.is_active("vsl.timeout")


def test_a_confirmed_step_at_its_target_is_done() -> None:
    gs, svc = service(transition_s=0.2, min_timeout_s=0.3)
    gs.bus.publish("vsl/state", state(0.0, 0.0))
    svc._begin(1.0, "c1")
    gs.bus.publish("vsl/state", state(1.0, 1.0, cmd="c1"))
    p = svc.progress()
    assert p is not None and p.progress == 1.0 and p.eta_s == 0.0
    assert svc.step is not None and svc.step.reached
    svc.step.t0 -= 10
    svc.progress()
    assert not gs.alarms.is_active("vsl.timeout")


def test_a_command_the_node_never_takes_is_alarmed_not_silently_dropped() -> None:
    gs, svc = service(transition_s=0.2, min_timeout_s=0.3)
    gs.bus.publish("vsl/state", state(0.0, 0.0))
    svc._begin(0.5, "c1")
    assert svc.step is not None
    svc.step.t0 -= 1.5  # more than a second, and the node's states still show the old target
    gs.bus.publish("vsl/state", state(0.0, 0.0))
    assert gs.alarms.is_active("vsl.timeout")
    svc.progress()  # the old target, at rest, is "reached": the alarm stays all the same
    assert gs.alarms.is_active("vsl.timeout")
    text = next(a.text for a in gs.alarms.listed() if a.id == "vsl.timeout")
    assert "did not take the command to sigma 0.50" in text
    # the command arrives after all (a broker that delivered it late): the alarm clears
    gs.bus.publish("vsl/state", state(0.5, 0.1, moving=True, cmd="c1"))
    assert not gs.alarms.is_active("vsl.timeout")
    # and a new command clears it too
    svc._begin(0.0, "c2")
    assert not gs.alarms.is_active("vsl.timeout")
