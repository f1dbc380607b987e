"""The battery alarm, from the autopilot (vehicle/battery.py): against the real ArduCopter SITL
(a 3S pack, 12.6 V full) and against our simulated aircraft (`groundstation sim`'s, the paper's
6S pack).

- SITL at full charge: no battery alarm; the cell count (3) and the thresholds in effect come
  from the vehicle (BATT_LOW_VOLT 10.5 V from the autopilot, BATT_CRT_VOLT/BATT_*_MAH 0: off), and
  `/api/state` says so.
- Then SITL's own battery is made low with PARAM_SET (SIM_BATT_VOLTAGE 11.0 V under a BATT_LOW_VOLT
  of 11.5 V, BATT_LOW_TIMER 2 s): the alarm comes when ArduCopter says so (its "PreArm: Battery 1
  low voltage failsafe"), and not before, though the voltage was under the threshold at once.
- Armed, the same pack: ArduCopter's battery failsafe ("Battery 1 is low ...") and BATTERY_STATUS
  charge_state LOW are the alarm.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import Alarm, StatusText
from groundstation.vehicle.battery import ALARM_ID, BatterySettings, BatteryWatch
from tests.support.ports import free_udp_port
from tests.support.sitl import SITL_SKIP, sitl_process
from tests.support.waiting import wait_until_async


async def _until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    await wait_until_async(pred, timeout_s, what)


def _battery(gs: GroundStation) -> dict[str, Any]:
    return gs.extras["battery"]()


@pytest.mark.slow
@pytest.mark.timeout(240)
@SITL_SKIP
async def test_real_arducopter_full_pack_is_no_alarm_and_its_low_battery_is_when_it_says_so() -> None:
    port = free_udp_port()
    gs = GroundStation(Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0",
                              sections={"mavlink": {"link_timeout_s": 3.0}}),
                       services=["groundstation.vehicle"])
    # in order of publication: listening before the battery watch does, a text is listed
    # before any alarm raised from it
    events: list[tuple[float, str, Any]] = []
    gs.bus.listen("vehicle/statustext", lambda t, m: events.append((time.monotonic(), "text", m)))
    gs.bus.listen("alarm", lambda t, a: events.append((time.monotonic(), "alarm", a)))
    gs.bus.listen("vehicle/battery", lambda t, m: events.append((time.monotonic(), "battery", m)))
    await gs.start()
    proc = sitl_process(port, speedup=5).start()
    try:
        svc = gs.services["vehicle"]
        await _until(lambda: svc.connected, 60, "SITL's heartbeat")
        await _until(lambda: _battery(gs)["params_read"] >= 1 and _battery(gs)["voltage_v"] is not None,
                     60, "the BATT_* parameters read and a battery reading")
        await asyncio.sleep(3.0)  # 15 s of the autopilot's time at full charge
        b = _battery(gs)
        assert b["level"] == "ok" and b["charge_state"] == "ok", b
        assert b["cells"] == 3 and b["cells_source"] == "estimated from the pack voltage", b
        assert b["voltage_v"] == pytest.approx(12.6, abs=0.05)
        th = b["thresholds"]
        assert th["warn_v"] == {"value": pytest.approx(10.5), "source": "autopilot BATT_LOW_VOLT"}
        assert th["critical_v"] == {"value": None, "source": "autopilot BATT_CRT_VOLT = 0 (off)"}
        assert th["warn_pct"]["value"] is None and "BATT_LOW_MAH = 0" in th["warn_pct"]["source"]
        assert b["params"]["BATT_CAPACITY"] == pytest.approx(3300)
        assert not any(a.id == ALARM_ID for a in gs.alarms.listed())

        # a real low battery: ArduCopter's simulated pack under its own threshold
        t_set = time.monotonic()
        assert await svc.params.set("BATT_LOW_TIMER", 2.0) == pytest.approx(2.0)
        assert await svc.params.set("BATT_LOW_VOLT", 11.5) == pytest.approx(11.5)
        assert await svc.params.set("SIM_BATT_VOLTAGE", 11.0) == pytest.approx(11.0)
        await _until(lambda: _battery(gs)["thresholds"]["warn_v"]["value"] == pytest.approx(11.5), 10,
                     "the new BATT_LOW_VOLT followed from its PARAM_VALUE")
        await _until(lambda: gs.alarms.is_active(ALARM_ID), 60, "the battery alarm")
        b = _battery(gs)
    finally:
        proc.stop()
        await gs.stop()
    # the voltage went under 11.5 V before the autopilot judged it ...
    i_under = next(i for i, (t, kind, m) in enumerate(events)
                   if kind == "battery" and t >= t_set and m.voltage_v < 11.5)
    said = [i for i, (_, kind, m) in enumerate(events) if kind == "text" and isinstance(m, StatusText)
            and "Battery 1 low voltage failsafe" in m.text]
    raised = [i for i, (_, kind, a) in enumerate(events) if kind == "alarm" and isinstance(a, Alarm)
              and a.id == ALARM_ID and a.active]
    assert said and raised, [m for _, k, m in events if k == "text"]
    # ... and the alarm came when ArduCopter said so (after its BATT_LOW_TIMER), not before
    assert i_under < said[0] < raised[0], (i_under, said[0], raised[0])
    under_s = events[said[0]][0] - events[i_under][0]
    assert under_s > 0.2, under_s  # the 2 s timer at speedup 5: the voltage was low that long first
    alarm = events[raised[0]][2]
    assert alarm.severity == "warning" and "the autopilot says so" in alarm.text
    assert b["level"] == "warning" and b["judge"] == "autopilot", b
    assert "low voltage failsafe" in (b["autopilot_text"] or "")


@pytest.mark.parametrize(("start", "want"), [(1.0, "ok"), (0.25, "warning"), (0.0, "critical")])
async def test_simulated_6s_aircraft_full_then_low_by_its_own_thresholds(start: float, want: str) -> None:
    """`groundstation sim`'s aircraft (the paper's 6S, SYS_STATUS and BATTERY_STATUS with cells and
    no charge_state): the cell count from BATTERY_STATUS, the thresholds from its BATT_* table;
    full: no alarm; at 25 % (under its BATT_LOW_MAH, 30 % of BATT_CAPACITY): low; empty: critical."""
    from groundstation.sim.aircraft import AircraftEndpoint
    from tests.vehicle.test_telemetry_health import DrainingModel

    port = free_udp_port()
    gs = GroundStation(Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0",
                              sections={"battery": {"sag_s": 0.5}}),
                       services=["groundstation.vehicle"])
    await gs.start()
    ac = AircraftEndpoint(DrainingModel(1.0), url=f"udpout:127.0.0.1:{port}", step_model=True,
                          battery_start=start)
    await ac.start()
    try:
        await _until(lambda: _battery(gs)["params_read"] >= 1 and _battery(gs)["cells"] == 6, 20,
                     "the simulated aircraft's BATT_* parameters and cells")
        if want == "ok":
            await asyncio.sleep(1.5)
        else:
            await _until(lambda: gs.alarms.is_active(ALARM_ID), 10, "the battery alarm")
        b = _battery(gs)
        active = gs.alarms.is_active(ALARM_ID)
    finally:
        await ac.stop()
        await gs.stop()
    assert b["cells_source"] == "BATTERY_STATUS cell voltages"
    assert b["thresholds"]["warn_v"] == {"value": pytest.approx(21.0), "source": "autopilot BATT_LOW_VOLT"}
    assert b["thresholds"]["critical_v"]["value"] == pytest.approx(19.8)
    assert b["level"] == want, b
    if want == "ok":
        assert b["voltage_v"] > 24.5 and not active
    else:
        assert b["judge"] == "ground station" and b["sag_s"]["source"] == "[battery] sag_s"
        assert b["thresholds"]["warn_pct"] == {"value": pytest.approx(30.0),
                                               "source": "autopilot BATT_LOW_MAH / BATT_CAPACITY"}


def test_settings_override_only_when_set() -> None:
    class Gs:
        class alarms:  # noqa: N801 - a stand-in namespace
            raised: dict[str, str] = {}

            @classmethod
            def raise_(cls, i: str, sev: str, src: str, text: str) -> None:
                cls.raised[i] = sev

            @classmethod
            def clear(cls, i: str) -> None:
                cls.raised.pop(i, None)

            @classmethod
            def is_active(cls, i: str) -> bool:
                return i in cls.raised

    w = BatteryWatch(Gs(), BatterySettings(warn_cell_v=3.7))  # type: ignore[arg-type]
    w.params.update({"BATT_LOW_VOLT": 10.5, "BATT_CRT_VOLT": 0.0, "BATT_LOW_MAH": 330.0,
                     "BATT_CRT_MAH": 0.0, "BATT_CAPACITY": 3300.0})
    from groundstation.core.messages import Battery

    w.update(Battery(0.0, 12.6, 1.0, 100.0, 1, ()), 0.0)
    th = w.thresholds()
    assert th["warn_v"].value == pytest.approx(3.7 * 3) and th["warn_v"].source.startswith("[battery] warn_cell_v")
    assert th["warn_pct"].value == pytest.approx(10.0) and th["warn_pct"].source == "autopilot BATT_LOW_MAH / BATT_CAPACITY"
    assert th["critical_v"].value is None
    # the autopilot reports charge_state: it judges its own thresholds, only the override is compared here
    assert sorted(w._compared(th)) == ["warn_v"]
    assert w.level == "ok" and not Gs.alarms.raised


class _Gs:
    """The two parts of a station the battery watch uses: a real bus and a real alarm list."""

    def __init__(self) -> None:
        from groundstation.core.alarms import Alarms
        from groundstation.core.bus import Bus

        self.bus = Bus()
        self.alarms = Alarms(self.bus)


def test_the_autopilots_charge_state_and_failsafe_text_are_honoured() -> None:
    from groundstation.core.messages import Battery

    gs = _Gs()
    w = BatteryWatch(gs, BatterySettings())  # type: ignore[arg-type]
    w.install()
    w.params.update({"BATT_LOW_VOLT": 10.5, "BATT_CRT_VOLT": 0.0, "BATT_LOW_MAH": 0.0,
                     "BATT_CRT_MAH": 0.0, "BATT_CAPACITY": 3300.0})
    # a full 3S pack whose autopilot says OK: no alarm (the old 6S assumption called it CRITICAL)
    gs.bus.publish("vehicle/battery", Battery(0.0, 12.6, 0.5, 100.0, 1, ()))
    assert w.level == "ok" and gs.alarms.listed() == []
    # under BATT_LOW_VOLT, but the autopilot (which judges its own thresholds) still says OK: no alarm
    for _ in range(3):
        gs.bus.publish("vehicle/battery", Battery(0.0, 10.4, 0.5, 100.0, 1, ()))
    assert w.level == "ok" and not gs.alarms.is_active(ALARM_ID)
    # its battery failsafe, armed: the STATUSTEXT first, then charge_state LOW
    gs.bus.publish("vehicle/statustext", StatusText(0.0, 4, "Battery 1 is low 10.40V used 0 mAh"))
    a = next(a for a in gs.alarms.listed() if a.id == ALARM_ID)
    assert a.severity == "warning" and "Battery 1 is low" in a.text and w.judge == "autopilot"
    gs.bus.publish("vehicle/battery", Battery(0.0, 10.3, 20.0, 100.0, 2, ()))
    assert w.level == "warning"
    gs.bus.publish("vehicle/battery", Battery(0.0, 10.0, 20.0, 100.0, 3, ()))  # CRITICAL
    a = next(a for a in gs.alarms.listed() if a.id == ALARM_ID)
    assert a.severity == "critical" and "land now" in a.text and "charge state critical" in a.text
    # a pack swapped on the ground: the autopilot says OK again, the alarm clears
    w._text_at -= 10.0
    gs.bus.publish("vehicle/battery", Battery(0.0, 12.6, 0.5, 100.0, 1, ()))
    assert w.level == "ok" and not gs.alarms.is_active(ALARM_ID)


def test_an_autopilot_without_charge_state_is_judged_by_its_own_thresholds() -> None:
    from groundstation.core.messages import Battery

    gs = _Gs()
    w = BatteryWatch(gs, BatterySettings(sag_s=0.0))  # type: ignore[arg-type]
    w.install()
    w.params.update({"BATT_LOW_VOLT": 21.0, "BATT_CRT_VOLT": 19.8, "BATT_LOW_MAH": 1100.0,
                     "BATT_CRT_MAH": 0.0, "BATT_CAPACITY": 5500.0})
    cells = (4.2,) * 6
    assert w.update(Battery(0.0, 25.2, 1.0, 100.0, 0, cells), 0.0) == "ok"  # full: never an alarm
    assert w.update(Battery(0.0, 22.0, 1.0, 19.0, 0, cells), 1.0) == "warning"  # under 1100/5500 = 20 %
    assert "20 % (autopilot BATT_LOW_MAH / BATT_CAPACITY)" in next(
        a.text for a in gs.alarms.listed() if a.id == ALARM_ID)
    assert w.update(Battery(0.0, 19.7, 1.0, 19.0, 0, cells), 2.0) == "critical"  # under BATT_CRT_VOLT
    assert w.state()["cells"] == 6 and w.state()["critical_cell_v"] == pytest.approx(3.3)


@pytest.mark.slow
@pytest.mark.parametrize(("start_pct", "want"), [("100", "ok"), ("25", "warning")])
def test_groundstation_sim_processes_6s_pack(tmp_path: Any, start_pct: str, want: str) -> None:
    """`groundstation run` beside `groundstation sim --battery-start N` (the paper's 6S): full,
    no alarm; at 25 %, the warning, from the simulated autopilot's BATT_LOW_MAH."""
    from tests.support.procs import GsProcess, Ports, Process, sim_args
    from tests.support.waiting import wait_for, wait_until

    p = Ports()
    gs = GsProcess(p, tmp_path, vehicle="bat").start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", "bat", ["--leader", "none", "--battery-start", start_pct]),
                  tmp_path / "sim.log").start()
    try:
        b = wait_for(lambda: (lambda s: s if s["params_read"] >= 1 and s["cells"] == 6 else None)(
            gs.state()["battery"]), 90, "the simulated autopilot's BATT_* parameters and its 6 cells")
        if want == "ok":
            time.sleep(2.0)  # two more BATTERY_STATUS at 1 Hz: still no alarm
        else:
            wait_until(lambda: any(a["id"] == ALARM_ID for a in gs.state()["alarms"]), 30, "the battery alarm")
        s = gs.state()
    finally:
        sim.stop()
        gs.stop()
    b = s["battery"]
    assert b["level"] == want, b
    assert b["cells_source"] == "BATTERY_STATUS cell voltages"
    assert b["thresholds"]["warn_pct"]["source"] == "autopilot BATT_LOW_MAH / BATT_CAPACITY"
    alarms = [a for a in s["alarms"] if a["id"] == ALARM_ID]
    if want == "ok":
        assert alarms == [] and b["voltage_v"] > 24.5
    else:
        assert alarms[0]["severity"] == "warning" and "25 %" in alarms[0]["text"]


