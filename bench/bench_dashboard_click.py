"""Click to display: the dashboard's RIGID/FLEXIBLE click until its transition bar moves.

Runs `groundstation demo` on free ports (a child process, stopped by its handle), then
alternates RIGID and FLEXIBLE:

1. baseline, the API alone: `POST /api/vsl/stiffness` until `/api/state` shows the transition
   under way (`vsl.progress.progress` > 0.5 %, the same command id). This is the simulated VSL
   node's own start-up plus MQTT, without any browser.
2. the page (headless Chromium, software WebGL): a click on the button until the bar is wider
   than 0.5 % and shows an ETA, timed inside the page (no Playwright round trip in it), with
   the viser 3D view embedded, then with the iframe emptied.

    python bench/bench_dashboard_click.py            # 2 transitions each, ~60 s
    python bench/bench_dashboard_click.py --long     # 8 each

The machine is shared (2 cores, other engineers' tests and demos): absolute numbers are noisy,
and the demo's simulator itself stalls under load; look at the ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import sys
import time
from typing import Any

import httpx

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]

PAGE_JS = """(btn) => new Promise((res) => {
    const bar = document.getElementById('vsl-progress-bar'), txt = document.getElementById('vsl-progress-text');
    const t0 = performance.now();
    const iv = setInterval(() => { const w = parseFloat(bar.style.width);
      if (w > 0.5 && w < 99 && txt.textContent.includes('ETA')) { clearInterval(iv); res(performance.now() - t0); } }, 2);
    setTimeout(() => { clearInterval(iv); res(-1); }, 10000);
    document.getElementById(btn).click(); })"""


def free_ports(kinds: list[int]) -> list[int]:
    socks = []
    for kind in kinds:
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100 * len(s)))]


def line(name: str, xs: list[float], base: list[float] | None = None) -> None:
    ok = [x for x in xs if x >= 0]
    if not ok:
        print(f"{name:34s} no sample")
        return
    ok_base = [x for x in base or [] if x >= 0]
    ratio = f"  x{statistics.median(ok) / statistics.median(ok_base):.2f} of baseline" if ok_base else ""
    print(f"{name:34s} median {statistics.median(ok):6.0f} ms  p90 {pct(ok, 90):6.0f}  max {max(ok):6.0f}"
          f"  (n={len(ok)}, {len(xs) - len(ok)} timed out){ratio}")


async def settled(c: httpx.AsyncClient, base: str, timeout_s: float = 30.0) -> str:
    """Wait until the link is still and its node online; the mode that will move it."""
    end = time.monotonic() + timeout_s
    v: dict[str, Any] = {}
    while time.monotonic() < end:
        v = (await c.get(base + "/api/state")).json()["vsl"]
        pr = v.get("progress") or {}
        if v.get("sigma") is not None and not v.get("moving") and pr.get("node_online"):
            break
        await asyncio.sleep(0.2)
    return "flexible" if (v.get("sigma") or 0.0) >= 0.5 else "rigid"


async def api_runs(c: httpx.AsyncClient, base: str, n: int) -> list[float]:
    out = []
    for _ in range(n):
        mode = await settled(c, base)
        t0 = time.monotonic()
        r = await c.post(base + "/api/vsl/stiffness", json={"mode": mode})
        cid = r.json().get("id")
        got = -1.0
        while time.monotonic() - t0 < 10:
            pr = (await c.get(base + "/api/state")).json()["vsl"].get("progress") or {}
            if pr.get("last_cmd_id") == cid and 0.005 < (pr.get("progress") or 0) < 0.99:
                got = (time.monotonic() - t0) * 1000
                break
            await asyncio.sleep(0.005)
        out.append(got)
    return out


async def page_runs(page: object, c: httpx.AsyncClient, base: str, n: int) -> list[float]:
    out = []
    for _ in range(n):
        btn = f"btn-{await settled(c, base)}"
        out.append(float(await page.evaluate(PAGE_JS, btn)))  # type: ignore[attr-defined]
    return out


async def main(n: int) -> None:
    from playwright.async_api import async_playwright

    tcp, udp = socket.SOCK_STREAM, socket.SOCK_DGRAM
    p = free_ports([tcp, tcp, udp, udp, udp, udp, udp, tcp])
    args = [sys.executable, "-m", "groundstation", "demo", "--http", f"127.0.0.1:{p[0]}",
            "--viser", f"127.0.0.1:{p[1]}", "--mavlink", f"udpin:127.0.0.1:{p[2]}",
            "--leader", f"127.0.0.1:{p[3]}", "--licas", f"127.0.0.1:{p[4]}",
            "--licas-feedback", f"127.0.0.1:{p[5]}", "--licas-keepalive", f"127.0.0.1:{p[6]}",
            "--mqtt", f"embedded://127.0.0.1:{p[7]}"]
    demo = await asyncio.create_subprocess_exec(*args, stdout=asyncio.subprocess.DEVNULL,
                                                stderr=asyncio.subprocess.DEVNULL)
    base = f"http://127.0.0.1:{p[0]}"
    try:
        async with httpx.AsyncClient(timeout=10) as c:
            for _ in range(100):
                try:
                    if (await c.get(base + "/api/health")).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                await asyncio.sleep(0.2)
            await c.post(base + "/api/scheduler", json={"enabled": False})
            api = await api_runs(c, base, n)
            async with async_playwright() as pw:
                b = await pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
                page = await b.new_page(viewport={"width": 1920, "height": 1080})
                await page.goto(base + "/")
                await page.wait_for_function("GS.metrics.frames > 5", timeout=20000)
                await asyncio.sleep(5)  # viser's WebGL start-up
                with3d = await page_runs(page, c, base, n)
                await page.evaluate("document.getElementById('viser').src = 'about:blank'")
                await asyncio.sleep(1)
                no3d = await page_runs(page, c, base, n)
                await b.close()
    finally:
        if demo.returncode is None:
            demo.terminate()  # our own child, by its handle
            try:
                await asyncio.wait_for(demo.wait(), 15)
            except TimeoutError:
                demo.kill()
                await demo.wait()
    print(f"click to transition bar moving, {n} transitions each (load average {os.getloadavg()[0]:.1f})")
    line("baseline: API POST -> /api/state", api)
    line("page click -> bar, 3D view embedded", with3d, api)
    line("page click -> bar, no 3D iframe", no3d, api)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="8 transitions each instead of 2")
    ns = ap.parse_args()
    asyncio.run(main(8 if ns.long else 2))
