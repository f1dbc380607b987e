"""Redundant links: the cost of a second link to the same autopilot, beside one link.

Both sides get a vehicle's minute of datagrams (bench_mavlink_ingest.py's mix, one message per
datagram):

- baseline: `VehicleService` with one link (`--mavlink A`), each datagram fed once;
- ours: `VehicleService` with two links (`--mavlink A --mavlink B`), each datagram fed to both
  links (two radios behind one router): twice the frames decoded, the copies dropped by
  `vehicle/redundant.py`, each message delivered once.

Sockets are left out (the kernel's cost per datagram is the same). Rounds alternate; the figures
are medians and percentiles of the rounds, and the ratio of the time per distinct message. The
floor is 2x (every frame is decoded twice); what is above it is the de-duplication's own cost.

    python bench/bench_redundant_links.py            # ~10 s
    python bench/bench_redundant_links.py --quick    # ~3 s
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from bench.bench_mavlink_ingest import pct, vehicle_datagrams  # noqa: E402
from groundstation.app import GroundStation  # noqa: E402
from groundstation.core.config import Config  # noqa: E402
from groundstation.vehicle.service import MavlinkSettings, VehicleService  # noqa: E402


def run(data: list[bytes], links: int) -> float:
    extra = ["udpin:127.0.0.1:0"] if links == 2 else []
    gs = GroundStation(Config(mavlink="udpin:127.0.0.1:0", mavlink_extra=extra), services=[])
    svc = VehicleService(gs, MavlinkSettings())
    sub = gs.bus.subscribe("vehicle/*", maxsize=100000)
    feeds = [svc.link.feed] + [ln.feed for ln in svc.extra_links]
    t0 = time.perf_counter()
    if links == 1:
        feed = feeds[0]
        for d in data:
            feed(d)
    else:
        fa, fb = feeds
        for d in data:
            fa(d)
            fb(d)
    dt = time.perf_counter() - t0
    n = gs.bus.count("vehicle/attitude")
    assert n > 0 and sub.dropped == 0
    if links == 2:
        assert svc.redundant is not None
        h = svc.redundant.health
        assert h[0].delivered + h[1].delivered == len(data), [x.delivered for x in h]
        assert h[1].duplicates == len(data)
    sub.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 rounds")
    ap.add_argument("--rounds", type=int, default=None)
    args = ap.parse_args()
    rounds = args.rounds or (3 if args.quick else 10)
    data = vehicle_datagrams(60.0)
    print(f"{len(data)} datagrams per round, {rounds} rounds")
    run(data, 1)
    run(data, 2)  # warm-up
    one: list[float] = []
    two: list[float] = []
    ratios: list[float] = []
    for _ in range(rounds):
        t1 = run(data, 1)
        t2 = run(data, 2)
        one.append(len(data) / t1)
        two.append(len(data) / t2)
        ratios.append(t2 / t1)
    for name, r in (("one link (baseline)", one), ("two mirrored links", two)):
        print(f"{name:24s} median {statistics.median(r):8.0f} distinct msg/s   p10 {pct(r, 0.1):8.0f}   "
              f"p90 {pct(r, 0.9):8.0f}")
    print(f"time per distinct message, two links / one: median {statistics.median(ratios):.2f}x "
          f"(p10 {pct(ratios, 0.1):.2f}x, p90 {pct(ratios, 0.9):.2f}x); floor 2x (each frame decoded twice)")
    print("note: shared 2-core machine, other jobs running: expect +-20% between runs")


if __name__ == "__main__":
    main()
