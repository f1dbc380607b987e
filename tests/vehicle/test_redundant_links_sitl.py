"""Two links to the real ArduCopter (SITL): SERIAL0 and `--serial1 udpclient:...`, each through a
cuttable UDP relay. ArduPilot numbers each channel's frames itself and keeps stream rates per
channel, so these links carry streams of their own: the ground station follows the active one,
fails over when it goes silent, and sends the next command once, on the other. Skips without
the SITL binary (tests/support/sitl.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.devices.mavlink.link import mavlink, mode_number
from tests.support.ports import free_udp_port
from tests.support.sitl import SITL_SKIP, sitl_process
from tests.support.waiting import wait_until_async
from tests.vehicle.test_redundant_links import Relay, gaps_of

pytestmark = [pytest.mark.slow, SITL_SKIP]


async def test_sitl_over_two_links_cut_one() -> None:
    gs_a, gs_b = free_udp_port(), free_udp_port()
    cfg = Config(mavlink=f"udpin:127.0.0.1:{gs_a}", mavlink_extra=[f"udpin:127.0.0.1:{gs_b}"],
                 http="127.0.0.1:0", mavlink_out=[],
                 sections={"mavlink": {"link_timeout_s": 3.0, "ack_timeout_s": 1.0, "mode_confirm_s": 3.0}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    a = await Relay(gs_a).start()
    b = await Relay(gs_b).start()
    proc = sitl_process(a.port, speedup=1, extra=("--serial1", f"udpclient:127.0.0.1:{b.port}")).start()
    times: list[float] = []
    try:
        with gs.bus.subscribe("vehicle/attitude") as sub:
            async def collect() -> None:
                with contextlib.suppress(StopAsyncIteration):
                    while True:
                        await sub.get()
                        times.append(time.monotonic())
            collector = asyncio.get_running_loop().create_task(collect())
            await wait_until_async(lambda: svc.connected, 60, "SITL's heartbeat")
            red = svc.redundant
            await wait_until_async(lambda: all(h.rate_hz(time.monotonic()) > 20 for h in red.health), 60,
                                   "the requested streams on both channels")
            await wait_until_async(lambda: all(h.rtt_ms is not None for h in red.health), 10, "TIMESYNC")
            st = svc.state()["links"]
            assert [x["live"] for x in st] == [True, True] and st[0]["active"]
            assert not st[1]["mirrored"], st  # ArduPilot's channels: streams of their own
            # the active link's attitude stream alone on the bus (not both channels')
            n0, t0 = len(times), time.monotonic()
            await asyncio.sleep(2.0)
            one = (len(times) - n0) / (time.monotonic() - t0)
            assert one < 1.3 * red.health[0].rate_hz(time.monotonic()), one
            r = await gs.bus.request("cmd/vehicle/mode", _mode("ALT_HOLD"))
            assert r.ok, r.detail
            alt_hold = float(_number("ALT_HOLD"))
            assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, alt_hold),
                    b.commands(mavlink.MAV_CMD_DO_SET_MODE, alt_hold)) == (1, 0)
            # cut SERIAL0's link
            t_cut = time.monotonic()
            a.cut = True
            await wait_until_async(lambda: gs.alarms.is_active("mavlink.link_lost"), 10, "mavlink.link_lost")
            await asyncio.sleep(1.0)
            gap = gaps_of(times, t_cut - 1.0, time.monotonic())
            print(f"SITL two links: the attitude's longest gap across the cut {gap * 1000:.0f} ms")
            assert gap < 1.0, gap  # the failover's 0.3 s and the stream's period, not a lost vehicle
            assert svc.connected and not gs.alarms.is_active("mavlink.lost")
            assert red.active == 1
            # the next command once, on SERIAL1, and ArduPilot does it
            r = await gs.bus.request("cmd/vehicle/mode", _mode("LOITER"))
            assert r.ok, r.detail
            loiter = float(_number("LOITER"))
            assert (a.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter),
                    b.commands(mavlink.MAV_CMD_DO_SET_MODE, loiter)) == (0, 1)
            assert svc.last_heartbeat.mode == "LOITER"
            a.cut = False
            await wait_until_async(lambda: not gs.alarms.is_active("mavlink.link_lost"), 10, "the warning cleared")
            collector.cancel()
    finally:
        await gs.stop()
        proc.stop()
        a.close()
        b.close()


def _number(name: str) -> int:
    n = mode_number(name)
    assert n is not None
    return n


def _mode(name: str):  # type: ignore[no-untyped-def]
    from groundstation.core.messages import SetModeCommand

    return SetModeCommand(name)
