"""Two MAVLink links to one simulated aircraft (a repeated --mavlink), over real loopback UDP.

Each link runs through a UDP relay the test can cut (both directions dropped, as a radio out of
range). The aircraft sends every frame on both links (one router feeding two radios), or, as
ArduPilot does on two serial ports, each link carries its own streams (two endpoints of one
model, each with its own sequence numbers).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.core.messages import KillCommand, LandCommand, SetModeCommand
from groundstation.devices.mavlink.link import mavlink, mode_number
from groundstation.sim.aircraft import AircraftEndpoint
from tests.support.waiting import wait_until_async
from tests.vehicle.test_vehicle import FAST, StandInModel


class Relay(asyncio.DatagramProtocol):
    """A UDP relay between the aircraft (which sends to `port`) and the ground station's link at
    `gs_port`; `cut` drops everything both ways. Counts our commands on the way to the aircraft."""

    def __init__(self, gs_port: int) -> None:
        self.gs = ("127.0.0.1", gs_port)
        self.cut = False
        self.front: asyncio.DatagramTransport | None = None
        self.back: asyncio.DatagramTransport | None = None
        self.aircraft: Any = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.to_aircraft: list[Any] = []  # what the ground station sent through this link
        self.port = 0
        self.drop_every = 0  # drop every n-th datagram from the aircraft (a lossy radio); 0: none
        self._n = 0

    async def start(self) -> Relay:
        loop = asyncio.get_running_loop()
        relay = self

        class Back(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                if relay.cut or relay.aircraft is None or relay.front is None:
                    return
                relay.to_aircraft.extend(m for m in relay.parser.parse_buffer(data) or []
                                         if m.get_type() != "BAD_DATA")
                relay.front.sendto(data, relay.aircraft)

        self.front, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        self.back, _ = await loop.create_datagram_endpoint(Back, local_addr=("127.0.0.1", 0))
        self.port = self.front.get_extra_info("sockname")[1]
        return self

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.aircraft = addr
        self._n += 1
        if self.drop_every and self._n % self.drop_every == 0:
            return
        if not self.cut and self.back is not None:
            self.back.sendto(data, self.gs)

    def commands(self, command: int, param2: float | None = None) -> int:
        return sum(1 for m in self.to_aircraft if m.get_type() == "COMMAND_LONG" and m.command == command
                   and (param2 is None or m.param2 == param2))

    def close(self) -> None:
        for t in (self.front, self.back):
            if t is not None:
                t.close()


def _config() -> Config:
    return Config(mavlink="udpin:127.0.0.1:0", mavlink_extra=["udpin:127.0.0.1:0"], http="127.0.0.1:0",
                  mavlink_out=[], sections={"mavlink": dict(FAST), "links": {"grace_s": 0}})


@pytest.fixture
async def two_links() -> AsyncIterator[tuple[GroundStation, Any, Relay, Relay]]:
    gs = GroundStation(_config(), services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 3)
    a = await Relay(svc.link.local_address[1]).start()
    b = await Relay(svc.extra_links[0].local_address[1]).start()
    try:
        yield gs, svc, a, b
    finally:
        a.close()
        b.close()
        await gs.stop()


def mode_number_of(name: str) -> int:
    n = mode_number(name)
    assert n is not None
    return n


def gaps_of(times: list[float], after: float, until: float) -> float:
    ts = [t for t in times if after <= t <= until]
    return max((y - x for x, y in zip(ts, ts[1:], strict=False)), default=float("inf"))


async def test_mirrored_links_deduplicated_failover_without_a_gap_and_no_command_twice(two_links: Any) -> None:
    gs, svc, a, b = two_links
    model = StandInModel()
    ac = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{a.port}", step_model=True,
                          extra_urls=[f"udpout:127.0.0.1:{b.port}"])
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    times: list[float] = []
    try:
        with gs.bus.subscribe("vehicle/attitude") as sub:
            async def collect() -> None:
                with contextlib.suppress(StopAsyncIteration):
                    while True:
                        await sub.get()
                        times.append(time.monotonic())
            collector = asyncio.get_running_loop().create_task(collect())
            await wait_until_async(lambda: svc.connected, 5, "the aircraft's heartbeat")
            await wait_until_async(lambda: all(h.timesync_answered > 0 for h in svc.redundant.health), 5,
                                   "TIMESYNC answered on both links")
            await wait_until_async(lambda: len(times) > 40, 10, "the requested ATTITUDE stream")
            state = svc.state()["links"]  # /api/state's mavlink.links
            assert [x["live"] for x in state] == [True, True] and state[0]["active"]
            assert all(x["rtt_ms"] is not None and x["rtt_ms"] < 1000 for x in state), state
            assert all(x["loss_pct"] < 5 and x["rate_hz"] > 20 for x in state), state  # loopback: no loss
            assert state[1]["duplicates"] > 0 and state[0]["mirrored"] and state[1]["mirrored"]
            # each frame once: what the service took is at most what the aircraft sent
            delivered = sum(h.delivered for h in svc.redundant.health)
            assert delivered <= ac.stats["sent"] + 5
            assert sum(h.duplicates for h in svc.redundant.health) > 0.5 * delivered

            # a command goes out once, on the active link
            assert (await gs.bus.request("cmd/vehicle/mode", SetModeCommand("GUIDED"))).ok
            guided = float(mode_number_of("GUIDED"))
            assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, guided),
                    b.commands(mavlink.MAV_CMD_DO_SET_MODE, guided)) == (1, 0)

            # cut the active link: telemetry goes on with no gap, a warning names the link
            t_cut = time.monotonic()
            a.cut = True
            await wait_until_async(lambda: gs.alarms.is_active("mavlink.link_lost"), 5, "mavlink.link_lost")
            await asyncio.sleep(0.5)
            t_end = time.monotonic()
            assert gaps_of(times, t_cut - 0.5, t_end) < 0.25, "a gap in the attitude stream"
            assert not gs.alarms.is_active("mavlink.lost") and svc.connected
            alarm = next(x for x in gs.alarms.listed() if x.id == "mavlink.link_lost")
            assert alarm.severity == "warning" and svc.link.url in alarm.text
            assert svc.redundant.active == 1
            # after the cut a command goes out on the other link, once
            assert (await gs.bus.request("cmd/vehicle/mode", SetModeCommand("LOITER"))).ok
            loiter = float(mode_number_of("LOITER"))
            assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter),
                    b.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter)) == (0, 1)

            # the link is back: the warning clears; land (e-stop class) goes out on both links
            a.cut = False
            await wait_until_async(lambda: not gs.alarms.is_active("mavlink.link_lost"), 5, "the warning cleared")
            assert (await gs.bus.request("cmd/vehicle/land", LandCommand())).ok
            land = float(mode_number_of("LAND"))
            assert a.commands(mavlink.MAV_CMD_DO_SET_MODE, land) >= 1
            assert b.commands(mavlink.MAV_CMD_DO_SET_MODE, land) >= 1
            assert ac.mode == "LAND"
            collector.cancel()
    finally:
        await ac.stop()


async def test_loss_by_sequence_per_link_and_the_other_link_fills_in(two_links: Any) -> None:
    gs, svc, a, b = two_links
    b.drop_every = 10  # link 2 loses a tenth of the aircraft's frames
    a.drop_every = 4  # link 1 (the preferred one) a quarter (other ones)
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{a.port}", step_model=True,
                          extra_urls=[f"udpout:127.0.0.1:{b.port}"])
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        await wait_until_async(lambda: svc.connected and svc.redundant.health[1].rx > 400, 15, "traffic")
        h1, h2 = svc.redundant.health
        assert 6.0 < h2.loss_pct() < 14.0, h2.loss_pct()
        assert 19.0 < h1.loss_pct() < 31.0, h1.loss_pct()
        # the link with less loss is the active one: commands go there
        await wait_until_async(lambda: svc.redundant.active == 1, 5, "link 2 active")
        assert (await gs.bus.request("cmd/vehicle/mode", SetModeCommand("LOITER"))).ok
        loiter = float(mode_number_of("LOITER"))
        assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter), b.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter)) \
            in ((0, 1), (0, 2), (0, 3))  # on link 2 only (its own retries if an ack was lost)
        # mirrored: what one link lost the other brought, each frame once
        delivered = h1.delivered + h2.delivered
        # the union is more than either link brought: what one lost, the other filled in
        assert delivered > max(h1.rx, h2.rx) + 0.03 * ac.stats["sent"], (delivered, h1.rx, h2.rx)
        assert h1.delivered + h2.delivered + h1.duplicates + h2.duplicates <= h1.rx + h2.rx
    finally:
        await ac.stop()


async def test_both_links_cut_is_the_vehicle_lost(two_links: Any) -> None:
    gs, svc, a, b = two_links
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{a.port}", step_model=True,
                          extra_urls=[f"udpout:127.0.0.1:{b.port}"])
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        await wait_until_async(lambda: svc.connected, 5, "the aircraft's heartbeat")
        a.cut = b.cut = True
        await wait_until_async(lambda: gs.alarms.is_active("mavlink.lost"), 5, "mavlink.lost")
        assert not svc.connected
        # a kill with no live link still goes out on every link (nothing answers: not accepted)
        n = a.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), b.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
        res = await gs.bus.request("cmd/vehicle/kill", KillCommand(True))
        assert not res.ok and res.status == "unavailable"
        assert (a.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM), b.commands(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)) == n
    finally:
        await ac.stop()


async def test_links_with_their_own_streams_follow_the_active_one(two_links: Any) -> None:
    """ArduPilot's SERIAL1 and SERIAL2: one autopilot, each channel its own sequence numbers."""
    gs, svc, a, b = two_links
    model = StandInModel()
    ac_a = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{a.port}", step_model=True)
    ac_b = AircraftEndpoint(model, url=f"udpout:127.0.0.1:{b.port}")
    ac_b.link.mav.seq = 100  # its own sequence (the two would otherwise send the same bytes in step)
    for ac in (ac_a, ac_b):
        ac.intervals["HEARTBEAT"] = 0.05
        await ac.start()
    times: list[float] = []
    try:
        with gs.bus.subscribe("vehicle/attitude") as sub:
            async def collect() -> None:
                with contextlib.suppress(StopAsyncIteration):
                    while True:
                        await sub.get()
                        times.append(time.monotonic())
            collector = asyncio.get_running_loop().create_task(collect())
            await wait_until_async(lambda: svc.connected and len(times) > 40, 10, "the ATTITUDE stream")
            st = svc.redundant.health
            assert st[1].rx > 20 and st[1].duplicates < 0.1 * st[1].rx  # not copies: its own streams
            held = st[1].rx - st[1].delivered
            assert held > 0.8 * st[1].rx  # ... held back while the active link carries them
            # one stream's rate on the bus, not two
            t0 = time.monotonic()
            n0 = len(times)
            await asyncio.sleep(1.0)
            rate = (len(times) - n0) / (time.monotonic() - t0)
            sent = ac_a.intervals.get("ATTITUDE")
            assert sent is not None
            assert rate < 1.5 / sent, (rate, 1 / sent)
            assert not st[1].mirrored and st[1].duplicates < 0.1 * st[1].rx
            t_cut = time.monotonic()
            a.cut = True
            await wait_until_async(lambda: st[1].delivered > 50 and svc.redundant.active == 1, 5, "failover")
            await asyncio.sleep(0.5)
            # the gap is the failover's wait (0.3 s) and no more
            assert gaps_of(times, t_cut - 0.5, time.monotonic()) < 0.6
            assert svc.connected and not gs.alarms.is_active("mavlink.lost")
            collector.cancel()
    finally:
        for ac in (ac_a, ac_b):
            await ac.stop()


