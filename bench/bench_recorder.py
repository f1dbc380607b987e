"""What the recorder costs: on the bus publish path, on a teleop-like UDP relay's latency, and
how many messages a second its writer thread writes. Each figure is measured next to a baseline
in the same run (alternating blocks), printed as medians/percentiles and a ratio.

    python bench/bench_recorder.py            # short run, < 60 s
    python bench/bench_recorder.py --long     # 30 s relay blocks

The machines this runs on are shared (2 cores, other jobs): expect noisy numbers; compare the
ratio within one run, not absolute values across runs.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import socket
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from groundstation.core import messages as m  # noqa: E402
from groundstation.core.bus import Bus  # noqa: E402
from groundstation.recording.recorder import LogWriter, Recorder, RecordSettings  # noqa: E402


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p / 100 * len(xs)))]


# ------------------------------------------------------------------ 1. publish path


async def _bursts(bus: Bus, msg: m.Attitude, n: int, burst: int) -> float:
    """ns per publish, timing bursts of `burst` publishes only; between bursts the writer
    thread catches up, so what is timed is the publish path itself, not the GIL's sharing."""
    total = 0
    for _ in range(n // burst):
        t = time.perf_counter_ns()
        for _ in range(burst):
            bus.publish("vehicle/attitude", msg)
        total += time.perf_counter_ns() - t
        await asyncio.sleep(0.003)
    return total / (n // burst * burst)


async def publish_cost(n: int, rounds: int, tmp: Path) -> None:
    msg = m.Attitude(1.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    base, rec_ns = [], []
    for r in range(rounds):
        bus = Bus()
        bus.subscribe("vehicle/*", maxsize=100)  # a typical consumer (web frames) is there too
        base.append(await _bursts(bus, msg, n, 50))
        rec = Recorder(bus, RecordSettings(flush_s=0.5))
        await rec.start(str(tmp / f"pub{r}.mcap"))
        rec_ns.append(await _bursts(bus, msg, n, 50))
        status = await rec.stop()
        assert status["dropped"] == 0 and status["messages"] >= n
    b, w = statistics.median(base), statistics.median(rec_ns)
    print(f"publish path: {n} publishes x {rounds} rounds, timed in bursts of 50")
    print(f"  no recorder   median {b:7.0f} ns/publish")
    print(f"  recorder on   median {w:7.0f} ns/publish   ratio {w / b:.2f}, +{w - b:.0f} ns")


# ------------------------------------------------------------------ 2. writer throughput


def writer_throughput(n: int, tmp: Path) -> None:
    msgs = [m.Attitude(1.0 + i, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0) for i in range(n)]
    t = time.perf_counter()
    with LogWriter(tmp / "w1.mcap", foxglove=False) as w:
        for i, x in enumerate(msgs):
            w.write("vehicle/attitude", x, 1_000_000_000 + i)
    ours = n / (time.perf_counter() - t)
    from mcap.writer import Writer

    t = time.perf_counter()
    with open(tmp / "w0.mcap", "wb") as fh:
        raw = Writer(fh)
        raw.start()
        cid = raw.register_channel("a", "json", 0)
        data = b'{"t":1.0,"roll":0.1,"pitch":0.2,"yaw":0.3,"rollspeed":0.0,"pitchspeed":0.0,"yawspeed":0.0}'
        for i in range(n):
            raw.add_message(cid, 1_000_000_000 + i, data, 1_000_000_000 + i)
        raw.finish()
    pre = n / (time.perf_counter() - t)
    print(f"writer thread work: {n} Attitude messages")
    print(f"  mcap, pre-encoded bytes (floor) {pre:9.0f} msg/s")
    print(f"  LogWriter (to_dict+json+mcap)   {ours:9.0f} msg/s   ratio {ours / pre:.2f}")


async def recorder_drain(n: int, tmp: Path) -> None:
    bus = Bus()
    rec = Recorder(bus, RecordSettings(flush_s=0.5))
    await rec.start(str(tmp / "drain.mcap"))
    msg = m.Attitude(1.0, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    t = time.perf_counter()
    for i in range(n):
        bus.publish("vehicle/attitude", msg)
        if i % 1000 == 0:
            await asyncio.sleep(0)
    while rec.processed < rec.enqueued:  # noqa: ASYNC110 - polling the writer thread's counter
        await asyncio.sleep(0.005)
    rate = n / (time.perf_counter() - t)
    status = await rec.stop()
    print(f"  Recorder end to end (publish -> file, incl. Foxglove views) {rate:9.0f} msg/s, "
          f"dropped {status['dropped']}")


# ------------------------------------------------------------------ 3. relay latency


def harness(port: int, duration_s: float, rate_hz: float, out: mp.Queue) -> None:  # type: ignore[type-arg]
    """Separate process: sends 65-byte datagrams at rate_hz, measures the round trip."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.1)
    rtts: list[float] = []
    period = 1.0 / rate_hz
    end = time.perf_counter() + duration_s
    nxt = time.perf_counter()
    lost = 0
    while time.perf_counter() < end:
        t = time.perf_counter_ns()
        s.sendto(struct.pack("<Q", t) + bytes(57), ("127.0.0.1", port))
        try:
            data, _ = s.recvfrom(128)
            rtts.append((time.perf_counter_ns() - struct.unpack("<Q", data[:8])[0]) / 1000.0)
        except TimeoutError:
            lost += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.perf_counter()))
    out.put((rtts, lost))


class Relay(asyncio.DatagramProtocol):
    """A teleop-like relay: decode, publish two messages (sample + reference), send back."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.time()
        q = (0.1, 0.2, 0.3, 0.4)
        self.bus.publish("teleop/leader", m.LeaderSample(now, f"{addr[0]}:{addr[1]}", 0.02, q, q, now))
        self.bus.publish("teleop/reference", m.FollowerReference(now, 1, 0.02, q, q, False))
        assert self.transport is not None
        self.transport.sendto(data, addr)


async def background(bus: Bus, rate_hz: float) -> None:
    """Other traffic the recorder also writes (attitude, tip, raw MAVLink): rate_hz messages/s."""
    i = 0
    while True:
        t = time.time()
        for _ in range(10):
            bus.publish("vehicle/attitude", m.Attitude(t, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0))
            bus.publish("tip/state", m.TipState(t, (0.0, 0.0, 1.0), (0.01, 0.02)))
            bus.publish("mavlink/raw", m.MavlinkRaw(t, "ATTITUDE", bytes(36)))
            i += 3
        await asyncio.sleep(30 / rate_hz)


async def relay_block(record: bool, seconds: float, tmp: Path, label: str) -> tuple[list[float], int, dict]:
    bus = Bus()
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(lambda: Relay(bus), local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    rec = Recorder(bus, RecordSettings(flush_s=0.5))
    if record:
        await rec.start(str(tmp / f"relay-{label}.mcap"))
    bg = asyncio.create_task(background(bus, 1000.0))
    q: mp.Queue = mp.Queue()  # type: ignore[type-arg]
    proc = mp.Process(target=harness, args=(port, seconds, 1000.0, q))
    proc.start()
    while proc.is_alive() and q.empty():  # noqa: ASYNC110 - another process
        await asyncio.sleep(0.05)
    rtts, lost = await asyncio.to_thread(q.get)
    proc.join()
    bg.cancel()
    status = await rec.stop() if record else {}
    transport.close()
    return rtts, lost, status


async def relay_latency(rounds: int, seconds: float, tmp: Path) -> None:
    res: dict[bool, list[float]] = {False: [], True: []}
    p99s: dict[bool, list[float]] = {False: [], True: []}
    msgs = 0
    dropped = 0
    for r in range(rounds):
        for record in (False, True):
            rtts, lost, status = await relay_block(record, seconds, tmp, f"{r}")
            res[record] += rtts
            p99s[record].append(pct(rtts, 99))
            if record:
                msgs += status["messages"]
                dropped += status["dropped"]
    print(f"relay round trip (1 kHz 65-byte datagrams, 2 publishes each, +1 k msg/s background; "
          f"{rounds} x {seconds:g} s per condition, alternating)")
    for record in (False, True):
        xs = res[record]
        name = "recorder on " if record else "no recorder "
        print(f"  {name} n={len(xs):6d}  p50 {pct(xs, 50):6.0f} us  p99 {pct(xs, 99):6.0f} us  "
              f"p99.9 {pct(xs, 99.9):6.0f} us  max {max(xs):7.0f} us  "
              f"(p99 per block: {', '.join(f'{x:.0f}' for x in p99s[record])})")
    b, w = pct(res[False], 99), pct(res[True], 99)
    print(f"  p99 ratio recorder/none {w / b:.2f}; p50 ratio {pct(res[True], 50) / pct(res[False], 50):.2f}; "
          f"recorded {msgs} messages, dropped {dropped}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="30 s relay blocks, 3 rounds")
    ap.add_argument("--duration", type=float, default=None, help="seconds per relay block")
    args = ap.parse_args()
    seconds = args.duration or (30.0 if args.long else 3.0)
    rounds = 3 if args.long else 4
    print(f"bench_recorder: pid {os.getpid()}, {os.cpu_count()} CPUs, shared machine: noisy figures")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        asyncio.run(publish_cost(5_000, 5, tmp))
        writer_throughput(20_000, tmp)
        asyncio.run(recorder_drain(20_000, tmp))
        asyncio.run(relay_latency(rounds, seconds, tmp))


if __name__ == "__main__":
    main()
