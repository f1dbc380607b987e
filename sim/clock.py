"""Clocks for the simulator: wall time for flying, an explicit clock for headless runs.

Both have `now()` in seconds. `RealClock` follows `time.monotonic()`; `SteppedClock` only moves
when the stepping loop calls `advance(dt)`, so a headless run goes as fast as the CPU allows
and a test can run minutes of flight in a second. `Pacer` keeps a real-time stepping loop on a
fixed grid of deadlines (no drift: deadlines are `start + n * period`, not `last + period`).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from typing import Protocol


class Clock(Protocol):
    """Anything with `now()` in seconds."""

    def now(self) -> float: ...


class RealClock:
    """Monotonic wall time in seconds since the clock was made (or `time.monotonic()` origin)."""

    def __init__(self, start_at_zero: bool = True) -> None:
        """Args:
        start_at_zero: `now()` counts from construction (True) or is raw `time.monotonic()`.
        """
        self._origin = time.monotonic() if start_at_zero else 0.0

    def now(self) -> float:
        return time.monotonic() - self._origin


class SteppedClock:
    """Simulated time advanced explicitly by the stepping loop."""

    def __init__(self, start: float = 0.0) -> None:
        """Args:
        start: initial time, s.
        """
        if not math.isfinite(start):
            raise ValueError(f"start must be finite, got {start!r}")
        self._t = float(start)
        self._steps = 0

    def now(self) -> float:
        return self._t

    @property
    def steps(self) -> int:
        """How many times `advance` was called."""
        return self._steps

    def advance(self, dt: float) -> float:
        """Move time forward and return the new time.

        Args:
            dt: seconds, finite and >= 0 (time never goes back).
        """
        if not (math.isfinite(dt) and dt >= 0.0):
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        self._t += dt
        self._steps += 1
        return self._t


class Pacer:
    """Sleep until the next tick of a fixed-period grid on the event loop's clock.

    The n-th deadline is `start + n * period_s`, so rounding and scheduling jitter do not
    accumulate. When the caller falls behind by more than `max_lag_s` (a stalled machine,
    a debugger), the grid restarts from now instead of running a burst of catch-up steps;
    `overruns` counts those restarts.
    """

    def __init__(self, period_s: float, max_lag_s: float = 0.25) -> None:
        """Args:
        period_s: tick period, s (> 0).
        max_lag_s: how far behind the grid may fall before it restarts.
        """
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s must be finite and > 0, got {period_s!r}")
        self.period_s = float(period_s)
        self.max_lag_s = float(max_lag_s)
        self.overruns = 0
        self.ticks = 0
        self._start: float | None = None

    def _loop_time(self) -> float:
        return asyncio.get_running_loop().time()

    async def wait(self) -> float:
        """Wait for the next deadline; return the time elapsed since the previous tick, s.

        The returned value is what the caller should step its model by: normally `period_s`,
        after a restart the real gap.
        """
        now = self._loop_time()
        if self._start is None:
            self._start = now
            self.ticks = 0
            return 0.0
        self.ticks += 1
        deadline = self._start + self.ticks * self.period_s
        if now - deadline > self.max_lag_s:
            self.overruns += 1
            gap = now - (self._start + (self.ticks - 1) * self.period_s)
            self._start, self.ticks = now, 0
            return gap
        delay = deadline - now
        if delay > 0.0:
            await asyncio.sleep(delay)
        return self.period_s


async def pace(period_s: float, max_lag_s: float = 0.25) -> AsyncIterator[float]:
    """Yield the step length every `period_s` of real time, without drift.

    Usage: `async for dt in pace(0.0025): model.step(dt)` (the first value is 0.0).

    Args:
        period_s: step period, s.
        max_lag_s: lag beyond which the grid restarts (see `Pacer`).
    """
    pacer = Pacer(period_s, max_lag_s)
    while True:
        yield await pacer.wait()
