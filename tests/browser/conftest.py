"""The headless Debian Chromium every browser test drives (Playwright, software WebGL).

One Chromium per test process (per pytest-xdist worker), started once and shared: each test
connects Playwright to it over the DevTools protocol and gets fresh browser contexts (each
`browser.new_page()` opens its own context: no cookies, storage or cache shared between tests);
the contexts a test opened are closed after it, and the browser itself stays up. Starting a
Chromium per test cost about a second and a half each on the 2-core machine.

Without /usr/bin/chromium or Playwright the browser tests skip with the reason.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class SharedChromium:
    """A Chromium with its DevTools endpoint on a free port (it picks it: port 0), its profile
    in a temporary directory, its output in a file; restarted if it died."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="gs-chromium-"))
        self.proc: subprocess.Popen[bytes] | None = None
        self._ws = ""

    def start(self, timeout_s: float = 60.0) -> None:
        profile = self.dir / "profile"
        shutil.rmtree(profile, ignore_errors=True)
        port_file = profile / "DevToolsActivePort"
        with open(self.dir / "chromium.log", "ab") as log:
            self.proc = subprocess.Popen(
                [CHROMIUM, *CHROMIUM_ARGS, "--remote-debugging-address=127.0.0.1",
                 "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + timeout_s
        while True:
            lines = port_file.read_text().split() if port_file.is_file() else []
            if len(lines) >= 2:
                self._ws = f"ws://127.0.0.1:{lines[0]}{lines[1]}"
                return
            if self.proc.poll() is not None or time.monotonic() > deadline:
                log_text = (self.dir / "chromium.log").read_text(errors="replace")[-2000:]
                self.stop()
                raise RuntimeError(f"chromium did not start its DevTools endpoint:\n{log_text}")
            time.sleep(0.05)

    def endpoint(self) -> str:
        if self.proc is None or self.proc.poll() is not None:
            self.start()
        return self._ws

    def stop(self) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            p.terminate()  # our own child, by its pid
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        self.proc = None

    def cleanup(self) -> None:
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture(scope="session")
def shared_chromium() -> Iterator[SharedChromium]:
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"needs {CHROMIUM} (apt-get install chromium)")
    pytest.importorskip("playwright.async_api")
    c = SharedChromium()
    try:
        yield c
    finally:
        c.cleanup()


@pytest.fixture
async def browser(shared_chromium: SharedChromium) -> AsyncIterator[Any]:
    """A Playwright `Browser` on the shared Chromium; what the test opens is closed after it."""
    playwright_api = pytest.importorskip("playwright.async_api")
    async with playwright_api.async_playwright() as p:
        if os.environ.get("GS_TEST_CHROMIUM_PER_TEST"):  # to rule the sharing out when debugging
            b = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            yield b
            await b.close()
            return
        b = await p.chromium.connect_over_cdp(shared_chromium.endpoint())
        before = list(b.contexts)
        try:
            yield b
        finally:
            for ctx in list(b.contexts):
                if ctx not in before:
                    try:
                        await ctx.close()
                    except Exception:  # noqa: BLE001 - a context the test closed already
                        pass
            await b.close()  # a CDP connection: disconnects, the browser stays up
