"""The battery alarm `battery.low`, from the autopilot: its thresholds, its verdict, its texts.

Listens to `vehicle/battery` (SYS_STATUS / BATTERY_STATUS, decoded by the vehicle service) and
`vehicle/statustext`, reads the autopilot's battery parameters, and raises the ground station's
alarm `battery.low`: "warning" when the pack is low, "critical" when it is critical.

Who judges, in this order (the highest level of them counts):

1. The autopilot's own verdict, where it gives one: BATTERY_STATUS `charge_state` (LOW: warning;
   CRITICAL, EMERGENCY, FAILED: critical), and its failsafe STATUSTEXTs: "Battery 1 is low ..."
   (ArduPilot's battery failsafe, armed; held until the autopilot reports the charge OK again)
   and "PreArm: Battery 1 low voltage failsafe" (the same verdict while disarmed, repeated every
   30 s by ArduPilot; held for `PREARM_HOLD_S` after the last one). The alarm comes when the
   autopilot says so (after its own `BATT_LOW_TIMER`), not before.
2. The ground station's own comparison of the voltage (held below a threshold for `sag_s`) and
   the remaining % against the thresholds in effect, each from the first of: the `[battery]`
   setting when set; the autopilot's parameter (`BATT_LOW_VOLT`, `BATT_CRT_VOLT` as pack volts;
   `BATT_LOW_MAH`, `BATT_CRT_MAH` over `BATT_CAPACITY` as %; 0 means off, as in ArduPilot); the
   built-in default (3.5 / 3.3 V per cell, 30 / 15 %) while the parameters are not known. When
   the autopilot reports `charge_state` it is the judge of its own thresholds, so only the
   `[battery]` settings are compared here; otherwise (SYS_STATUS only, `charge_state` 0) the
   autopilot's thresholds are compared here too, with its `BATT_LOW_TIMER` as `sag_s`.

The cell count (for V/cell and the per-cell settings) is, in that order: `[battery].cells`; the
number of cells BATTERY_STATUS reports where its monitor measures cells; an estimate from the
first pack voltage (a charged LiPo cell is 3.7-4.2 V). A full pack is never an alarm.

The parameters are read (PARAM_REQUEST_READ, through the vehicle's parameter cache
`vehicle/params.py`) on every connection, and followed on every PARAM_VALUE (a PARAM_SET by
another GCS too). `/api/state` `battery` shows the level, who judged it, the cell count and each
threshold with where it came from (`thresholds.<name>.source`); the dashboard's battery cell
shows them in its tooltip. The alarm clears once the values are back above the warning
thresholds by a margin (`clear_margin_pct`, `clear_margin_cell_v`) and the autopilot no longer
says low. Unknown values (NaN %, 0 V: no battery monitor) are ignored.
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field

from groundstation.core.messages import Battery, StatusText
from groundstation.devices.tables import NonNegative

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

Level = Literal["ok", "warning", "critical", "unknown"]
ALARM_ID = "battery.low"
PARAMS = ("BATT_LOW_VOLT", "BATT_CRT_VOLT", "BATT_LOW_MAH", "BATT_CRT_MAH", "BATT_CAPACITY")
OPTIONAL_PARAMS = ("BATT_LOW_TIMER",)  # read too; an autopilot without it is not asked again
DEFAULT_WARN_CELL_V, DEFAULT_CRITICAL_CELL_V = 3.5, 3.3
DEFAULT_WARN_PCT, DEFAULT_CRITICAL_PCT = 30.0, 15.0
DEFAULT_SAG_S = 10.0  # ArduPilot's BATT_LOW_TIMER default
PREARM_HOLD_S = 35.0  # ArduPilot repeats its pre-arm failures every 30 s
CHARGED_CELL_V = 3.95  # the cell estimate's divisor (a LiPo between 3.7 and 4.2 V)
_ORDER = {"unknown": 0, "ok": 1, "warning": 2, "critical": 3}
# MAV_BATTERY_CHARGE_STATE -> level (0 undefined: no verdict)
CHARGE_STATE: dict[int, Level] = {1: "ok", 2: "warning", 3: "critical", 4: "critical", 5: "critical",
                                  6: "warning", 7: "ok"}
CHARGE_STATE_NAMES = {0: "undefined", 1: "ok", 2: "low", 3: "critical", 4: "emergency", 5: "failed",
                      6: "unhealthy", 7: "charging"}
# ArduPilot's texts (AP_BattMonitor): the failsafe, and the pre-arm check's verdict while disarmed
FAILSAFE_TEXT = re.compile(r"\bBattery 1 is (low|critical)\b", re.IGNORECASE)
PREARM_TEXT = re.compile(r"\bBattery 1 (low|critical) (voltage|capacity) failsafe\b", re.IGNORECASE)


def _max(*levels: Level) -> Level:
    return max(levels, key=lambda x: _ORDER[x])


@dataclass
class BatterySettings:
    """The `[battery]` table: overrides of the autopilot's battery thresholds (unset: the autopilot's).

    Args:
        cells: cells in series; unset: from BATTERY_STATUS's cell voltages, else estimated from
            the pack voltage.
        warn_pct, critical_pct: remaining charge, %, below which the alarm is a warning /
            critical; unset: the autopilot's BATT_LOW_MAH / BATT_CRT_MAH over BATT_CAPACITY.
        warn_cell_v, critical_cell_v: voltage per cell, V, likewise; unset: the autopilot's
            BATT_LOW_VOLT / BATT_CRT_VOLT.
        sag_s: how long a voltage must stay below a threshold before it counts; unset: the
            autopilot's BATT_LOW_TIMER (10 s if unknown).
        clear_margin_pct, clear_margin_cell_v: hysteresis above the warning thresholds to clear.
        param_timeout_s: how long to wait for the autopilot's answer to each parameter read.
    """

    cells: Annotated[int, Field(ge=1, le=24)] | None = None  # cells in series, e.g. 6
    warn_pct: NonNegative | None = None
    critical_pct: NonNegative | None = None
    warn_cell_v: NonNegative | None = None
    critical_cell_v: NonNegative | None = None
    sag_s: NonNegative | None = None
    clear_margin_pct: NonNegative = 2.0
    clear_margin_cell_v: NonNegative = 0.05
    param_timeout_s: NonNegative = 3.0

    def __post_init__(self) -> None:
        for lo, hi in (("critical_pct", "warn_pct"), ("critical_cell_v", "warn_cell_v")):
            a, b = getattr(self, lo), getattr(self, hi)
            if a is not None and b is not None and a > b:
                raise ValueError(f"{lo} {a:g} is above {hi} {b:g}; the critical level must be the lower one")


@dataclass(frozen=True)
class Threshold:
    """One threshold in effect: its value (pack V or %; None: off) and where it came from."""

    value: float | None
    source: str

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "source": self.source}


class BatteryWatch:
    """Turns `vehicle/battery` and the autopilot's word into `battery.low` (see the module docstring)."""

    def __init__(self, gs: Station, settings: BatterySettings) -> None:
        self.gs = gs
        self.s = settings
        self.level: Level = "unknown"
        self.judge = ""  # who said the current level
        self.voltage_v: float | None = None
        self.cell_v: float | None = None
        self.pct: float | None = None
        self.charge_state = 0
        self.params: dict[str, float] = {}  # the autopilot's BATT_* values as read
        self.params_read = 0  # completed reads of all of PARAMS
        self._cells_reported: int | None = None
        self._cells_estimated: int | None = None
        self._below_since: dict[str, float] = {}  # threshold name -> when the voltage went under
        self._text_level: Level = "unknown"  # the autopilot's failsafe text (unknown: none)
        self._text: str = ""
        self._text_until = 0.0  # monotonic; math.inf: until the autopilot reports OK
        self._text_at = 0.0

    def install(self) -> None:
        self.gs.bus.listen("vehicle/battery", self._on_battery)
        self.gs.bus.listen("vehicle/statustext", self._on_text)

    # ------------------------------------------------------------------ the autopilot's parameters

    async def run(self) -> None:
        """Read the BATT_* parameters on every (re)connection and follow their PARAM_VALUEs."""
        from groundstation.vehicle.params import ParamError

        svc = self.gs.services["vehicle"]
        cache = svc.params
        unwatch = cache.watch(self._on_param)
        done_for = -1
        try:
            while True:
                if svc.connected and svc.connections != done_for:
                    missing = False
                    for name in PARAMS + OPTIONAL_PARAMS:
                        try:
                            self._set_param(name, await cache.read(name, timeout_s=self.s.param_timeout_s))
                        except ParamError as exc:
                            missing = missing or name in PARAMS
                            log.info("battery: %s not read (%s)", name, exc)
                    if not missing:
                        done_for = svc.connections
                        self.params_read += 1
                await asyncio.sleep(1.0 if done_for != svc.connections else 0.5)
        finally:
            unwatch()

    def _on_param(self, p: Any) -> None:
        if getattr(p, "name", None) in PARAMS + OPTIONAL_PARAMS:
            self._set_param(p.name, float(p.value))

    def _set_param(self, name: str, value: float) -> None:
        if math.isfinite(value):
            self.params[name] = value

    # ------------------------------------------------------------------ the autopilot's texts

    def _on_text(self, topic: str, msg: Any) -> None:
        if not isinstance(msg, StatusText):
            return
        now = time.monotonic()
        for pattern, hold in ((FAILSAFE_TEXT, math.inf), (PREARM_TEXT, PREARM_HOLD_S)):
            found = pattern.search(msg.text)
            if found:
                level: Level = "critical" if found.group(1).lower() == "critical" else "warning"
                if _ORDER[level] >= _ORDER[self._text_level] or now >= self._text_until:
                    self._text_level, self._text, self._text_at = level, msg.text, now
                    self._text_until = now + hold
                    self._evaluate(now)
                return

    # ------------------------------------------------------------------ thresholds in effect

    def cells(self) -> tuple[int | None, str]:
        if self.s.cells is not None:
            return self.s.cells, "[battery] cells"
        if self._cells_reported:
            return self._cells_reported, "BATTERY_STATUS cell voltages"
        if self._cells_estimated:
            return self._cells_estimated, "estimated from the pack voltage"
        return None, "unknown"

    def thresholds(self) -> dict[str, Threshold]:
        """warn_v, critical_v (pack V) and warn_pct, critical_pct, each with its source."""
        cells, _ = self.cells()
        p = self.params
        out: dict[str, Threshold] = {}
        for key, cfg, param, default in (("warn_v", self.s.warn_cell_v, "BATT_LOW_VOLT", DEFAULT_WARN_CELL_V),
                                         ("critical_v", self.s.critical_cell_v, "BATT_CRT_VOLT",
                                          DEFAULT_CRITICAL_CELL_V)):
            name = "warn_cell_v" if key == "warn_v" else "critical_cell_v"
            if cfg is not None:
                out[key] = (Threshold(cfg * cells, f"[battery] {name} {cfg:g} V/cell x {cells} cells")
                            if cells else Threshold(None, f"[battery] {name} (cell count unknown)"))
            elif param in p:
                out[key] = (Threshold(p[param], f"autopilot {param}") if p[param] > 0
                            else Threshold(None, f"autopilot {param} = 0 (off)"))
            elif cells:
                out[key] = Threshold(default * cells, f"default {default:g} V/cell x {cells} cells "
                                                      f"({param} not read yet)")
            else:
                out[key] = Threshold(None, "unknown (no cell count yet)")
        cap = p.get("BATT_CAPACITY")
        for key, cfg, param, default in (("warn_pct", self.s.warn_pct, "BATT_LOW_MAH", DEFAULT_WARN_PCT),
                                         ("critical_pct", self.s.critical_pct, "BATT_CRT_MAH",
                                          DEFAULT_CRITICAL_PCT)):
            if cfg is not None:
                out[key] = Threshold(cfg, f"[battery] {key}")
            elif param in p and cap is not None:
                out[key] = (Threshold(100.0 * p[param] / cap, f"autopilot {param} / BATT_CAPACITY")
                            if p[param] > 0 and cap > 0 else Threshold(None, f"autopilot {param} = 0 (off)"))
            else:
                out[key] = Threshold(default, f"default ({param} not read yet)")
        return out

    def sag_s(self) -> tuple[float, str]:
        if self.s.sag_s is not None:
            return self.s.sag_s, "[battery] sag_s"
        if "BATT_LOW_TIMER" in self.params:
            return self.params["BATT_LOW_TIMER"], "autopilot BATT_LOW_TIMER"
        return DEFAULT_SAG_S, "default"

    def _compared(self, th: dict[str, Threshold]) -> dict[str, Threshold]:
        """The thresholds this ground station compares itself (see the module docstring)."""
        if self.charge_state == 0:
            return th
        return {k: t for k, t in th.items() if t.source.startswith("[battery]")}

    # ------------------------------------------------------------------ the level

    def _on_battery(self, topic: str, msg: Any) -> None:
        if isinstance(msg, Battery):
            self.update(msg, time.monotonic())

    def update(self, bat: Battery, now: float) -> Level:
        """Take one battery message; raise, escalate or clear the alarm. Returns the level."""
        self.pct = bat.remaining_pct if math.isfinite(bat.remaining_pct) and bat.remaining_pct >= 0 else None
        volts = bat.voltage_v if math.isfinite(bat.voltage_v) and bat.voltage_v > 0.5 else None
        self.voltage_v = volts
        if bat.cells_v:
            self._cells_reported = len(bat.cells_v)
        if volts is not None and self._cells_estimated is None:
            self._cells_estimated = max(1, round(volts / CHARGED_CELL_V))
        if bat.charge_state:
            self.charge_state = bat.charge_state
            if CHARGE_STATE.get(bat.charge_state) == "ok" and self._text_until == math.inf \
                    and now - self._text_at > 3.0:
                self._text_level = "unknown"  # the autopilot reports the charge OK again
        cells, _ = self.cells()
        self.cell_v = volts / cells if volts is not None and cells else None
        return self._evaluate(now)

    def _volt_level(self, th: dict[str, Threshold], now: float) -> Level:
        volts = self.voltage_v
        if volts is None:
            return "unknown"
        sag, _ = self.sag_s()
        level: Level = "ok"
        for name, key in (("warning", "warn_v"), ("critical", "critical_v")):
            t = th.get(key)
            if t is not None and t.value is not None and volts < t.value:
                since = self._below_since.setdefault(key, now)
                if now - since >= sag:
                    level = name  # type: ignore[assignment]
            else:
                self._below_since.pop(key, None)
        return level

    def _evaluate(self, now: float) -> Level:
        th = self.thresholds()
        mine = self._compared(th)
        pct = self.pct
        by_pct: Level = "unknown" if pct is None else "ok"
        if pct is not None:
            for name, key in (("warning", "warn_pct"), ("critical", "critical_pct")):
                t = mine.get(key)
                if t is not None and t.value is not None and pct < t.value:
                    by_pct = name  # type: ignore[assignment]
        by_volt = self._volt_level(mine, now)
        own = _max(by_pct, by_volt)
        if own == "ok" and self.level in ("warning", "critical") and self.judge == "ground station":
            # clear only with a margin above the warning thresholds
            wp, wv = mine.get("warn_pct"), mine.get("warn_v")
            cells, _ = self.cells()
            pct_clear = pct is None or wp is None or wp.value is None or pct >= wp.value + self.s.clear_margin_pct
            volt_clear = (self.voltage_v is None or wv is None or wv.value is None
                          or self.voltage_v >= wv.value + self.s.clear_margin_cell_v * (cells or 1))
            if not (pct_clear and volt_clear):
                own = "warning"
        if now >= self._text_until:
            self._text_level = "unknown"
        by_state: Level = CHARGE_STATE.get(self.charge_state, "unknown")
        level = _max(own, by_state, self._text_level)
        if level in ("warning", "critical"):
            judge = ("autopilot" if _ORDER[_max(by_state, self._text_level)] >= _ORDER[level]
                     else "ground station")
            crit = level == "critical"
            if level != self.level or judge != self.judge or not self.gs.alarms.is_active(ALARM_ID):
                self.judge = judge
                self.gs.alarms.raise_(ALARM_ID, "critical" if crit else "warning", "battery",
                                      self._text_for(level, judge, th))
        elif level == "ok":
            self.judge = ""
            self.gs.alarms.clear(ALARM_ID)
        if level != "unknown":
            self.level = level
        return level

    def _text_for(self, level: Level, judge: str, th: dict[str, Threshold]) -> str:
        crit = level == "critical"
        parts = []
        if self.pct is not None:
            parts.append(f"{self.pct:.0f} %")
        if self.voltage_v is not None:
            parts.append(f"{self.voltage_v:.2f} V" + (f", {self.cell_v:.2f} V/cell" if self.cell_v else ""))
        head = f"battery {'CRITICAL' if crit else 'low'}: {' · '.join(parts) or 'no reading'}"
        if judge == "autopilot":
            said = (f"\"{self._text}\"" if self._text_level == level and self._text
                    else f"charge state {CHARGE_STATE_NAMES.get(self.charge_state, self.charge_state)}")
            why = f"the autopilot says so ({said})"
        else:
            keys = ("critical_pct", "critical_v") if crit else ("warn_pct", "warn_v")
            lim = [f"{th[k].value:.3g} {'%' if k.endswith('pct') else 'V'} ({th[k].source})"
                   for k in keys if th[k].value is not None]
            why = "below " + " / ".join(lim)
        return f"{head}; {why}{'; land now' if crit else ''}"

    def state(self) -> dict[str, Any]:
        th = self.thresholds()
        cells, cells_source = self.cells()
        sag, sag_source = self.sag_s()

        def per_cell(t: Threshold) -> float | None:
            return t.value / cells if t.value is not None and cells else None

        return {"level": self.level, "judge": self.judge or None, "cells": cells, "cells_source": cells_source,
                "pct": self.pct, "voltage_v": self.voltage_v, "cell_v": self.cell_v,
                "charge_state": CHARGE_STATE_NAMES.get(self.charge_state, str(self.charge_state)),
                "autopilot_text": self._text if self._text_level in ("warning", "critical") else None,
                "warn_pct": th["warn_pct"].value, "critical_pct": th["critical_pct"].value,
                "warn_cell_v": per_cell(th["warn_v"]), "critical_cell_v": per_cell(th["critical_v"]),
                "thresholds": {k: t.as_dict() for k, t in th.items()},
                "compared_here": sorted(self._compared(th)),
                "sag_s": {"value": sag, "source": sag_source},
                "params": dict(self.params), "params_read": self.params_read}