def test_a_repeated_mavlink_flag_is_several_links(tmp_path: Any) -> None:
    import argparse

    from groundstation.commands import run
    from groundstation.core import config as cfgmod

    p = argparse.ArgumentParser()
    run.add_arguments(p)
    args = p.parse_args(["--mavlink", "/dev/ttyUSB0,57600", "--master", "udpin:0.0.0.0:14560"])
    cfg = cfgmod.load(overrides={"mavlink": args.mavlink}, env={})
    assert (cfg.mavlink, cfg.mavlink_extra) == ("/dev/ttyUSB0,57600", ["udpin:0.0.0.0:14560"])
    toml = tmp_path / "gs.toml"
    toml.write_text('mavlink = ["/dev/ttyUSB0,57600", "udpin:0.0.0.0:14560"]\n')
    cfg = cfgmod.load(toml, env={})
    assert (cfg.mavlink, cfg.mavlink_extra) == ("/dev/ttyUSB0,57600", ["udpin:0.0.0.0:14560"])
    cfg = cfgmod.load(toml, overrides={"mavlink": ["udpin:0.0.0.0:1"]}, env={})  # flags win
    assert (cfg.mavlink, cfg.mavlink_extra) == ("udpin:0.0.0.0:1", [])
    with pytest.raises(cfgmod.ConfigError):
        cfgmod.load(overrides={"mavlink": ["udpin:0.0.0.0:14550", "nonsense://x"]}, env={})


