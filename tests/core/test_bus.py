import asyncio

from groundstation.core.bus import Bus
from groundstation.core.messages import CommandResult, SetModeCommand


async def test_publish_reaches_matching_subscribers_and_cache():
    bus = Bus()
    a = bus.subscribe("vehicle/attitude")
    b = bus.subscribe("link/*")
    bus.publish("vehicle/attitude", 1)
    bus.publish("link/mavlink", 2)
    bus.publish("other", 3)
    assert await a.get() == ("vehicle/attitude", 1)
    assert await b.get() == ("link/mavlink", 2)
    assert a.get_nowait() is None and b.get_nowait() is None
    assert bus.latest("other") == 3
    assert bus.count("vehicle/attitude") == 1
    assert bus.age_s("nothing") is None and bus.age_s("other") >= 0


async def test_slow_consumer_loses_oldest_never_blocks_producer():
    bus = Bus()
    slow = bus.subscribe("x", maxsize=10)
    fast = bus.subscribe("x", maxsize=10_000)
    for i in range(5000):
        bus.publish("x", i)  # returns at once: publish never awaits
    assert slow.dropped == 4990
    assert [m for _, m in slow.drain()] == list(range(4990, 5000))
    assert fast.dropped == 0 and len(fast.drain()) == 5000


async def test_subscription_close_ends_iteration():
    bus = Bus()
    sub = bus.subscribe("x")
    got = []

    async def consume():
        async for _, m in sub:
            got.append(m)

    task = asyncio.create_task(consume())
    bus.publish("x", 1)
    await asyncio.sleep(0)
    await asyncio.sleep(0)
    sub.close()
    await asyncio.wait_for(task, 1)
    assert got == [1]
    bus.publish("x", 2)
    assert sub.get_nowait() is None


async def test_listener_errors_do_not_reach_the_producer():
    bus = Bus()
    seen = []

    def bad(topic, msg):
        raise RuntimeError("consumer bug")

    bus.listen("t", bad)
    undo = bus.listen("t", lambda t, m: seen.append(m))
    bus.publish("t", 1)
    undo()
    bus.publish("t", 2)
    assert seen == [1]


async def test_request_response_and_failures():
    bus = Bus()
    rec = bus.subscribe("cmd/vehicle/mode")
    r = await bus.request("cmd/vehicle/mode", SetModeCommand("LOITER"))
    assert r.status == "unavailable" and not r.ok

    async def ok(cmd):
        return CommandResult(True, "accepted", cmd.mode)

    bus.handle("cmd/vehicle/mode", ok)
    r = await bus.request("cmd/vehicle/mode", SetModeCommand("GUIDED"))
    assert r.ok and r.detail == "GUIDED"
    assert [m.mode for _, m in rec.drain()] == ["LOITER", "GUIDED"]  # every command is on the bus

    async def slow(cmd):
        await asyncio.sleep(5)

    async def broken(cmd):
        raise ValueError("nope")

    bus.handle("slow", slow)
    bus.handle("broken", broken)
    assert (await bus.request("slow", 1, timeout_s=0.05)).status == "timeout"
    r = await bus.request("broken", 1)
    assert r.status == "unavailable" and "nope" in r.detail