@pytest.mark.slow
@pytest.mark.timeout(240)
@SITL_SKIP
async def test_real_arducopter_armed_battery_failsafe_charge_state_is_the_alarm() -> None:
    """Armed (on the ground, DISARM_DELAY 0, BATT_FS_LOW_ACT 0: no action), SITL's pack under
    BATT_LOW_VOLT: ArduCopter's failsafe ("Battery 1 is low ...") and its BATTERY_STATUS
    charge_state LOW are the alarm, and not before them."""
    from groundstation.core.messages import ArmCommand, Battery

    port = free_udp_port()
    gs = GroundStation(Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0",
                              sections={"mavlink": {"link_timeout_s": 3.0}}),
                       services=["groundstation.vehicle"])
    events: list[tuple[str, Any]] = []  # in order of publication (listening before the watch)
    gs.bus.listen("vehicle/statustext", lambda t, m: events.append(("text", m)))
    gs.bus.listen("vehicle/battery", lambda t, m: events.append(("battery", m)))
    gs.bus.listen("alarm", lambda t, a: events.append(("alarm", a)))
    await gs.start()
    proc = sitl_process(port, speedup=5).start()
    try:
        svc = gs.services["vehicle"]
        await _until(lambda: svc.connected and _battery(gs)["params_read"] >= 1, 60, "SITL and its BATT_*")
        assert await svc.params.set("DISARM_DELAY", 0.0) == 0.0
        assert await svc.params.set("BATT_FS_LOW_ACT", 0.0) == 0.0
        deadline = time.monotonic() + 120
        while not (await gs.bus.request("cmd/vehicle/arm", ArmCommand(True), timeout_s=10)).ok:
            assert time.monotonic() < deadline, "SITL never armed"
            await asyncio.sleep(1.0)
        assert not gs.alarms.is_active(ALARM_ID) and _battery(gs)["charge_state"] == "ok"
        n0 = len(events)
        assert await svc.params.set("BATT_LOW_TIMER", 2.0) == pytest.approx(2.0)
        assert await svc.params.set("BATT_LOW_VOLT", 11.5) == pytest.approx(11.5)
        assert await svc.params.set("SIM_BATT_VOLTAGE", 11.0) == pytest.approx(11.0)
        await _until(lambda: gs.alarms.is_active(ALARM_ID), 60, "the battery alarm")
        await _until(lambda: _battery(gs)["charge_state"] == "low", 10, "charge_state LOW")
        b = _battery(gs)
        await gs.bus.request("cmd/vehicle/arm", ArmCommand(False, force=True), timeout_s=10)
    finally:
        proc.stop()
        await gs.stop()
    later = events[n0:]
    i_under = next(i for i, (k, m) in enumerate(later) if k == "battery" and m.voltage_v < 11.5)
    i_said = next(i for i, (k, m) in enumerate(later)
                  if (k == "text" and "Battery 1 is low" in m.text)
                  or (k == "battery" and isinstance(m, Battery) and m.charge_state == 2))
    i_alarm = next(i for i, (k, a) in enumerate(later) if k == "alarm" and a.id == ALARM_ID and a.active)
    assert i_under < i_said < i_alarm, (i_under, i_said, i_alarm)
    assert b["judge"] == "autopilot" and b["level"] == "warning", b
    said = [m.text for k, m in later if k == "text" and "Battery 1" in m.text]
    assert any(t.startswith("Battery 1 is low") for t in said), said  # ArduCopter's failsafe text