def test_a_sources_own_repeated_bytes_are_not_copies() -> None:
    """A heartbeat's bytes repeat whenever its seq comes round again: never taken for a copy."""
    from groundstation.devices.mavlink.link import MavlinkLink
    from groundstation.vehicle.redundant import RedundantLinks

    got: list[str] = []
    a, b = MavlinkLink("udpin:127.0.0.1:0"), MavlinkLink("udpin:127.0.0.1:0")
    red = RedundantLinks([a, b], lambda m: got.append(m.get_type()))
    src = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    frames = []
    for i in range(1024):  # the seq wraps four times; heartbeats every 256 frames: the same bytes
        m = src.heartbeat_encode(2, 3, 81, 4, 4) if i % 256 == 7 else src.attitude_encode(i, 0, 0, 0, 0, 0, 0)
        frames.append(bytes(m.pack(src)))
        src.seq = (src.seq + 1) % 256
    assert frames[7] == frames[7 + 256]  # the bytes do repeat
    for f in frames:
        a.feed(f)
        b.feed(f)  # and every frame's copy on the other link
    assert len(got) == 1024 and got.count("HEARTBEAT") == 4
    assert red.health[1].duplicates == 1024 and red.health[0].duplicates == 0


async def test_a_stream_link_beside_a_datagram_link() -> None:
    """A radio's byte stream (here TCP, framed like serial) beside UDP: cut the UDP one and the
    stream carries on, no gap; the next command goes out once, on the stream."""
    cfg = Config(mavlink="udpin:127.0.0.1:0", mavlink_extra=["tcpin:127.0.0.1:0"], http="127.0.0.1:0",
                 mavlink_out=[], sections={"mavlink": dict(FAST), "links": {"grace_s": 0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 3)
    a = await Relay(svc.link.local_address[1]).start()
    tcp_port = svc.extra_links[0].local_address[1]
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{a.port}", step_model=True,
                          extra_urls=[f"tcp:127.0.0.1:{tcp_port}"])
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    times: list[float] = []
    try:
        with gs.bus.subscribe("vehicle/attitude") as sub:
            async def collect() -> None:
                with contextlib.suppress(StopAsyncIteration):
                    while True:
                        await sub.get()
                        times.append(time.monotonic())
            collector = asyncio.get_running_loop().create_task(collect())
            red = svc.redundant
            await wait_until_async(lambda: svc.connected and len(times) > 40 and red.health[1].rx > 40, 10,
                                   "both links carrying the stream")
            # the same frames on both (whichever comes first is kept): mirrored links
            assert red.health[0].duplicates + red.health[1].duplicates > 20 and red.health[1].mirrored
            t_cut = time.monotonic()
            a.cut = True
            await wait_until_async(lambda: gs.alarms.is_active("mavlink.link_lost"), 5, "mavlink.link_lost")
            await asyncio.sleep(0.5)
            assert gaps_of(times, t_cut - 0.5, time.monotonic()) < 0.25
            assert svc.connected and not gs.alarms.is_active("mavlink.lost")
            n_tcp = ac.rx_by_link[1].get("COMMAND_LONG", 0)
            assert (await gs.bus.request("cmd/vehicle/mode", SetModeCommand("LOITER"))).ok
            loiter = float(mode_number_of("LOITER"))
            assert a.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter) == 0
            assert ac.rx_by_link[1].get("COMMAND_LONG", 0) == n_tcp + 1 and ac.mode == "LOITER"
            collector.cancel()
    finally:
        await ac.stop()
        a.close()
        await gs.stop()


