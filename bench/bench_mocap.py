"""Motion-capture costs: the bridge's per-frame work, the ground station's per-pose work, and the
pose latency from the MQTT broker to `vehicle/pose`, each next to a baseline measured in the
same run.

    python bench/bench_mocap.py            # ~20 s
    python bench/bench_mocap.py --long     # more rounds and samples

Baselines: `json.dumps` of the same two poses (the least a bridge must do per frame); a bare
`bus.publish` of the same two messages (the least the ground station must do per pose pair);
a raw MQTT publish -> subscriber round trip on the same broker (the floor under the
broker -> `vehicle/pose` latency). Numbers on a shared 2-core machine are noisy.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.app import GroundStation  # noqa: E402
from groundstation.core.config import Config  # noqa: E402
from groundstation.core.messages import MocapPose  # noqa: E402
from groundstation.devices.mocap.bridge import MocapBridge  # noqa: E402
from groundstation.devices.mocap.codec import encode_pose  # noqa: E402
from groundstation.devices.mqtt import EmbeddedBroker, make_client  # noqa: E402
from groundstation.mocap.service import MocapService, MocapSettings  # noqa: E402


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(p / 100 * len(xs)))]


def rounds(fn, n_rounds: int, n_ops: int) -> list[float]:
    """Per-operation time (us) of `fn` over `n_rounds` rounds of `n_ops` calls."""
    out = []
    for _ in range(n_rounds):
        t0 = time.perf_counter()
        for _ in range(n_ops):
            fn()
        out.append((time.perf_counter() - t0) / n_ops * 1e6)
    return out


def report(name: str, xs: list[float], base: list[float], unit: str = "us") -> None:
    m, b = statistics.median(xs), statistics.median(base)
    print(f"{name:<44} median {m:8.2f} {unit}  p90 {pct(xs, 90):8.2f}  p99 {pct(xs, 99):8.2f}   "
          f"baseline median {b:8.2f} {unit}  ratio {m / b:5.2f}")


def bench_bridge(n_rounds: int, n_ops: int) -> None:
    bridge = MocapBridge("mock", None, {"uav": "drone", "tip": "tip"}, "mqtt://127.0.0.1:1",
                         up_axis="y", rate_hz=0)
    bridge.stats.mqtt_connected = True
    frame = {"drone": ((1.0, 2.0, 0.5), (0.99, 0.01, 0.1, 0.02)),
             "tip": ((1.1, 1.0, 0.4), (0.98, 0.02, 0.15, 0.01))}
    k = [0]

    def step() -> None:
        k[0] += 1
        bridge._on_frame(1.7e9 + k[0] * 0.01, frame)
        while not bridge._out.empty():
            bridge._out.get_nowait()

    def base() -> None:
        k[0] += 1
        for p, q in frame.values():
            json.dumps({"t": 1.7e9 + k[0] * 0.01, "p": list(p), "q": list(q)}).encode()

    xs = rounds(step, n_rounds, n_ops)
    bs = rounds(base, n_rounds, n_ops)
    report("bridge frame (2 bodies: ENU + encode)", xs, bs)
    _ = encode_pose


def bench_service(n_rounds: int, n_ops: int) -> None:
    gs = GroundStation(Config(), services=[])
    svc = MocapService(gs, MocapSettings())
    k = [0]

    def step() -> None:
        k[0] += 1
        t = 1.7e9 + k[0] * 0.01
        svc.on_pose("mocap/uav", MocapPose(t, "uav", (1.0, 2.0, 2.0), (0.99, 0.01, 0.1, 0.02)))
        svc.on_pose("mocap/tip", MocapPose(t, "tip", (1.1, 2.1, 1.0), (1.0, 0.0, 0.0, 0.0)))

    def base() -> None:
        k[0] += 1
        t = 1.7e9 + k[0] * 0.01
        gs.bus.publish("mocap/uav", MocapPose(t, "uav", (1.0, 2.0, 2.0), (0.99, 0.01, 0.1, 0.02)))
        gs.bus.publish("mocap/tip", MocapPose(t, "tip", (1.1, 2.1, 1.0), (1.0, 0.0, 0.0, 0.0)))

    xs = rounds(step, n_rounds, n_ops)
    bs = rounds(base, n_rounds, n_ops)
    report("ground station pose pair (+ pose, tip, alpha)", xs, bs)


async def bench_latency(n: int) -> None:
    broker = EmbeddedBroker("127.0.0.1", 0)
    broker.start()
    try:
        gs = GroundStation(Config(http="127.0.0.1:0", mqtt=broker.url),
                           services=["groundstation.mqtt", "groundstation.mocap"])
        await gs.start()
        sent: dict[float, float] = {}
        lat: list[float] = []
        gs.bus.listen("vehicle/pose", lambda _t, vp: lat.append((time.perf_counter() - sent.pop(vp.t, 0.0)) * 1e3)
                      if vp.t in sent else None)
        raw: list[float] = []
        async with make_client(broker.url) as pub, make_client(broker.url) as sub:
            await sub.subscribe("bench/raw", 0)
            await asyncio.sleep(1.0)  # the ground station's MQTT link connects and subscribes

            async def pump() -> None:
                async for m in sub.messages:
                    raw.append((time.perf_counter() - float(bytes(m.payload))) * 1e3)

            task = asyncio.create_task(pump())
            t_base = time.time()
            for i in range(2 * n):  # alternate, so neither message waits behind the other
                if i % 2 == 0:
                    t = round(t_base + i * 0.01, 6)
                    sent[t] = time.perf_counter()
                    await pub.publish("mocap/uav1/uav/pose", encode_pose(t, (1.0, 2.0, 2.0), (1.0, 0.0, 0.0, 0.0)))
                else:
                    await pub.publish("bench/raw", repr(time.perf_counter()).encode())
                await asyncio.sleep(0.005)
            await asyncio.sleep(0.3)
            task.cancel()
        await gs.stop()
    finally:
        broker.stop()
    if lat and raw:
        report(f"broker -> vehicle/pose latency ({len(lat)} of {n})", lat, raw, unit="ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--long", action="store_true", help="more rounds and samples")
    a = ap.parse_args()
    n_rounds, n_ops, n_lat = (60, 5000, 3000) if a.long else (20, 2000, 500)
    print("motion capture benchmarks (shared machine: expect noise)")
    bench_bridge(n_rounds, n_ops)
    bench_service(n_rounds, n_ops)
    asyncio.run(bench_latency(n_lat))


if __name__ == "__main__":
    main()
