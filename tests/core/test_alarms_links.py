import asyncio

from groundstation.core.alarms import Alarms
from groundstation.core.bus import Bus
from groundstation.core.links import LinkMonitor, LinkSettings, LinkWatch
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
    watch = LinkWatch(bus, al, settings=LinkSettings(grace_s=0))
    m = watch.add(LinkMonitor("leader", timeout_s=0.05))
    watch.poll()
    assert not bus.latest("link/leader").up
    assert not al.is_active("leader.lost")  # never heard, not expected: no alarm yet
    m.rx()
    watch.poll()
    assert bus.latest("link/leader").up and bus.latest("link/leader").rx == 1
    await asyncio.sleep(0.08)
    watch.poll()
    assert not bus.latest("link/leader").up and al.is_active("leader.lost")
    m.rx()
    watch.poll()
    assert not al.is_active("leader.lost")
    m.set_down("socket closed")
    watch.poll()
    assert "socket closed" in bus.latest("link/leader").detail and al.is_active("leader.lost")


def test_expected_link_alarms_from_the_start_and_rate():
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al, settings=LinkSettings(grace_s=0))
    m = watch.add(LinkMonitor("mavlink", timeout_s=0.05, severity="critical", expected=True))
    watch.poll()
    assert not al.is_active("mavlink.lost")  # it gets its timeout to show up first
    import time

    time.sleep(0.06)
    watch.poll()
    assert al.is_active("mavlink.lost")
    for i in range(100):
        m.rx(now=100.0 + i * 0.01)
    assert abs(m.rate_hz(now=101.0) - 50.0) < 1.0  # 100 stamps over 1 s in a 2 s window


async def test_start_up_grace_shows_connecting_then_a_real_loss_alarms_at_once():
    """Quiet start: during the grace a link never heard is `connecting` with no alarm (even an
    expected one); a link that has been up and is then lost alarms at once, inside the grace."""
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al, settings=LinkSettings(grace_s=30.0, settle_s=0.1))
    watch.add(LinkMonitor("mavlink", timeout_s=0.01, severity="critical", expected=True))
    leader = watch.add(LinkMonitor("leader", timeout_s=0.05))
    mqtt = watch.add(LinkMonitor("mqtt", timeout_s=0.05))
    mqtt.set_down("not connected yet")
    watch.poll()
    await asyncio.sleep(0.03)
    watch.poll()
    assert watch.in_grace() and watch.link_in_grace("mavlink")
    assert bus.latest("link/mavlink").connecting and not bus.latest("link/mavlink").up
    assert bus.latest("link/mqtt").connecting
    assert al.listed() == []  # nothing to acknowledge while the links come up
    leader.rx()
    watch.poll()
    assert bus.latest("link/leader").up and not bus.latest("link/leader").connecting
    await asyncio.sleep(0.07)  # up for less than settle_s, then silent: lost, grace or not
    watch.poll()
    assert watch.in_grace() and not bus.latest("link/leader").connecting
    assert al.is_active("leader.lost") and leader.dropouts == 1
    for _ in range(8):  # it comes back and stays up past settle_s: its grace ends
        leader.rx()
        watch.poll()
        await asyncio.sleep(0.02)
    assert not al.is_active("leader.lost") and leader.short_dropouts == 0
    assert not watch.link_in_grace("leader") and watch.link_in_grace("mavlink")
    await asyncio.sleep(0.07)
    watch.poll()  # a real loss after start-up: at once, though the station's grace runs on
    assert al.is_active("leader.lost") and not bus.latest("link/leader").connecting
    assert not al.is_active("mavlink.lost") and not al.is_active("mqtt.lost")


async def test_a_dropout_shorter_than_the_debounce_is_counted_not_alarmed():
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al, settings=LinkSettings(grace_s=0))
    mocap = watch.add(LinkMonitor("mocap", timeout_s=0.02, debounce_s=0.2))
    mocap.rx()
    watch.poll()
    await asyncio.sleep(0.05)
    watch.poll()  # down (shown at once) ...
    assert not bus.latest("link/mocap").up and not bus.latest("link/mocap").connecting
    assert not al.is_active("mocap.lost")  # ... but no alarm yet
    mocap.rx()
    watch.poll()
    assert bus.latest("link/mocap").up and al.listed() == []  # nothing left to acknowledge
    assert (mocap.dropouts, mocap.short_dropouts) == (1, 1)
    await asyncio.sleep(0.05)
    watch.poll()
    await asyncio.sleep(0.2)
    watch.poll()  # a loss past the debounce: the alarm
    assert al.is_active("mocap.lost") and (mocap.dropouts, mocap.short_dropouts) == (2, 1)
    mocap.rx()
    watch.poll()
    assert not al.is_active("mocap.lost") and mocap.short_dropouts == 1


async def test_grace_ends_after_grace_s_for_links_never_heard():
    bus = Bus()
    al = Alarms(bus)
    watch = LinkWatch(bus, al, settings=LinkSettings(grace_s=0.05, settle_s=1.0))
    watch.add(LinkMonitor("mavlink", timeout_s=0.01, severity="critical", expected=True))
    watch.poll()
    assert bus.latest("link/mavlink").connecting and not al.is_active("mavlink.lost")
    await asyncio.sleep(0.07)
    watch.poll()
    assert not watch.in_grace()
    assert not bus.latest("link/mavlink").connecting and al.is_active("mavlink.lost")


def test_link_settings_are_checked():
    import pytest

    from groundstation.core.config import ConfigError, build_dataclass

    with pytest.raises(ConfigError, match=r"\[links\].grace_s"):
        build_dataclass(LinkSettings, {"grace_s": -1}, "[links]")