class Tap(asyncio.DatagramProtocol):
    """A QGroundControl on a `--mavlink-out` output: what it hears, and a socket to command with."""

    def __init__(self) -> None:
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.heartbeats: list[float] = []
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: Any = None

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.peer = addr
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.heartbeats.append(time.monotonic())


async def test_a_gcs_beside_us_keeps_the_aircraft_over_the_other_link_inline() -> None:
    loop = asyncio.get_running_loop()
    tap = Tap()
    tap_tr, _ = await loop.create_datagram_endpoint(lambda: tap, local_addr=("127.0.0.1", 0))
    tap.transport = tap_tr
    tap_port = tap_tr.get_extra_info("sockname")[1]
    cfg = Config(mavlink="udpin:127.0.0.1:0", mavlink_extra=["udpin:127.0.0.1:0"], http="127.0.0.1:0",
                 mavlink_out=[f"udpout:127.0.0.1:{tap_port}"],
                 sections={"mavlink": {**FAST, "forwarder": "inline"}, "links": {"grace_s": 0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await asyncio.wait_for(svc.ready.wait(), 3)
    a = await Relay(svc.link.local_address[1]).start()
    b = await Relay(svc.extra_links[0].local_address[1]).start()
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{a.port}", step_model=True,
                          extra_urls=[f"udpout:127.0.0.1:{b.port}"])
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        await wait_until_async(lambda: svc.connected and len(tap.heartbeats) > 5 and tap.peer is not None, 5,
                               "the GCS beside us hears the aircraft")
        t_cut = time.monotonic()
        a.cut = True
        await asyncio.sleep(1.0)
        # it still hears the aircraft (over link 2), after the failover's 0.3 s
        assert gaps_of(tap.heartbeats, t_cut - 0.5, time.monotonic()) < 0.6
        # and its command reaches the aircraft over link 2
        qgc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        loiter = mode_number_of("LOITER")
        cmd = qgc.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, loiter, 0, 0, 0, 0, 0)
        tap_tr.sendto(bytes(cmd.pack(qgc)), tap.peer)
        await wait_until_async(lambda: ac.mode == "LOITER", 5, "the GCS's mode change")
        assert b.commands(mavlink.MAV_CMD_DO_SET_MODE, float(loiter)) == 1
        assert a.commands(mavlink.MAV_CMD_DO_SET_MODE, float(loiter)) == 0
    finally:
        await ac.stop()
        a.close()
        b.close()
        await gs.stop()
        tap_tr.close()
