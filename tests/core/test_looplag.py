"""The main loop's lag probe: a blocked loop shows in `/api/state` `loop` and raises the alarm."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import httpx

from groundstation.app import GroundStation
from groundstation.core import config as config
from groundstation.core.alarms import Alarms
from groundstation.core.bus import Bus
from groundstation.core.looplag import LoopLag, LoopLagSettings


async def until(pred: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.01)


async def test_a_blocked_loop_is_measured_and_alarmed() -> None:
    bus = Bus()
    alarms = Alarms(bus)
    probe = LoopLag(LoopLagSettings(period_ms=5.0, window_s=1.0, alarm_ms=80.0, alarm_stalls=3,
                                    grace_s=0.0), alarms)
    task = asyncio.get_running_loop().create_task(probe.run())
    try:
        await until(lambda: probe.samples >= 5)
        time.sleep(0.15)  # noqa: ASYNC251 (a callback that blocks the loop for 120 ms: the point)
        await until(lambda: probe.stats()["worst_ms"] > 80.0)
        n = probe.samples
        await until(lambda: probe.samples >= n + 15)  # the figures refreshed after the stall
        # one stall is measured and counted, but is no alarm
        assert probe.stats()["stalls_in_window"] == 1 and not alarms.is_active("core.loop_lag")
        for _ in range(2):  # blocked again and again: the alarm
            await asyncio.sleep(0.02)
            time.sleep(0.15)  # noqa: ASYNC251
        await until(lambda: alarms.is_active("core.loop_lag"))
        assert probe.stats()["stalls_in_window"] >= 3
        assert probe.stats()["max_ever_ms"] >= probe.stats()["worst_ms"] > 80.0
        assert probe.over >= 1
        # the stall leaves the window: the alarm clears (it stays listed until acknowledged)
        await until(lambda: not alarms.is_active("core.loop_lag"))
    finally:
        task.cancel()


async def test_one_very_long_stall_alarms_at_once() -> None:
    bus = Bus()
    alarms = Alarms(bus)
    probe = LoopLag(LoopLagSettings(period_ms=5.0, window_s=1.0, alarm_ms=80.0, alarm_once_ms=150.0,
                                    grace_s=0.0), alarms)
    task = asyncio.get_running_loop().create_task(probe.run())
    try:
        await until(lambda: probe.samples >= 5)
        time.sleep(0.2)  # noqa: ASYNC251
        await until(lambda: alarms.is_active("core.loop_lag"))
        assert probe.stats()["stalls_in_window"] == 1
    finally:
        task.cancel()


async def test_no_alarm_within_the_grace() -> None:
    bus = Bus()
    alarms = Alarms(bus)
    probe = LoopLag(LoopLagSettings(period_ms=5.0, window_s=1.0, alarm_ms=80.0, alarm_stalls=1,
                                    grace_s=60.0), alarms)
    task = asyncio.get_running_loop().create_task(probe.run())
    try:
        await until(lambda: probe.samples >= 5)
        time.sleep(0.15)  # noqa: ASYNC251
        n = probe.samples
        await until(lambda: probe.samples >= n + 15)
        assert probe.stats()["stalls_in_window"] >= 1 and probe.over >= 1
        assert alarms.listed() == []
    finally:
        task.cancel()


async def test_loop_section_in_api_state() -> None:
    cfg = config.load(env={}, overrides={"http": "127.0.0.1:0", "sections": {"loop_lag": {"alarm_ms": 80}}})
    gs = GroundStation(cfg, services=[])
    await gs.start()
    try:
        await asyncio.sleep(0.1)
        async with httpx.AsyncClient() as c:
            snap = (await c.get(f"http://127.0.0.1:{gs.http_port}/api/state")).json()
        loop = snap["loop"]
        assert loop["alarm_ms"] == 80 and loop["samples"] > 0
        assert {"lag_ms", "p99_ms", "worst_ms", "window_s"} <= loop.keys()
        assert any(t["name"] == "loop_lag" and t["state"] == "running" for t in snap["tasks"])
    finally:
        await gs.stop()


def test_bad_settings_are_a_clear_error() -> None:
    import pytest

    with pytest.raises(config.ConfigError, match="alarm_ms"):
        config.build_dataclass(LoopLagSettings, {"alarm_ms": 0}, "[loop_lag]")
    with pytest.raises(config.ConfigError, match="alarm_stalls"):
        config.build_dataclass(LoopLagSettings, {"alarm_stalls": 0}, "[loop_lag]")
