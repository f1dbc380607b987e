import asyncio

from groundstation.core.alarms import Alarms
from groundstation.core.bus import Bus
from groundstation.core.links import LinkMonitor, LinkWatch
from groundstation.core.messages import AlarmAck


async def test_alarm_lifecycle_and_ack_via_bus():
    bus = Bus()
    al = Alarms(bus)
    al.raise_("mavlink.lost", "critical", "mavlink", "link down")
    al.raise_("mavlink.lost", "critical", "mavlink", "link down")  # no duplicate
    assert bus.count("alarm") == 1
    assert [a.id for a in al.listed()] == ["mavlink.lost"]
    r = await bus.request("cmd/alarm/ack", AlarmAck("mavlink.lost"))
    assert r.ok and al.listed()[0].acked
    al.clear("mavlink.lost")
    assert al.listed() == []  # cleared and acknowledged: gone from the list
    al.event("statustext.1", "warning", "autopilot", "PreArm: RC not calibrated")
    assert al.listed()[0].text.startswith("PreArm") and not al.listed()[0].active
    assert not (await bus.request("cmd/alarm/ack", AlarmAck("nope"))).ok
    assert (await bus.request("cmd/alarm/ack", AlarmAck("*"))).ok
    assert al.listed() == []


async def test_link_goes_down_on_silence_and_recovers():
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al)
    m = watch.add(LinkMonitor("leader", timeout_s=0.05))
    watch.check()
    assert not bus.latest("link/leader").up
    assert not al.is_active("leader.lost")  # never heard, not expected: no alarm yet
    m.rx()
    watch.check()
    assert bus.latest("link/leader").up and bus.latest("link/leader").rx == 1
    await asyncio.sleep(0.08)
    watch.check()
    assert not bus.latest("link/leader").up and al.is_active("leader.lost")
    m.rx()
    watch.check()
    assert not al.is_active("leader.lost")
    m.set_down("socket closed")
    watch.check()
    assert "socket closed" in bus.latest("link/leader").detail and al.is_active("leader.lost")


def test_expected_link_alarms_from_the_start_and_rate():
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al)
    m = watch.add(LinkMonitor("mavlink", timeout_s=0.05, severity="critical", expected=True))
    watch.check()
    assert not al.is_active("mavlink.lost")  # it gets its timeout to show up first
    import time

    time.sleep(0.06)
    watch.check()
    assert al.is_active("mavlink.lost")
    for i in range(100):
        m.rx(now=100.0 + i * 0.01)
    assert abs(m.rate_hz(now=101.0) - 50.0) < 1.0  # 100 stamps over 1 s in a 2 s window
