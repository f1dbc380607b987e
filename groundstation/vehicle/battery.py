"""Battery alarms: warn and critical thresholds by remaining % and by voltage per cell.

Listens to `vehicle/battery` (SYS_STATUS / BATTERY_STATUS, decoded by the vehicle service) and
raises the ground station's own alarm `battery.low`: severity "warning" below either warning
threshold, "critical" below either critical one. A percentage below its threshold counts at
once; a cell voltage must stay below its threshold for `sag_s` (a voltage sags for a moment
under a burst of thrust). The alarm clears once both values are back above the warning
thresholds by a margin (`clear_margin_pct`, `clear_margin_cell_v`), so a value hovering at a
threshold does not toggle it. Unknown values (NaN %, 0 V: no battery monitor) are ignored.

Settings: the `[battery]` table (`BatterySettings`); `/api/state` shows `battery` (the level,
the cell voltage and the thresholds in effect).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

from groundstation.core.config import ConfigError
from groundstation.core.messages import Battery

if TYPE_CHECKING:
    from groundstation.core.station import Station

Level = Literal["ok", "warning", "critical", "unknown"]
ALARM_ID = "battery.low"


@dataclass
class BatterySettings:
    """The `[battery]` table: the battery alarm's warn and critical thresholds, by % and by V per cell.

    Args:
        cells: cells in series (6 for the 6S pack); the voltage per cell is the pack's / cells.
        warn_pct, critical_pct: remaining charge, %, below which the alarm is a warning / critical.
        warn_cell_v, critical_cell_v: voltage per cell, V, likewise (LiPo under load).
        sag_s: how long a cell voltage must stay below a threshold before it counts.
        clear_margin_pct, clear_margin_cell_v: hysteresis above the warning thresholds to clear.
    """

    cells: int = 6
    warn_pct: float = 30.0
    critical_pct: float = 15.0
    warn_cell_v: float = 3.5
    critical_cell_v: float = 3.3
    sag_s: float = 2.0
    clear_margin_pct: float = 2.0
    clear_margin_cell_v: float = 0.05

    def check(self) -> None:
        if not 1 <= self.cells <= 24:
            raise ConfigError(f"[battery].cells: {self.cells} must be 1..24 (cells in series, e.g. 6)")
        for key in ("warn_pct", "critical_pct", "warn_cell_v", "critical_cell_v", "sag_s",
                    "clear_margin_pct", "clear_margin_cell_v"):
            v = getattr(self, key)
            if isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"[battery].{key}: {v!r} must be a number >= 0")
        if self.critical_pct > self.warn_pct:
            raise ConfigError(f"[battery]: critical_pct {self.critical_pct:g} is above warn_pct "
                              f"{self.warn_pct:g}; the critical level must be the lower one")
        if self.critical_cell_v > self.warn_cell_v:
            raise ConfigError(f"[battery]: critical_cell_v {self.critical_cell_v:g} is above warn_cell_v "
                              f"{self.warn_cell_v:g}; the critical level must be the lower one")


class BatteryWatch:
    """Turns `vehicle/battery` into the `battery.low` alarm (see the module docstring)."""

    def __init__(self, gs: Station, settings: BatterySettings) -> None:
        self.gs = gs
        self.s = settings
        self.level: Level = "unknown"
        self.cell_v: float | None = None
        self.pct: float | None = None
        self._below_since: dict[str, float] = {}  # "warning"/"critical" -> when the voltage went under

    def install(self) -> None:
        self.gs.bus.listen("vehicle/battery", self._on_battery)

    def _on_battery(self, topic: str, msg: Any) -> None:
        if isinstance(msg, Battery):
            self.update(msg, time.monotonic())

    def _volt_level(self, cell_v: float | None, now: float) -> Level:
        if cell_v is None:
            return "unknown"
        level: Level = "ok"
        for name, limit in (("warning", self.s.warn_cell_v), ("critical", self.s.critical_cell_v)):
            if cell_v < limit:
                since = self._below_since.setdefault(name, now)
                if now - since >= self.s.sag_s:
                    level = name  # type: ignore[assignment]
            else:
                self._below_since.pop(name, None)
        return level

    def update(self, bat: Battery, now: float) -> Level:
        """Take one battery message; raise, escalate or clear the alarm. Returns the level."""
        pct = bat.remaining_pct if math.isfinite(bat.remaining_pct) and bat.remaining_pct >= 0 else None
        volts = bat.voltage_v if math.isfinite(bat.voltage_v) and bat.voltage_v > 0.5 else None
        cell_v = volts / self.s.cells if volts is not None else None
        self.pct, self.cell_v = pct, cell_v
        by_pct: Level = "unknown" if pct is None else (
            "critical" if pct < self.s.critical_pct else "warning" if pct < self.s.warn_pct else "ok")
        by_volt = self._volt_level(cell_v, now)
        order = {"unknown": 0, "ok": 1, "warning": 2, "critical": 3}
        level: Level = max(by_pct, by_volt, key=lambda x: order[x])
        if level == "ok" and self.level in ("warning", "critical"):
            # clear only with a margin above the warning thresholds
            pct_clear = pct is None or pct >= self.s.warn_pct + self.s.clear_margin_pct
            volt_clear = cell_v is None or cell_v >= self.s.warn_cell_v + self.s.clear_margin_cell_v
            if not (pct_clear and volt_clear):
                level = "warning"
        if level in ("warning", "critical"):
            crit = level == "critical"
            parts = []
            if pct is not None:
                parts.append(f"{pct:.0f} %")
            if cell_v is not None and volts is not None:
                parts.append(f"{volts:.1f} V, {cell_v:.2f} V/cell")
            limit = (f"{self.s.critical_pct:g} % / {self.s.critical_cell_v:g} V/cell" if crit
                     else f"{self.s.warn_pct:g} % / {self.s.warn_cell_v:g} V/cell")
            text = (f"battery {'CRITICAL' if crit else 'low'}: {' · '.join(parts)} "
                    f"(below {limit}){'; land now' if crit else ''}")
            # re-raised only when the level changes (the text would change with every reading)
            if level != self.level or not self.gs.alarms.is_active(ALARM_ID):
                self.gs.alarms.raise_(ALARM_ID, "critical" if crit else "warning", "battery", text)
        elif level == "ok":
            self.gs.alarms.clear(ALARM_ID)
        if level != "unknown":
            self.level = level
        return level

    def state(self) -> dict[str, Any]:
        s = self.s
        return {"level": self.level, "cells": s.cells, "pct": self.pct, "cell_v": self.cell_v,
                "warn_pct": s.warn_pct, "critical_pct": s.critical_pct,
                "warn_cell_v": s.warn_cell_v, "critical_cell_v": s.critical_cell_v}
