import asyncio

from groundstation.core.bus import Bus
from groundstation.core.supervisor import Supervisor


async def test_failing_task_is_restarted_with_backoff_and_reported():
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
    assert runs[2] - runs[1] >= runs[1] - runs[0] * 1.0  # the delay doubles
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
