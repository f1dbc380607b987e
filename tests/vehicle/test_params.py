"""The parameter cache (groundstation/vehicle/params.py) over real loopback UDP.

The autopilot is the simulated aircraft (`sim.aircraft.AircraftEndpoint`: ArduCopter's parameter
protocol over its own table) or a scripted peer (a list with gaps, a set never echoed, a set
echoed with another value).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import pytest

from groundstation.devices.mavlink.link import mavlink
from groundstation.sim.aircraft import AircraftEndpoint
from groundstation.sim.dynamics import FullModel
from groundstation.vehicle.params import ParamError
from tests.support.waiting import wait_until_async
from tests.vehicle.test_vehicle import Peer, StandInModel, config, start_gs

REAL32, INT8 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT8


@pytest.fixture
async def sim_vehicle() -> AsyncIterator[tuple[Any, Any, AircraftEndpoint]]:
    gs, svc, port = await start_gs(config())
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05  # the test's 0.5 s link timeout
    await ac.start()
    try:
        await wait_until_async(lambda: svc.connected, 5, "the simulated autopilot's heartbeat")
        yield gs, svc, ac
    finally:
        await ac.stop()
        await gs.stop()


class ParamPeer(Peer):
    """A scripted autopilot with a parameter table.

    Args:
        drop_in_list: indices left out of the answer to PARAM_REQUEST_LIST (a lossy radio).
        echo_set: "yes" (echo the value set), "no" (never answer a PARAM_SET), or a float to echo
            instead of the value set (an autopilot that kept or clamped it).
    """

    def __init__(self, port: int, table: dict[str, tuple[float, int]], drop_in_list: set[int] | None = None,
                 echo_set: str | float = "yes") -> None:
        super().__init__(port)
        self.table = dict(table)
        self.drop = set(drop_in_list or ())
        self.echo_set = echo_set
        self.reads_by_index: list[int] = []
        self.sets: list[tuple[str, float, int]] = []

    def _value(self, name: str, index: int) -> None:
        value, ptype = self.table[name]
        self.link.send(self.link.mav.param_value_encode(name.encode(), value, ptype, len(self.table), index))

    def _on(self, m: Any) -> None:
        super()._on(m)
        t = m.get_type()
        names = list(self.table)
        if t == "PARAM_REQUEST_LIST":
            for i, n in enumerate(names):
                if i not in self.drop:
                    self._value(n, i)
        elif t == "PARAM_REQUEST_READ":
            if m.param_index >= 0:
                self.reads_by_index.append(int(m.param_index))
                if m.param_index < len(names):
                    self._value(names[m.param_index], int(m.param_index))
            else:
                name = m.param_id.split("\x00")[0]
                if name in self.table:
                    self._value(name, names.index(name))
        elif t == "PARAM_SET":
            name = m.param_id.split("\x00")[0]
            self.sets.append((name, float(m.param_value), int(m.param_type)))
            if name not in self.table or self.echo_set == "no":
                return
            if self.echo_set == "yes":
                self.table[name] = (float(m.param_value), self.table[name][1])
            else:
                self.table[name] = (float(self.echo_set), self.table[name][1])
            self._value(name, 65535)


TABLE = {f"P_{i:02d}": (float(i), REAL32) for i in range(12)} | {"WPNAV_ACCEL": (250.0, REAL32),
                                                                   "FRAME_CLASS": (1.0, INT8)}


async def scripted(port: int, **kw: Any) -> ParamPeer:
    peer = ParamPeer(port, TABLE, **kw)
    await peer.start()
    return peer


# ------------------------------------------------------------------ the simulated aircraft


async def test_read_set_and_read_back_on_the_simulated_autopilot(sim_vehicle: Any) -> None:
    gs, svc, ac = sim_vehicle
    assert await svc.params.read("WPNAV_ACCEL", timeout_s=3.0) == 250.0
    assert svc.params.get("WPNAV_ACCEL") == 250.0  # cached from that PARAM_VALUE
    assert await svc.params.set("WPNAV_ACCEL", 150.0, timeout_s=3.0) == 150.0
    assert ac.params["WPNAV_ACCEL"] == 150.0  # the autopilot's own table changed
    assert ac.stats["param_set"] == 1  # confirmed on the first echo: sent once
    assert await svc.params.read("WPNAV_ACCEL", timeout_s=3.0) == 150.0


async def test_full_list_from_the_simulated_autopilot(sim_vehicle: Any) -> None:
    gs, svc, ac = sim_vehicle
    assert not svc.params.complete
    await svc.params.fetch_all(timeout_s=10.0)
    prog = svc.params.progress()
    assert prog["complete"] and prog["received"] == prog["total"] == len(ac.params)
    assert {n: svc.params.get(n) for n in ac.params} == ac.params
    assert svc.params.entry("FRAME_CLASS").type == INT8  # the type the autopilot declares
    # with the whole list known, an unknown name is known to be unknown at once
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    with pytest.raises(ParamError) as err:
        await svc.params.read("NO_SUCH_PARAM", timeout_s=5.0)
    assert err.value.kind == "unknown" and "list of" in err.value.detail and loop.time() - t0 < 1.0


async def test_bad_values_are_refused_before_anything_is_sent(sim_vehicle: Any) -> None:
    gs, svc, ac = sim_vehicle
    await svc.params.read("FRAME_CLASS", 3.0)
    await svc.params.read("WPNAV_ACCEL", 3.0)
    for name, value, why in [("FRAME_CLASS", 2.5, "integer"), ("FRAME_CLASS", 300, "-128..127"),
                             ("WPNAV_ACCEL", 5000.0, "50..500"), ("WPNAV_ACCEL", float("nan"), "finite"),
                             ("WPNAV_ACCEL", True, "finite")]:
        with pytest.raises(ParamError) as err:
            await svc.params.set(name, value, 2.0)
        assert err.value.kind == "invalid" and why in err.value.detail
    assert ac.stats.get("param_set", 0) == 0
    assert ac.params["FRAME_CLASS"] == 1.0 and ac.params["WPNAV_ACCEL"] == 250.0
    # positive control: a value in range of the right type goes through
    assert await svc.params.set("FRAME_CLASS", 2, 3.0) == 2.0
    assert ac.params["FRAME_CLASS"] == 2.0


async def test_unknown_parameter(sim_vehicle: Any) -> None:
    gs, svc, ac = sim_vehicle
    with pytest.raises(ParamError) as err:
        await svc.params.read("NO_SUCH_PARAM", 0.6)
    assert err.value.kind == "unknown"
    with pytest.raises(ParamError) as err:
        await svc.params.set("NO_SUCH_PARAM", 1.0, 1.2)
    assert err.value.kind == "unknown"
    with pytest.raises(ParamError) as err:
        await svc.params.read("BAD NAME!", 0.6)
    assert err.value.kind == "unknown" and "not a parameter name" in err.value.detail
    assert ac.stats.get("param_set", 0) == 0


async def test_no_vehicle_is_unavailable() -> None:
    gs, svc, port = await start_gs(config())
    try:
        with pytest.raises(ParamError) as err:
            await svc.params.read("WPNAV_ACCEL", 0.5)
        assert err.value.kind == "unavailable"
        await svc.params.fetch_all(timeout_s=0.5)
        assert svc.params.fetch_error and not svc.params.complete
    finally:
        await gs.stop()


async def test_wpnav_accel_changes_the_simulated_guided_acceleration() -> None:
    model = FullModel()
    ac = AircraftEndpoint(model, url="udpout:127.0.0.1:9", step_model=False)
    assert ac.params["WPNAV_ACCEL"] == pytest.approx(model.params.position.accel_xy_max * 100)
    msg = ac.link.mav.param_set_encode(1, 1, b"WPNAV_ACCEL", 100.0, REAL32)
    msg._type = "PARAM_SET"
    ac._handle(msg)
    assert model.params.position.accel_xy_max == pytest.approx(1.0)
    assert ac.params["WPNAV_ACCEL"] == 100.0



def _transit_s(accel_cmss: float) -> float:
    """The emulated ArduPilot's 8 m GUIDED move (to within 0.5 m) at WPNAV_ACCEL `accel_cmss`."""
    model = FullModel()
    ac = AircraftEndpoint(model, url="udpout:127.0.0.1:9", step_model=False)
    msg = ac.link.mav.param_set_encode(1, 1, b"WPNAV_ACCEL", accel_cmss, REAL32)
    msg._type = "PARAM_SET"
    ac._handle(msg)
    for _ in range(100):
        model.step(0.01)
    y0 = float(model.position[1])
    model.position_setpoint = [float(model.position[0]), y0 + 8.0, float(model.position[2])]
    t = 0.0
    while abs(float(model.position[1]) - (y0 + 8.0)) > 0.5 and t < 60.0:
        model.step(0.01)
        t += 0.01
    return t


