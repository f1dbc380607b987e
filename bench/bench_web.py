"""Dashboard and 3D-view costs, each next to a baseline measured in the same run.

1. frame build: `Dashboard.build_frame()` (snapshot + fast series + JSON) against the bare
   `json.dumps(snapshot(gs))` of `GET /api/state`.
2. fan-out: frame intervals seen by one fast WebSocket client alone (baseline), then beside
   stalled clients that never read, then beside 9 other fast clients.
3. 3D view: `View3d.update()` (the whole scene, 30 Hz) against one bare viser pose update.

    python bench/bench_web.py            # ~25 s
    python bench/bench_web.py --long     # 4x the samples

The machine is shared (2 cores, other engineers' tests): treat absolute numbers as noisy and
look at the ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import statistics
import time

import numpy as np
import websockets

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.core.state import snapshot


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


def line(name: str, xs: list[float], unit: str, base: list[float] | None = None) -> None:
    med = statistics.median(xs)
    ratio = f"  x{med / statistics.median(base):.2f} of baseline" if base else ""
    print(f"  {name:<38} median {med:8.3f} {unit}  p90 {pct(xs, 90):8.3f}  p99 {pct(xs, 99):8.3f}{ratio}")


def populate(gs: GroundStation) -> None:
    """One of every message the page shows, and a burst of fast series (2 frames' worth)."""
    t = time.time()
    bus = gs.bus
    z = (0.0,) * 4
    bus.publish("vehicle/heartbeat", m.Heartbeat(t, "LOITER", 5, True, 4, 2, 3, 1, 1))
    bus.publish("vehicle/battery", m.Battery(t, 24.0, 18.0, 70.0))
    bus.publish("licas/feedback", m.LicasFeedback(t, 1, (0, 0, 0), (0, 0, 0), z, z, z, z, z, z, z, z))
    bus.publish("teleop/leader", m.LeaderSample(t, "x", 0.05, z, z, t))
    bus.publish("vsl/progress", m.VslProgress(t, 1, 0.5, True, 0.5, 3.9, 0.128, True, "c", None))
    for i in range(4):
        bus.publish("vehicle/attitude", m.Attitude(t + i / 50, 0.1, 0.0, 0.3, 0, 0, 0))
        bus.publish("vehicle/pose", m.VehiclePose(t + i / 50, (0.1, 0.2, 1.5), "mocap"))
        bus.publish("tip/state", m.TipState(t + i / 50, (0.1, 0.2, 0.4), (0.1, 0.0)))
    bus.publish("vsl/state", m.VslState(t, 1, 0.5, 0, 0, 19.0, True, None, None))


async def bench_build(n: int) -> None:
    gs = GroundStation(Config(http="127.0.0.1:0"), services=["groundstation.dashboard"])
    await gs.start()
    dash = gs.services["dashboard"]
    base, build = [], []
    try:
        for _ in range(n):
            populate(gs)
            t0 = time.perf_counter()
            json.dumps(snapshot(gs))
            base.append((time.perf_counter() - t0) * 1e3)
            populate(gs)
            t0 = time.perf_counter()
            frame = dash.build_frame()
            build.append((time.perf_counter() - t0) * 1e3)
    finally:
        await gs.stop()
    print(f"1. frame build ({n} runs, frame {len(frame)} bytes)")
    line("baseline json.dumps(snapshot)", base, "ms")
    line("build_frame (snapshot+series+clean)", build, "ms", base)


async def _stalled(port: int) -> asyncio.StreamWriter:
    reader, writer = await asyncio.open_connection("127.0.0.1", port, limit=1024)
    key = base64.b64encode(os.urandom(16)).decode()
    writer.write((f"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                  f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    await reader.readline()
    return writer


async def _intervals(url: str, seconds: float) -> list[float]:
    out: list[float] = []
    async with websockets.connect(url, max_size=None) as ws:
        await ws.recv()
        await ws.recv()
        last = time.perf_counter()
        t_end = last + seconds
        while time.perf_counter() < t_end:
            await ws.recv()
            now = time.perf_counter()
            out.append((now - last) * 1e3)
            last = now
    return out


async def bench_fanout(seconds: float) -> None:
    gs = GroundStation(Config(http="127.0.0.1:0", sections={"web": {"rate_hz": 25.0, "send_timeout_s": 60.0}}),
                       services=["groundstation.dashboard"])
    await gs.start()
    for i in range(200):  # ~50 kB frames: stalled sockets fill up fast
        gs.alarms.raise_(f"bench.{i}", "warning", "bench", "y" * 200)
    url = f"ws://127.0.0.1:{gs.http_port}/ws"
    try:
        alone = await _intervals(url, seconds)
        stalled = [await _stalled(gs.http_port) for _ in range(5)]
        beside_stalled = await _intervals(url, seconds)
        skipped = sum(c.skipped for c in gs.services["dashboard"].clients)
        for w in stalled:
            w.close()
        many = await asyncio.gather(*(_intervals(url, seconds) for _ in range(10)))
    finally:
        await gs.stop()
    print(f"2. fan-out at 25 Hz, 50 kB frames ({seconds:.0f} s each)")
    line("baseline: one client alone", alone, "ms")
    line("one client beside 5 stalled ones", beside_stalled, "ms", alone)
    line("10 clients at once (all intervals)", [x for xs in many for x in xs], "ms", alone)
    print(f"  frames the stalled clients skipped (latest-frame-wins): {skipped}")


async def bench_view3d(n: int) -> None:
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0"), services=["groundstation.view3d"])
    await gs.start()
    view = gs.services["view3d"]
    await gs.supervisor.stop("view3d")  # drive update() ourselves
    populate(gs)
    base, full = [], []
    try:
        for i in range(n):
            t0 = time.perf_counter()
            with view.server.atomic():
                view.uav.position = np.array([0.0, 0.0, 1.5 + 0.001 * i])
            base.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            view.update()
            full.append((time.perf_counter() - t0) * 1e3)
            await asyncio.sleep(0)
    finally:
        await gs.stop()
    print(f"3. 3D view update ({n} runs; at 30 Hz the budget is 33 ms)")
    line("baseline: one pose in server.atomic()", base, "ms")
    line("View3d.update() (uav, 10 vertebrae, arms)", full, "ms", base)
    print(f"  CPU share at 30 Hz: {statistics.median(full) * 30 / 10:.1f} % of one core")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--long", action="store_true", help="4x the samples")
    a = p.parse_args()
    k = 4 if a.long else 1
    print("bench_web (shared 2-core machine: noisy; compare the ratios)")
    # one event loop per ground station: a second one on the same loop after a stop is not
    # served (the closed listening socket stays registered in the loop's selector)
    asyncio.run(bench_build(300 * k))
    asyncio.run(bench_fanout(3.0 * k))
    asyncio.run(bench_view3d(300 * k))


if __name__ == "__main__":
    main()
