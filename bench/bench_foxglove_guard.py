"""What the Foxglove guard (`recording/foxglove_guard.py`) costs the ground station's event loop,
against a Foxglove client reading the SDK's server directly (what `--foxglove` did before the
guard), measured in the same run, interleaved.

One process holds a bus and the live server (`FoxgloveLive`, as `run --foxglove` starts it);
the bus carries `vsl/state` at 200 Hz, `vehicle/pose` at 100 Hz and `vehicle/attitude` at
100 Hz. A Foxglove client (another process, as the Foxglove app is) subscribes to every channel
and counts what it receives. In alternating windows:

- `none`: no client (the loop's own lag: the baseline of the baseline);
- `direct`: the client on the SDK's internal port (wss, trusting its certificate): no Python on
  the path, the SDK's native threads only;
- `guard`: the client on the operator's port, through the guard's relay (its own thread and
  event loop, in this process: it shares the GIL with the ground station's loop).

Measured: the event loop's lag (how late `asyncio.sleep(0.005)` wakes, median and p99) and the
messages per second the client reads. The teleop relay is its own process and is not here.

    python bench/bench_foxglove_guard.py --quick     # 3 windows of each, 2 s
    python bench/bench_foxglove_guard.py             # 8 windows of each, 4 s
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

CLIENT = r"""
import asyncio, json, ssl, sys, time
import websockets
url, cafile, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
async def main():
    ctx = ssl.create_default_context(cafile=cafile) if url.startswith("wss") else None
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], ssl=ctx, max_size=None,
                                  compression=None) as ws:
        subs, n = 0, 0
        t_end = None
        while True:
            timeout = 5 if t_end is None else max(0.0, t_end - time.monotonic())
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout)
            except TimeoutError:
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "advertise":
                    subs_list = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs_list}))
                    subs += len(subs_list)
                    if t_end is None:
                        print("ready", flush=True)
                        t_end = time.monotonic() + seconds
            elif t_end is not None:
                n += 1
            if t_end is not None and time.monotonic() >= t_end:
                break
        print(json.dumps({"messages": n, "seconds": seconds}), flush=True)
asyncio.run(main())
"""


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


async def publisher(bus: Any, stop: asyncio.Event) -> None:
    from groundstation.core import messages as m

    k = 0
    while not stop.is_set():
        now = time.time()
        bus.publish("vsl/state", m.VslState(now, 1.0, 0.5 + 0.001 * (k % 100), 0, 0, 20.0, True, None, None))
        if k % 2 == 0:
            bus.publish("vehicle/pose", m.VehiclePose(now, (0.1, 0.2, 2.0), "mocap"))
            bus.publish("vehicle/attitude", m.Attitude(now, 0.01, 0.02, 0.3, 0.0, 0.0, 0.0))
        k += 1
        await asyncio.sleep(0.005)


async def lag_window(seconds: float) -> list[float]:
    lags = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        await asyncio.sleep(0.005)
        lags.append(time.monotonic() - t0 - 0.005)
    return lags


async def window(kind: str, url: str, cafile: str, seconds: float) -> tuple[list[float], float]:
    if kind == "none":
        return await lag_window(seconds), 0.0
    proc = await asyncio.create_subprocess_exec(sys.executable, "-c", CLIENT, url, cafile, str(seconds),
                                                stdout=subprocess.PIPE)
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), 20)
    assert line.strip() == b"ready", line
    lags = await lag_window(seconds)
    out = json.loads(await asyncio.wait_for(proc.stdout.readline(), 20))
    await proc.wait()
    return lags, out["messages"] / out["seconds"]


async def main(rounds: int, seconds: float) -> None:
    from groundstation.core.bus import Bus
    from groundstation.recording import foxglove_guard, foxglove_live

    certs: list[bytes] = []

    def keep_cert() -> Any:
        cert, key, ctx = foxglove_guard.internal_tls()
        certs.append(cert)
        return cert, key, ctx

    foxglove_live.internal_tls = keep_cert  # type: ignore[assignment]  # the bench's direct client trusts it
    bus = Bus()
    stop = asyncio.Event()
    pub = asyncio.create_task(publisher(bus, stop))
    await asyncio.sleep(0.1)
    live = foxglove_live.FoxgloveLive(bus, foxglove_live.FoxgloveSettings(live="127.0.0.1:0"))
    live.start()
    with tempfile.NamedTemporaryFile("wb", suffix=".pem", delete=False) as f:
        f.write(certs[0])
    assert live.server is not None and live.guard is not None
    urls = {"none": "", "direct": f"wss://127.0.0.1:{live.server.port}", "guard": f"ws://127.0.0.1:{live.guard.port}"}
    lags: dict[str, list[float]] = {k: [] for k in urls}
    rates: dict[str, list[float]] = {k: [] for k in urls}
    try:
        for _ in range(rounds):
            for kind in ("none", "direct", "guard"):
                w, r = await window(kind, urls[kind], f.name, seconds)
                lags[kind] += w
                rates[kind].append(r)
    finally:
        stop.set()
        await pub
        live.stop()
        os.unlink(f.name)
    print(f"{rounds} windows of {seconds:g} s each, interleaved; bus: 400 messages/s")
    print(f"{'client':8} {'loop lag p50 (ms)':>18} {'p99 (ms)':>9} {'messages/s read':>16}")
    for kind in urls:
        print(f"{kind:8} {1e3 * statistics.median(lags[kind]):18.3f} {1e3 * pct(lags[kind], 0.99):9.3f} "
              f"{statistics.median(rates[kind]):16.0f}")
    d50, g50 = statistics.median(lags["direct"]), statistics.median(lags["guard"])
    d99, g99 = pct(lags["direct"], 0.99), pct(lags["guard"], 0.99)
    print(f"guard / direct: loop lag p50 x{g50 / d50:.2f}, p99 x{g99 / d99:.2f}; "
          f"messages read x{statistics.median(rates['guard']) / statistics.median(rates['direct']):.2f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    asyncio.run(main(3 if a.quick else 8, 2.0 if a.quick else 4.0))
