import asyncio

from groundstation.core.bus import Bus
from groundstation.core.supervisor import Supervisor


async def test_failing_task_is_restarted_with_backoff_and_reported(monkeypatch):
    # the delays the supervisor asks for, recorded at asyncio.sleep (wall-clock gaps on a
    # loaded machine could not tell 0.02 then 0.04 s from any other pair)
    delays: list[float] = []
    real_sleep = asyncio.sleep

    async def recording_sleep(delay, *args, **kwargs):
        if delay < 1:
            delays.append(delay)
        return await real_sleep(delay, *args, **kwargs)

    monkeypatch.setattr(asyncio, "sleep", recording_sleep)
    bus = Bus()
    sup = Supervisor(bus)
    runs = []
    third = asyncio.Event()

    async def flaky():
        runs.append(asyncio.get_running_loop().time())
        if len(runs) >= 3:
            third.set()
            await asyncio.sleep(3600)
        raise RuntimeError("boom")

    sup.start("flaky", flaky, backoff_s=0.02)
    await asyncio.wait_for(third.wait(), 2)
    h = {t.name: t for t in sup.health()}["flaky"]
    assert h.state == "running" and h.restarts == 2 and "boom" in h.last_error
    assert delays[:2] == [0.02, 0.04]  # the delay doubles
    assert runs[1] - runs[0] >= 0.02 and runs[2] - runs[1] >= 0.04  # and is waited
    assert bus.latest("task/flaky").restarts == 2
    await sup.shutdown(1)
    assert {t.name: t for t in sup.health()}["flaky"].state == "stopped"


async def test_no_restart_marks_failed_and_duplicate_names_refused():
    sup = Supervisor()

    async def fail():
        raise ValueError("x")

    async def forever():
        await asyncio.sleep(3600)

    sup.start("once", fail, restart=False)
    sup.start("f", forever)
    try:
        sup.start("f", forever)
        raise AssertionError("duplicate accepted")
    except ValueError:
        pass
    await asyncio.sleep(0.01)
    assert {t.name: t.state for t in sup.health()}["once"] == "failed"
    t0 = asyncio.get_running_loop().time()
    await sup.shutdown(2)
    assert asyncio.get_running_loop().time() - t0 < 0.5
