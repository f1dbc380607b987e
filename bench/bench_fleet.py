"""Fleet scaling: N ground stations' mirror through one broker into one fleet view.

For each N in `--vehicles` (default 1,2,5,10) it launches, as a user would, a mosquitto broker,
N `groundstation run` processes (uav1..uavN, each on its own ports, each mirroring
`gs/{vehicle}/...` at 5 Hz) and one `groundstation fleet`, then for `--duration` seconds
measures:
- the lag from a mirror message's own timestamp to the fleet view (`/api/fleet` lag_ms), next
  to the baseline: a bare aiomqtt subscriber in this process on the same messages;
- CPU (% of one core) of the broker, of the fleet view, and of the ground stations per vehicle
  (psutil, every process of each, relay processes included).

    python bench/bench_fleet.py [--vehicles 1,2,5,10] [--duration 20]

Numbers on the shared 2-core machines are noisy; quote medians and read the trend.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import httpx  # noqa: E402
import psutil  # noqa: E402

from groundstation.devices.mqtt import make_client  # noqa: E402


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q / 100 * (len(xs) - 1))))] if xs else float("nan")


@contextlib.contextmanager
def mosquitto() -> Iterator[tuple[str, psutil.Process]]:
    exe = shutil.which("mosquitto") or "/usr/sbin/mosquitto"
    if not os.path.exists(exe):
        raise SystemExit("bench_fleet: needs mosquitto (apt-get install mosquitto)")
    port = free_port()
    d = Path(tempfile.mkdtemp(prefix="bench-fleet-"))
    conf = d / "m.conf"
    conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\nset_tcp_nodelay true\n"
                    "user root\npersistence false\n")
    proc = subprocess.Popen([exe, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    for _ in range(100):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        time.sleep(0.05)
    try:
        yield f"mqtt://127.0.0.1:{port}", psutil.Process(proc.pid)
    finally:
        proc.terminate()
        proc.wait(5)
        shutil.rmtree(d, ignore_errors=True)


def spawn(*args: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "groundstation", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))


def tree(p: subprocess.Popen[bytes]) -> list[psutil.Process]:
    try:
        root = psutil.Process(p.pid)
        return [root, *root.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def cpu_window(groups: dict[str, list[subprocess.Popen[bytes]] | psutil.Process],
               seconds: float) -> dict[str, float]:
    """CPU % of one core of each group over `seconds`."""
    procs: dict[str, list[psutil.Process]] = {}
    for name, g in groups.items():
        procs[name] = [g] if isinstance(g, psutil.Process) else [q for p in g for q in tree(p)]
    start = {name: sum(q.cpu_times().user + q.cpu_times().system for q in ps) for name, ps in procs.items()}
    time.sleep(seconds)
    out: dict[str, float] = {}
    for name, ps in procs.items():
        now = 0.0
        for q in ps:
            with contextlib.suppress(psutil.NoSuchProcess):
                ct = q.cpu_times()
                now += ct.user + ct.system
        out[name] = 100.0 * (now - start[name]) / seconds
    return out


async def baseline_lags(url: str, seconds: float) -> list[float]:
    """What a bare subscriber sees: mirror `t` -> receive, on the same broker and messages."""
    lags: list[float] = []
    async with make_client(url, identifier=f"bench-fleet-{os.getpid()}") as c:
        await c.subscribe("gs/+/vsl", qos=0)
        end = time.monotonic() + seconds
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(seconds):
                async for m in c.messages:
                    body = json.loads(bytes(m.payload))  # type: ignore[arg-type]
                    lags.append(time.time() - float(body["t"]))
                    if time.monotonic() > end:
                        break
    return lags


def run_once(n: int, duration_s: float) -> dict[str, float]:
    with mosquitto() as (url, broker):
        stations = []
        for k in range(1, n + 1):
            u = lambda: f"127.0.0.1:{free_port(socket.SOCK_DGRAM)}"  # noqa: E731
            stations.append(spawn("run", "--vehicle", f"uav{k}", "--mqtt", url,
                                  "--http", f"127.0.0.1:{free_port()}", "--viser", f"127.0.0.1:{free_port()}",
                                  "--mavlink", f"udpin:{u()}", "--leader", u(), "--licas", u(),
                                  "--licas-feedback", u(), "--licas-keepalive", u()))
        fleet_port = free_port()
        fleet = spawn("fleet", "--mqtt", url, "--http", f"127.0.0.1:{fleet_port}")
        api = f"http://127.0.0.1:{fleet_port}/api/fleet"
        try:
            deadline = time.monotonic() + 60 + 5 * n
            seen = 0
            while time.monotonic() < deadline:
                with contextlib.suppress(httpx.HTTPError):
                    seen = sum(1 for v in httpx.get(api, timeout=2).json()["vehicles"].values() if v["online"])
                    if seen == n:
                        break
                time.sleep(0.5)
            print(f"  {n} vehicle(s): {seen} online in the fleet view; measuring {duration_s:.0f} s",
                  flush=True)
            box: dict[str, list[float]] = {}

            def sub() -> None:
                box["lags"] = asyncio.run(baseline_lags(url, duration_s))

            th = threading.Thread(target=sub)
            th.start()
            cpu = cpu_window({"broker": broker, "fleet": [fleet], "stations": stations}, duration_s)
            th.join()
            lag = httpx.get(api, timeout=5).json()["lag_ms"]
            base = box.get("lags", [])
            return {"n": n, "online": seen, "fleet_p50": lag["p50"], "fleet_p99": lag["p99"],
                    "base_p50": 1e3 * pct(base, 50), "base_p99": 1e3 * pct(base, 99),
                    "cpu_broker": cpu["broker"], "cpu_fleet": cpu["fleet"],
                    "cpu_gs_per_vehicle": cpu["stations"] / n}
        finally:
            for p in [fleet, *stations]:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
            for p in [fleet, *stations]:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", default="1,2,5,10", help="the fleet sizes to measure (default 1,2,5,10)")
    ap.add_argument("--duration", type=float, default=20.0, help="seconds measured per size (default 20)")
    a = ap.parse_args()
    rows = []
    for n in [int(x) for x in a.vehicles.split(",")]:
        rows.append(run_once(n, a.duration))
    print("\n vehicles | fleet lag p50 / p99 ms | bare subscriber p50 / p99 ms | ratio p99 |"
          " CPU % broker | fleet view | ground station per vehicle")
    for r in rows:
        ratio = r["fleet_p99"] / r["base_p99"] if r["base_p99"] else float("nan")
        print(f" {r['n']:8d} | {r['fleet_p50']:8.2f} / {r['fleet_p99']:8.2f}  | {r['base_p50']:10.2f} / "
              f"{r['base_p99']:8.2f}        | {ratio:9.2f} | {r['cpu_broker']:12.1f} | {r['cpu_fleet']:10.1f} |"
              f" {r['cpu_gs_per_vehicle']:6.1f}")


if __name__ == "__main__":
    main()
