"""What the web guard (`groundstation.api.security.WebGuard`) costs a request, against the same
API without it, measured in the same run, interleaved.

Both apps are the ground station's real FastAPI app (`create_app`, dashboard and recorder
routes); the baseline is the same app with the guard taken out of its middleware. Requests go
through httpx's ASGI transport in this process (no sockets: the guard's share of the stack is
not hidden in loopback noise), alternating guarded / bare, as the dashboard sends them:

- `GET /api/health` (a read);
- `POST /api/alarms/ack {"id": "*"}` with `Origin` and `Content-Type: application/json` (a
  command: every check of the guard runs).

    python bench/bench_web_guard.py --quick     # 300 requests of each
    python bench/bench_web_guard.py             # 3000
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import time
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import httpx  # noqa: E402

from groundstation.api.security import WebGuard  # noqa: E402
from groundstation.api.server import create_app  # noqa: E402
from groundstation.app import GroundStation  # noqa: E402
from groundstation.core.config import Config  # noqa: E402


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


async def main(n: int) -> None:
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0"),
                       services=["groundstation.dashboard", "groundstation.recording"])
    await gs.start()
    try:
        port = gs.http_port
        guarded = create_app(gs)
        bare = create_app(gs)
        bare.user_middleware = [m for m in bare.user_middleware if m.cls is not WebGuard]
        assert any(m.cls is WebGuard for m in guarded.user_middleware)
        host = f"127.0.0.1:{port}"
        hdrs = {"Host": host, "Origin": f"http://{host}", "Content-Type": "application/json"}
        clients = {name: httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=f"http://{host}")
                   for name, app in (("guarded", guarded), ("bare", bare))}
        calls: dict[str, Any] = {
            "GET /api/health": lambda c: c.get("/api/health", headers={"Host": host}),
            "POST /api/alarms/ack": lambda c: c.post("/api/alarms/ack", json={"id": "*"}, headers=hdrs),
        }
        results: dict[tuple[str, str], list[float]] = {}
        for call_name, call in calls.items():
            for c in clients.values():  # warm up
                for _ in range(20):
                    r = await call(c)
                    assert r.status_code == 200, (call_name, r.status_code, r.text)
            for _ in range(n):
                for name, c in clients.items():
                    t0 = time.perf_counter()
                    await call(c)
                    results.setdefault((call_name, name), []).append((time.perf_counter() - t0) * 1e6)
        for c in clients.values():
            await c.aclose()
    finally:
        await gs.stop()
    print(f"{'request':24} {'app':8} {'p50 us':>8} {'p99 us':>8} {'p50 ratio':>10} {'p99 ratio':>10}")
    for call_name in calls:
        base = results[(call_name, "bare")]
        for name in ("bare", "guarded"):
            xs = results[(call_name, name)]
            print(f"{call_name:24} {name:8} {statistics.median(xs):8.0f} {pct(xs, 0.99):8.0f} "
                  f"{statistics.median(xs) / statistics.median(base):10.2f} {pct(xs, 0.99) / pct(base, 0.99):10.2f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="300 requests of each (default 3000)")
    a = ap.parse_args()
    asyncio.run(main(300 if a.quick else 3000))
