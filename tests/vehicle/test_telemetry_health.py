"""The top bar's telemetry (EKF, GPS, sensors, radio) and the battery alarms, through real MAVLink
from the simulated aircraft into `/api/state`."""

from __future__ import annotations

import math
from typing import Any

import httpx
import pytest

from groundstation.core.config import ConfigError, build_dataclass
from groundstation.core.messages import Battery
from groundstation.devices.mavlink.link import mavlink
from groundstation.sim.aircraft import EKF_HEALTHY_FLAGS, AircraftEndpoint
from groundstation.vehicle.battery import ALARM_ID, BatterySettings, BatteryWatch
from groundstation.vehicle.service import ekf_flags_healthy
from tests.vehicle.test_vehicle import StandInModel, config, start_gs, wait_for


class DrainingModel(StandInModel):
    def __init__(self, frac: float) -> None:
        super().__init__()
        self.frac = frac

    def battery_fraction(self) -> float:
        return self.frac


async def test_health_and_low_battery_reach_the_state_and_the_alarms() -> None:
    cfg = config()
    cfg.sections["battery"] = {"warn_pct": 30, "critical_pct": 15, "sag_s": 0.0}
    gs, svc, port = await start_gs(cfg)
    model = DrainingModel(1.0)
    # a pack that started at 25 %: below the warning level from the first report
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{port}", step_model=True, battery_start=0.25)
    ac.intervals.update({"SYS_STATUS": 0.05, "EKF_STATUS_REPORT": 0.05, "RADIO_STATUS": 0.05,
                         "GPS_RAW_INT": 0.05})
    await ac.start()
    try:
        await wait_for(lambda: all(gs.bus.latest(t) for t in ("vehicle/ekf", "vehicle/gps", "vehicle/radio",
                                                            "vehicle/sensors", "vehicle/battery")), 10.0)
        await wait_for(lambda: gs.alarms.is_active(ALARM_ID), 10.0)
        warn = next(a for a in gs.alarms.listed() if a.id == ALARM_ID)
        async with httpx.AsyncClient() as c:
            state = (await c.get(f"http://127.0.0.1:{gs.http_port}/api/state")).json()
        model.frac = 0.85  # the pack drains on: 10 % left, below the critical level
        await wait_for(lambda: gs.alarms.is_active(ALARM_ID)
                       and next(a for a in gs.alarms.listed() if a.id == ALARM_ID).severity == "critical", 10.0)
        crit = next(a for a in gs.alarms.listed() if a.id == ALARM_ID)
    finally:
        await ac.stop()
        await gs.stop()
    veh = state["vehicle"]
    assert veh["ekf"]["healthy"] is True and veh["ekf"]["flags"] == EKF_HEALTHY_FLAGS
    assert veh["gps"]["fix_type"] == 3 and veh["gps"]["satellites"] == 14 and veh["gps"]["hdop"] == 0.8
    assert veh["sensors"]["unhealthy"] == []
    assert 20 <= veh["radio"]["rssi"] <= 254  # from the radio's own sysid, not the autopilot's
    assert state["battery"]["level"] == "warning" and state["battery"]["cells"] == 6
    assert warn.severity == "warning" and "25 %" in warn.text
    assert "CRITICAL" in crit.text and "land now" in crit.text


def test_battery_watch_levels_by_percent_and_by_cell_voltage_with_sag_and_hysteresis() -> None:
    class Alarms:
        def __init__(self) -> None:
            self.active: dict[str, tuple[str, str]] = {}

        def raise_(self, i: str, sev: str, src: str, text: str) -> None:
            self.active[i] = (sev, text)

        def clear(self, i: str) -> None:
            self.active.pop(i, None)

        def is_active(self, i: str) -> bool:
            return i in self.active

    class Gs:
        alarms = Alarms()

    gs: Any = Gs()
    w = BatteryWatch(gs, BatterySettings(cells=6, warn_cell_v=3.5, critical_cell_v=3.3, sag_s=2.0))
    assert w.update(Battery(0, 25.0, 1, 80.0), 0.0) == "ok"
    # a voltage sag under thrust: below warning for less than sag_s does not count
    assert w.update(Battery(0, 20.5, 40, 80.0), 1.0) == "ok"
    assert w.update(Battery(0, 20.5, 40, 80.0), 2.5) == "ok"  # 1.5 s below
    assert w.update(Battery(0, 20.5, 40, 80.0), 3.1) == "warning"  # 2.1 s below: 3.42 V/cell
    assert gs.alarms.active[ALARM_ID][0] == "warning"
    # back just above the threshold: still a warning (hysteresis), then clear with the margin
    assert w.update(Battery(0, 21.1, 1, 80.0), 4.0) == "warning"  # 3.517 V/cell < 3.55
    assert w.update(Battery(0, 21.6, 1, 80.0), 5.0) == "ok"
    assert not gs.alarms.is_active(ALARM_ID)
    # by percent: at once; unknown voltage (0 V) ignored
    assert w.update(Battery(0, 0.0, math.nan, 10.0), 6.0) == "critical"
    assert w.update(Battery(0, math.nan, math.nan, math.nan), 7.0) == "unknown"
    assert gs.alarms.active[ALARM_ID][0] == "critical"


def test_battery_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="critical_pct"):
        build_dataclass(BatterySettings, {"warn_pct": 10, "critical_pct": 20}, "[battery]")
    with pytest.raises(ConfigError, match="cells"):
        build_dataclass(BatterySettings, {"cells": 0}, "[battery]")


def test_ekf_flags() -> None:
    assert ekf_flags_healthy(EKF_HEALTHY_FLAGS)
    assert not ekf_flags_healthy(EKF_HEALTHY_FLAGS | mavlink.EKF_CONST_POS_MODE)
    assert not ekf_flags_healthy(mavlink.EKF_ATTITUDE | mavlink.EKF_VELOCITY_HORIZ)


def test_sim_and_demo_take_a_battery_start() -> None:
    import argparse

    from groundstation.commands import demo as demo_cmd
    from groundstation.commands import sim as sim_cmd
    from groundstation.core.config import Config

    p = argparse.ArgumentParser()
    sim_cmd.add_arguments(p)
    assert sim_cmd.options_from_args(p.parse_args(["--battery-start", "25"])).battery_start_pct == 25.0
    assert sim_cmd.options_from_args(p.parse_args([])).battery_start_pct == 100.0
    with pytest.raises(SystemExit, match="0..100"):
        sim_cmd.options_from_args(p.parse_args(["--battery-start", "120"]))
    d = argparse.ArgumentParser()
    demo_cmd.add_arguments(d)
    opts = demo_cmd.sim_options(Config(mavlink="udpin:127.0.0.1:14550"), d.parse_args(["--battery-start", "20"]))
    argv = demo_cmd.SimProcess(opts).argv()
    assert argv[argv.index("--battery-start") + 1] == "20"
    # the simulated pack reports from where it started, and drains on from there
    ac = AircraftEndpoint(DrainingModel(0.9), battery_start=0.2)
    assert ac._battery()[0] == pytest.approx(0.1)
