"""The main loop's lag probe: how late the event loop runs a timer, its worst and p99.

A supervised task (`loop_lag`) sleeps `period_ms` again and again and measures how much later
than asked it wakes up. That overshoot is the time a callback (a 3D update, a dashboard frame,
an encoder) kept the loop from everything else. `/api/state` shows `loop`: the last value, the
p99 and the worst over the last `window_s`; the alarm `core.loop_lag` is raised while the
window holds at least `alarm_stalls` stalls past `alarm_ms` (a lone stall is counted in
`over_threshold` but is no alarm: a loaded machine descheduling the process once is nothing the
operator can act on; a loop blocked again and again is), or at once by one stall past
`alarm_once_ms`; it is cleared when the window holds no stall past `alarm_ms`.
The first `grace_s` after the start (imports, the HTTP server's first OpenAPI build, the demo's
simulator and broker starting on the same cores, the first browser clients) are measured but
not alarmed.

What it found (issue 11): a full collection of the garbage collector over what start-up built
(~110 000 objects: FastAPI, viser, pymavlink, numpy) held the loop for 150-180 ms on this shared
machine, so `Station.start` freezes those objects (`gc.freeze()`, a full pass then costs ~0 ms);
the 3D view's update was next (view3d/service.py: skipped when nothing changed, split in two).

Configuration, the `[loop_lag]` table: `period_ms` (10), `window_s` (10), `alarm_ms` (100:
the old in-loop relay's hold timeout; this shared 2-core machine shows 5-50 ms scheduling
stalls under load, which are not the product's fault), `alarm_stalls` (3), `alarm_once_ms`
(1000), `grace_s` (30).
"""

from __future__ import annotations

import asyncio
import bisect
from collections import deque
from dataclasses import dataclass
from typing import Annotated, Any

from pydantic import Field

from groundstation.core.alarms import Alarms
from groundstation.devices.tables import NonNegative, Positive


@dataclass
class LoopLagSettings:
    """The `[loop_lag]` table."""

    period_ms: Positive = 10.0  # the probe's sleep
    window_s: Positive = 10.0  # worst and p99 over this much time
    alarm_ms: Positive = 100.0  # a stall past this counts towards the alarm `core.loop_lag`
    alarm_stalls: Annotated[int, Field(ge=1)] = 3  # this many such stalls in the window: the alarm (fewer: counted)
    alarm_once_ms: Positive = 1000.0  # one stall past this: the alarm at once
    grace_s: NonNegative = 30.0  # no alarm this long after the start (measured all the same)


class LoopLag:
    """The probe of one event loop.

    Args:
        settings: the `[loop_lag]` table.
        alarms: where `core.loop_lag` is raised (None: no alarm).
    """

    def __init__(self, settings: LoopLagSettings, alarms: Alarms | None = None) -> None:
        self.s = settings
        self.alarms = alarms
        n = max(10, int(settings.window_s * 1000.0 / settings.period_ms))
        self._lags: deque[float] = deque(maxlen=n)  # ms
        self.samples = 0
        self.last_ms = 0.0
        self.max_ever_ms = 0.0
        self.over = 0  # samples past alarm_ms since the start
        self._alarmed = False
        self._p99 = 0.0
        self._worst = 0.0
        self._stalls = 0  # samples past alarm_ms in the window
        self._t0: float | None = None  # the first sample's loop time (the grace period)
        self._now = 0.0

    def add(self, lag_ms: float) -> None:
        """One measured overshoot (ms)."""
        self._lags.append(lag_ms)
        self.samples += 1
        self.last_ms = lag_ms
        if lag_ms > self.max_ever_ms:
            self.max_ever_ms = lag_ms
        if lag_ms > self.s.alarm_ms:
            self.over += 1
        # the window's figures: sorting 1000 floats costs ~50 us; do it 10 times a second
        if self.samples % 10 == 0 or lag_ms > self._worst:
            self._refresh()

    def _refresh(self) -> None:
        lags = sorted(self._lags)
        self._worst = lags[-1] if lags else 0.0
        self._p99 = lags[min(len(lags) - 1, int(0.99 * len(lags)))] if lags else 0.0
        limit = self.s.alarm_ms
        self._stalls = len(lags) - bisect.bisect_right(lags, limit)
        if self.alarms is None or (self._t0 is not None and self._now - self._t0 < self.s.grace_s):
            return
        if (self._stalls >= self.s.alarm_stalls or self._worst > self.s.alarm_once_ms) and not self._alarmed:
            self._alarmed = True
            self.alarms.raise_("core.loop_lag", "warning", "core",
                               f"the main loop was blocked {self._stalls} times past {limit:g} ms "
                               f"in {self.s.window_s:g} s (worst {self._worst:.0f} ms)")
        elif self._stalls == 0 and self._alarmed:
            self._alarmed = False
            self.alarms.clear("core.loop_lag")

    def stats(self) -> dict[str, Any]:
        """The `loop` section of `/api/state` (ms)."""
        return {"lag_ms": round(self.last_ms, 3), "p99_ms": round(self._p99, 3),
                "worst_ms": round(self._worst, 3), "window_s": self.s.window_s,
                "max_ever_ms": round(self.max_ever_ms, 3), "over_threshold": self.over,
                "alarm_ms": self.s.alarm_ms, "alarm_stalls": self.s.alarm_stalls,
                "stalls_in_window": self._stalls, "samples": self.samples}

    async def run(self) -> None:
        """The probe (supervised as `loop_lag`)."""
        loop = asyncio.get_running_loop()
        period = self.s.period_ms / 1000.0
        while True:
            t0 = loop.time()
            await asyncio.sleep(period)
            self._now = now = loop.time()
            if self._t0 is None:
                self._t0 = t0
            self.add(max(0.0, (now - t0 - period) * 1000.0))
