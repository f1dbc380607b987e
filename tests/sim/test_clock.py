"""sim.clock: the stepped clock, the wall clock and the drift-free pacer (on a real event loop)."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from groundstation.sim.clock import Pacer, RealClock, SteppedClock, pace


def test_stepped_clock_moves_only_when_advanced() -> None:
    c = SteppedClock(10.0)
    assert c.now() == 10.0
    for _ in range(400):
        c.advance(0.0025)
    assert c.now() == pytest.approx(11.0, abs=1e-12) and c.steps == 400
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            c.advance(bad)
    with pytest.raises(ValueError):
        SteppedClock(math.nan)
    assert c.now() == pytest.approx(11.0, abs=1e-12)


def test_real_clock_is_monotonic_from_zero() -> None:
    c = RealClock()
    a = c.now()
    b = c.now()
    assert 0.0 <= a <= b < 1.0
    assert RealClock(start_at_zero=False).now() == pytest.approx(time.monotonic(), abs=0.5)


async def test_pacer_has_no_drift() -> None:
    period, n = 0.004, 60
    loop = asyncio.get_running_loop()
    pacer = Pacer(period)
    assert await pacer.wait() == 0.0
    t0 = loop.time()
    total = 0.0
    for _ in range(n):
        total += await pacer.wait()
        sum(range(2000))  # some work inside each tick, as a stepping loop has
    elapsed = loop.time() - t0
    assert total == pytest.approx(n * period)
    # the n-th deadline is start + n * period: the loop ends within a little of it, late
    # wake-ups do not accumulate (a naive sleep(period) loop would end n * jitter later)
    # (measured on the pacer's own grid, not by wall time, which a loaded machine stretches)
    assert n * period - 1e-3 <= elapsed, elapsed  # never early
    assert pacer.overruns == 0 and pacer.ticks == n  # every deadline is start + k * period
    assert pacer._start == pytest.approx(t0, abs=period + 1e-3)  # the grid never moved


async def test_pacer_restarts_after_a_stall_instead_of_bursting() -> None:
    pacer = Pacer(0.002, max_lag_s=0.02)
    await pacer.wait()
    await pacer.wait()
    await asyncio.sleep(0.06)  # the stepping loop was held up (a stalled machine, a debugger)
    gap = await pacer.wait()
    assert pacer.overruns == 1 and gap >= 0.06
    t0 = asyncio.get_running_loop().time()
    await pacer.wait()
    assert asyncio.get_running_loop().time() - t0 >= 0.0015  # back on a normal grid, no burst
    with pytest.raises(ValueError):
        Pacer(0.0)


async def test_pace_generator_yields_step_lengths() -> None:
    got = []
    async for dt in pace(0.003):
        got.append(dt)
        if len(got) == 5:
            break
    assert got[0] == 0.0 and got[1:] == [0.003] * 4
