"""Load generators for tests/e2e/test_floods.py, run as their own processes (so the test's own
interpreter lock does not throttle them). Each prints one JSON line with what it saw.

  python -m tests.e2e.load_clients http BASE_URL SECONDS RATE
  python -m tests.e2e.load_clients ws WS_URL SECONDS N_FAST N_STALLED
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import socket
import sys
import time
from typing import Any

import httpx
import websockets


async def http_load(base: str, seconds: float, rate: float) -> dict[str, Any]:
    codes: dict[int, int] = {}
    errors: list[str] = []
    retried: list[str] = []
    paths = ["/api/state", "/api/health", "/api/vsl", "/api/record"]
    async with httpx.AsyncClient(base_url=base, timeout=10, limits=httpx.Limits(max_connections=64)) as client:
        async def one(path: str) -> None:
            for attempt in (1, 2):
                try:
                    r = await client.get(path)
                except (httpx.ReadError, httpx.RemoteProtocolError) as exc:
                    # a pooled keep-alive connection the server closed as we reused it: the
                    # request never reached it; once more on a fresh connection
                    if attempt == 1:
                        retried.append(type(exc).__name__)
                        continue
                    errors.append(type(exc).__name__)
                except httpx.HTTPError as exc:
                    errors.append(type(exc).__name__)
                else:
                    codes[r.status_code] = codes.get(r.status_code, 0) + 1
                return

        t0 = time.monotonic()
        tasks: set[asyncio.Task[None]] = set()
        n = 0
        while time.monotonic() - t0 < seconds:  # paced at `rate`, 64 in flight at most
            while n < rate * (time.monotonic() - t0) and len(tasks) < 64:
                task = asyncio.create_task(one(paths[n % len(paths)]))
                tasks.add(task)
                task.add_done_callback(tasks.discard)
                n += 1
            await asyncio.sleep(0.001)
        await asyncio.gather(*tasks)
        elapsed = time.monotonic() - t0
    return {"codes": {str(k): v for k, v in codes.items()}, "errors": errors, "retried": len(retried), "requests": n,
            "rate": n / elapsed}


async def stalled_client(url: str) -> asyncio.StreamWriter:
    """A WebSocket client that completes the handshake and then never reads a byte."""
    hostport = url.split("://", 1)[1].split("/", 1)[0]
    host, _, port = hostport.rpartition(":")
    reader, writer = await asyncio.open_connection(host, int(port), limit=1024)
    writer.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    key = base64.b64encode(os.urandom(16)).decode()
    writer.write((f"GET /ws HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                  f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    status = await asyncio.wait_for(reader.readline(), 10.0)
    assert b"101" in status, status
    return writer


async def ws_load(url: str, seconds: float, n_fast: int, n_stalled: int) -> dict[str, Any]:
    stalled = [await stalled_client(url) for _ in range(n_stalled)]
    counts = [0] * n_fast
    end = time.monotonic() + seconds

    async def reader(i: int) -> None:
        async with websockets.connect(url) as ws:
            while time.monotonic() < end:
                msg = await asyncio.wait_for(ws.recv(), 10)
                if '"frame"' in str(msg)[:40]:
                    counts[i] += 1

    res = await asyncio.gather(*(reader(i) for i in range(n_fast)), return_exceptions=True)
    for w in stalled:
        w.close()
    return {"frames": counts, "errors": [repr(r) for r in res if isinstance(r, BaseException)]}


def main(argv: list[str]) -> int:
    if argv[0] == "http":
        out = asyncio.run(http_load(argv[1], float(argv[2]), float(argv[3])))
    else:
        out = asyncio.run(ws_load(argv[1], float(argv[2]), int(argv[3]), int(argv[4])))
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
