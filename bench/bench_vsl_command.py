"""Latency of a stiffness command: HTTP API -> ground station -> MQTT -> VSL node -> serial line.

Measured from just before `POST /api/vsl/stiffness` until the simulated Arduino's serial port
has the complete `$VSL,TGT,...` line, and, in the same run on the same broker, the baseline: a
bare aiomqtt QoS 1 publish -> receive between two clients. Prints p50/p90/p99 of both and the
ratio. Default: 200 commands per broker (well under 60 s); `--long` 2000.

    python bench/bench_vsl_command.py [--long] [--count N] [--mosquitto]

Numbers on the shared 2-core development machines are noisy (other work runs beside it).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import sys
import threading
import time
import uuid

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import httpx  # noqa: E402

from groundstation.app import GroundStation  # noqa: E402
from groundstation.core.config import Config  # noqa: E402
from groundstation.devices.mqtt import EmbeddedBroker, make_client  # noqa: E402
from groundstation.devices.vsl.node import VslNode  # noqa: E402
from groundstation.sim.vsl_hardware import VslHardware  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))]


def report(name: str, xs: list[float]) -> None:
    print(f"  {name:<34} n={len(xs):5d}  p50 {pct(xs, 50) * 1e3:7.3f} ms  p90 {pct(xs, 90) * 1e3:7.3f} ms"
          f"  p99 {pct(xs, 99) * 1e3:7.3f} ms  mean {statistics.fmean(xs) * 1e3:7.3f} ms")


async def bare_mqtt(url: str, n: int) -> list[float]:
    """QoS 1 publish -> receive between two aiomqtt clients on the same broker."""
    out: list[float] = []
    async with make_client(url, identifier=f"b-sub-{uuid.uuid4().hex[:6]}") as sub, \
            make_client(url, identifier=f"b-pub-{uuid.uuid4().hex[:6]}") as pub:
        await sub.subscribe("bench/x", qos=1)
        it = aiter(sub.messages)
        for i in range(n):
            t0 = time.perf_counter()
            await pub.publish("bench/x", str(i).encode(), qos=1)
            await anext(it)
            out.append(time.perf_counter() - t0)
            await asyncio.sleep(0.005)
    return out


async def chain(url: str, n: int) -> tuple[list[float], list[float]]:
    """(API call -> serial line at the Arduino, API round trip) for n commands."""
    hw = VslHardware()
    port = hw.serve_tcp()
    hw.start_clock()
    arrived = threading.Event()
    stamp = [0.0]

    def on_line(line: bytes) -> None:
        if line.startswith(b"$VSL,TGT,"):
            stamp[0] = time.perf_counter()
            arrived.set()

    hw.on_line = on_line
    node = VslNode(f"socket://127.0.0.1:{port}", url, "uav1")
    await node.start()
    gs = GroundStation(Config(http=f"127.0.0.1:{free_port()}", mqtt=url, sections={"mqtt": {"mirror": False}}),
                       services=["groundstation.mqtt", "groundstation.vsl"])
    await gs.start()
    e2e: list[float] = []
    api: list[float] = []
    try:
        while not (gs.links.monitors["vsl"].up() and node.readback.is_set()):  # noqa: ASYNC110
            await asyncio.sleep(0.02)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as http:
            for i in range(n):
                arrived.clear()
                t0 = time.perf_counter()
                r = await http.post("/api/vsl/stiffness", json={"sigma": 0.1 + 0.8 * (i % 2)})
                t1 = time.perf_counter()
                if r.status_code != 202:
                    raise RuntimeError(f"command {i}: {r.status_code} {r.text}")
                # set from the serial thread: poll with short sleeps, never spin (the GIL)
                while not arrived.is_set():  # noqa: ASYNC110
                    await asyncio.sleep(0.0002)
                e2e.append(stamp[0] - t0)
                api.append(t1 - t0)
                await asyncio.sleep(0.005)
    finally:
        await gs.stop()
        await node.stop()
        hw.close()
    return e2e, api


async def run_on(label: str, url: str, n: int) -> None:
    print(f"broker: {label} ({url}), {n} commands")
    base = await bare_mqtt(url, n)
    e2e, api = await chain(url, n)
    report("baseline: bare MQTT QoS1 pub->recv", base)
    report("API call -> serial line written", e2e)
    report("API round trip (202 received)", api)
    print(f"  ratio chain/baseline: p50 {pct(e2e, 50) / pct(base, 50):.1f}x  "
          f"p99 {pct(e2e, 99) / pct(base, 99):.1f}x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--long", action="store_true", help="2000 commands per broker")
    ap.add_argument("--mosquitto", action="store_true", help="also run against /usr/sbin/mosquitto")
    a = ap.parse_args()
    n = 2000 if a.long else a.count
    print("note: shared 2-core machine, other work running: treat the figures as noisy")
    broker = EmbeddedBroker(port=0)
    broker.start()
    try:
        asyncio.run(run_on("embedded amqtt", broker.url, n))
    finally:
        broker.stop()
    if a.mosquitto:
        import subprocess
        import tempfile

        port = free_port()
        d = tempfile.mkdtemp(prefix="bench-mosq-")
        conf = os.path.join(d, "m.conf")
        with open(conf, "w") as f:
            f.write(f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n")
        proc = subprocess.Popen(["/usr/sbin/mosquitto", "-c", conf], stderr=subprocess.DEVNULL)
        try:
            time.sleep(0.3)
            asyncio.run(run_on("mosquitto", f"mqtt://127.0.0.1:{port}", n))
        finally:
            proc.terminate()
            proc.wait(3)


if __name__ == "__main__":
    main()