def test_the_emulated_autopilot_flies_with_wpnav_accel() -> None:
    # as ArduCopter SITL flew it (tests/vehicle/test_params_sitl.py: 3.7 s and 7.0 s)
    fast, slow = _transit_s(250.0), _transit_s(60.0)
    assert 3.0 < fast < 4.5 and 6.0 < slow < 8.5, (fast, slow)


# ------------------------------------------------------------------ scripted autopilots


async def test_gaps_in_the_list_are_read_again_by_index() -> None:
    gs, svc, port = await start_gs(config())
    peer = await scripted(port, drop_in_list={2, 5, 13})
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer's heartbeat")
        await svc.params.fetch_all(timeout_s=10.0, quiet_s=0.3)
        assert svc.params.complete, svc.params.progress()
        assert sorted(set(peer.reads_by_index)) == [2, 5, 13]  # only the gaps were asked again
        assert svc.params.rerequested >= 3
        assert {n: svc.params.get(n) for n in TABLE} == {n: v for n, (v, _) in TABLE.items()}
    finally:
        await peer.stop()
        await gs.stop()


async def test_a_set_never_echoed_times_out() -> None:
    gs, svc, port = await start_gs(config())
    peer = await scripted(port, echo_set="no")
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer's heartbeat")
        with pytest.raises(ParamError) as err:
            await svc.params.set("WPNAV_ACCEL", 120.0, timeout_s=1.2)
        assert err.value.kind == "timeout"
        assert [s[0] for s in peer.sets] == ["WPNAV_ACCEL"] * svc.params.attempts  # retried, then given up
        assert svc.params.get("WPNAV_ACCEL") == 250.0  # the cache keeps what the autopilot said
    finally:
        await peer.stop()
        await gs.stop()


