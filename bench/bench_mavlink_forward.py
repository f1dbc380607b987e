"""Forwarding latency through `--mavlink-out`, beside a minimal asyncio UDP forwarder.

A harness process plays the vehicle and the second GCS: it sends ATTITUDE at 100 Hz (plus a
heartbeat a second) to the forwarder and times each datagram until it comes back out of the
forwarder's output, with a blocking `recv` (no spinning: the harness has its own process, so no
GIL is shared with the forwarder). The forwarder under test runs in this process:

- baseline: a minimal asyncio DatagramProtocol that `sendto`s every datagram to the output;
- ours: a GroundStation with the vehicle service, `mavlink = udpin:...`, `mavlink_out =
  [udpout:<harness>]`, doing all its usual work (decode, ENU conversion, bus publish, link
  monitor, GCS heartbeat, stream requests) after forwarding in the same datagram callback.

Rounds alternate baseline / ours; latencies are pooled per forwarder. For reference, MAVProxy's
forwarding p99 is 0.8-1.3 ms and p99.9 2.5 ms (as given in the project brief, not measured here).

    python bench/bench_mavlink_forward.py                 # ~40 s
    python bench/bench_mavlink_forward.py --duration 60   # per round
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import socket
import statistics
import time
from multiprocessing.connection import Connection
from typing import Any


def harness(conn: Connection, rate_hz: float) -> None:
    """The vehicle + second GCS, in its own process. Talks to the parent over `conn`."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    conn.send(rx.getsockname()[1])
    while True:
        job = conn.recv()
        if job is None:
            return
        port, n = job
        target = ("127.0.0.1", port)
        frames = []
        for i in range(n):
            b = bytes(mav.attitude_encode(i * 10, 0.01, 0.02, 0.03 + i * 1e-4, 0.1, 0.2, 0.3).pack(mav))
            mav.seq = (mav.seq + 1) % 256
            frames.append(b)
        hb = bytes(mav.heartbeat_encode(2, 3, 209, 16, 4).pack(mav))
        tx.sendto(hb, target)
        time.sleep(0.3)  # let the ground station find the vehicle and send its stream requests
        while True:  # drain
            try:
                rx.recv(2048)
            except TimeoutError:
                break
        lat_us: list[float] = []
        lost = 0
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for i, f in enumerate(frames):
            if i % int(rate_hz) == 0:
                tx.sendto(hb, target)
            t_next += period
            d = t_next - time.perf_counter()
            if d > 0:
                time.sleep(d)
            t0 = time.perf_counter_ns()
            tx.sendto(f, target)
            while True:
                try:
                    got = rx.recv(2048)
                except TimeoutError:
                    lost += 1
                    break
                if got == f:
                    lat_us.append((time.perf_counter_ns() - t0) / 1000.0)
                    break
        conn.send((lat_us, lost))


class _Fwd(asyncio.DatagramProtocol):
    def __init__(self, out: tuple[str, int]) -> None:
        self.out = out
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.transport.sendto(data, self.out)


async def baseline_forwarder(out_port: int) -> tuple[int, Any]:
    loop = asyncio.get_running_loop()
    tr, _ = await loop.create_datagram_endpoint(lambda: _Fwd(("127.0.0.1", out_port)),
                                                local_addr=("127.0.0.1", 0))
    return tr.get_extra_info("sockname")[1], tr


async def our_forwarder(out_port: int) -> tuple[int, Any]:
    from groundstation.app import GroundStation
    from groundstation.core.config import Config

    cfg = Config(mavlink="udpin:127.0.0.1:0", http="127.0.0.1:0",
                 mavlink_out=[f"udpout:127.0.0.1:{out_port}"],
                 sections={"mavlink": {"ack_timeout_s": 0.05, "retries": 1}})
    gs = GroundStation(cfg, services=["groundstation.vehicle"])
    await gs.start()
    svc = gs.services["vehicle"]
    await svc.ready.wait()
    return svc.link.local_address[1], gs


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


async def main_async(duration_s: float, rounds: int, rate_hz: float) -> None:
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=harness, args=(child, rate_hz), daemon=True)
    proc.start()
    loop = asyncio.get_running_loop()
    out_port = await loop.run_in_executor(None, parent.recv)
    n = int(duration_s * rate_hz)
    pooled: dict[str, list[float]] = {"baseline": [], "ours": []}
    lost: dict[str, int] = {"baseline": 0, "ours": 0}
    try:
        for r in range(rounds):
            for name in ("baseline", "ours"):
                port, handle = await (baseline_forwarder if name == "baseline" else our_forwarder)(out_port)
                parent.send((port, n))
                lat, nlost = await loop.run_in_executor(None, parent.recv)
                if name == "baseline":
                    handle.close()
                else:
                    await handle.stop()
                pooled[name].extend(lat)
                lost[name] += nlost
                print(f"round {r + 1}/{rounds} {name:8s} p50 {statistics.median(lat):7.1f} us  "
                      f"p99 {pct(lat, 0.99):7.1f} us  ({len(lat)} samples, {nlost} lost)")
    finally:
        parent.send(None)
        proc.join(2)
    print(f"\nATTITUDE at {rate_hz:g} Hz, {duration_s:g} s x {rounds} rounds per forwarder, one-way through the forwarder")
    for name in ("baseline", "ours"):
        x = pooled[name]
        label = "minimal asyncio forwarder" if name == "baseline" else "groundstation --mavlink-out"
        print(f"{label:28s} p50 {statistics.median(x):7.1f} us   p99 {pct(x, 0.99):7.1f} us   "
              f"p99.9 {pct(x, 0.999):7.1f} us   max {max(x):8.1f} us   lost {lost[name]}")
    b, o = pooled["baseline"], pooled["ours"]
    print(f"ratio ours / baseline: p50 {statistics.median(o) / statistics.median(b):.2f}x   "
          f"p99 {pct(o, 0.99) / pct(b, 0.99):.2f}x   p99.9 {pct(o, 0.999) / pct(b, 0.999):.2f}x  (aim p99 < 2x)")
    print(f"against MAVProxy (brief): p99 {pct(o, 0.99) / 1000:.2f} ms vs 0.8-1.3 ms, "
          f"p99.9 {pct(o, 0.999) / 1000:.2f} ms vs 2.5 ms")
    print("note: shared 2-core machine with other jobs: tails are noisy; compare within one run")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=6.0, help="seconds per round and forwarder")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rate", type=float, default=100.0, help="ATTITUDE rate, Hz")
    ap.add_argument("--long", action="store_true", help="60 s per round")
    args = ap.parse_args()
    asyncio.run(main_async(60.0 if args.long else args.duration, args.rounds, args.rate))


if __name__ == "__main__":
    main()
