"""MAVLink ingest: messages/s through our link into the bus, beside raw pymavlink on the same bytes.

Both sides get the same datagrams (a vehicle's mix: ATTITUDE 50 Hz, LOCAL_POSITION_NED 20 Hz,
GLOBAL_POSITION_INT 5 Hz, SYS_STATUS/BATTERY_STATUS 2 Hz, HEARTBEAT 1 Hz, one message per
datagram as ArduPilot sends them):

- baseline: `MAVLink.parse_buffer` on each datagram, nothing else;
- ours: `VehicleService`'s link callback (forwarding hook, parse, NED->ENU conversion, bus
  publish of the typed message and of `MavlinkRaw`) with one bus subscriber attached.

Sockets are left out on both sides (the kernel's cost is the same for both). Each round runs
both, alternately; the figures are medians and percentiles of the rounds, and the ratio of
our time per message to the baseline's. The machine is shared, so single runs are noisy.

    python bench/bench_mavlink_ingest.py            # ~10 s
    python bench/bench_mavlink_ingest.py --long     # ~60 s
"""

from __future__ import annotations

import argparse
import statistics
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.vehicle.service import MavlinkSettings, VehicleService


def vehicle_datagrams(seconds: float) -> list[bytes]:
    """The datagrams a vehicle sends in `seconds` at the default requested rates."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out: list[bytes] = []

    def pack(m: mavlink.MAVLink_message) -> bytes:
        b = m.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return bytes(b)

    ticks = int(seconds * 100)
    for i in range(ticks):  # 100 Hz base tick
        t_ms = i * 10
        if i % 100 == 0:
            out.append(pack(mav.heartbeat_encode(2, 3, 209, 16, 4)))
        if i % 2 == 0:
            out.append(pack(mav.attitude_encode(t_ms, 0.01 * (i % 7), -0.02, 1.0 + 0.001 * i, 0.1, 0.2, 0.3)))
        if i % 5 == 0:
            out.append(pack(mav.local_position_ned_encode(t_ms, 1.0, 2.0, -2.0, 0.1, 0.2, 0.0)))
        if i % 20 == 0:
            out.append(pack(mav.global_position_int_encode(t_ms, 557855000, 125211000, 12000, 2000, 1, 2, 3, 9000)))
        if i % 50 == 0:
            out.append(pack(mav.sys_status_encode(0, 0, 0, 250, 24500, 2200, 80, 0, 0, 0, 0, 0, 0)))
            out.append(pack(mav.battery_status_encode(0, 0, 1, 2500, [4080] * 6 + [65535] * 4, 2200, 100, -1, 80)))
    return out


def run_baseline(data: list[bytes]) -> float:
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    n = 0
    t0 = time.perf_counter()
    for d in data:
        msgs = mav.parse_buffer(d)
        if msgs:
            n += len(msgs)
    dt = time.perf_counter() - t0
    assert n == len(data)
    return dt


def run_ours(data: list[bytes]) -> float:
    gs = GroundStation(Config(mavlink="udpin:127.0.0.1:0"), services=[])
    svc = VehicleService(gs, MavlinkSettings())
    sub = gs.bus.subscribe("vehicle/*", maxsize=100000)  # a consumer, as the web/recorder are
    feed = svc.link.feed
    t0 = time.perf_counter()
    for d in data:
        feed(d)
    dt = time.perf_counter() - t0
    assert svc.link.stats.rx_messages == len(data), svc.link.stats.as_dict()
    assert gs.bus.count("vehicle/attitude") > 0 and sub.dropped == 0
    sub.close()
    return dt


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--long", action="store_true", help="more rounds (~60 s)")
    ap.add_argument("--rounds", type=int, default=None)
    args = ap.parse_args()
    rounds = args.rounds or (40 if args.long else 10)
    data = vehicle_datagrams(60.0)  # one minute of flight, ~5.2k messages
    print(f"{len(data)} datagrams per round ({sum(map(len, data))} bytes), {rounds} rounds")
    run_baseline(data)
    run_ours(data)  # warm-up: imports, caches
    base_rates: list[float] = []
    our_rates: list[float] = []
    ratios: list[float] = []
    for _ in range(rounds):
        tb = run_baseline(data)
        to = run_ours(data)
        base_rates.append(len(data) / tb)
        our_rates.append(len(data) / to)
        ratios.append(to / tb)
    for name, r in (("pymavlink parse_buffer (baseline)", base_rates), ("ours: link -> bus", our_rates)):
        print(f"{name:36s} median {statistics.median(r):9.0f} msg/s   p10 {pct(r, 0.1):9.0f}   p90 {pct(r, 0.9):9.0f}")
    print(f"time per message, ours / baseline: median {statistics.median(ratios):.2f}x "
          f"(p10 {pct(ratios, 0.1):.2f}x, p90 {pct(ratios, 0.9):.2f}x); aim < 2x")
    # the least disturbed round of each (timeit's rule: noise only ever adds time)
    print(f"best rounds: baseline {max(base_rates):.0f} msg/s, ours {max(our_rates):.0f} msg/s, "
          f"ratio {max(base_rates) / max(our_rates):.2f}x")
    print("note: shared 2-core machine, other jobs running: expect +-20% between runs")


if __name__ == "__main__":
    main()