async def test_a_set_echoed_with_another_value_is_refused() -> None:
    gs, svc, port = await start_gs(config())
    peer = await scripted(port, echo_set=200.0)
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer's heartbeat")
        with pytest.raises(ParamError) as err:
            await svc.params.set("WPNAV_ACCEL", 120.0, timeout_s=1.2)
        assert err.value.kind == "refused" and err.value.value == 200.0
        assert svc.params.get("WPNAV_ACCEL") == 200.0
        assert peer.sets[0] == ("WPNAV_ACCEL", 120.0, REAL32)  # sent with the autopilot's type
    finally:
        await peer.stop()
        await gs.stop()


async def test_watchers_see_every_value_and_bad_values_are_counted() -> None:
    gs, svc, port = await start_gs(config())
    peer = await scripted(port)
    seen: list[str] = []
    stop = svc.params.watch(lambda p: seen.append(p.name))
    try:
        await wait_until_async(lambda: svc.connected, 5, "the peer's heartbeat")
        n = len(TABLE) + 1  # an echo as after a set: the table's count, no index
        peer.link.send(peer.link.mav.param_value_encode(b"BATT_LOW_VOLT", float("nan"), REAL32, n, 65535))
        peer.link.send(peer.link.mav.param_value_encode(b"BATT_LOW_VOLT", 21.5, REAL32, n, 65535))
        await wait_until_async(lambda: svc.params.get("BATT_LOW_VOLT") == 21.5, 3, "BATT_LOW_VOLT")
        assert svc.params.rejected == 1 and seen == ["BATT_LOW_VOLT"]
        stop()
        await svc.params.read("P_01", 2.0)
        assert seen == ["BATT_LOW_VOLT"]
    finally:
        await peer.stop()
        await gs.stop()
        await asyncio.sleep(0)
