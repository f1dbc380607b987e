"""The 3D view can be seen (issue 15): a ground that is not white, the link's colours the same as
the dashboard plots' bands, and viser's software-WebGL notice kept out of the embedded view."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from groundstation.dashboard.routes import WEB_DIR
from groundstation.view3d import service as v


def _css_colour(name: str) -> tuple[int, int, int]:
    css = (WEB_DIR / "style.css").read_text()
    m = re.search(rf"--{name}:\s*#([0-9a-fA-F]{{6}})", css)
    assert m, name
    h = m.group(1)
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def test_link_colours_are_the_plots_bands_and_the_ground_is_not_white() -> None:
    assert tuple(int(x) for x in v.BLUE) == _css_colour("flex")
    assert tuple(int(x) for x in v.RED) == _css_colour("rigid")
    luminance = 0.2126 * v.GROUND[0] + 0.7152 * v.GROUND[1] + 0.0722 * v.GROUND[2]
    assert 40 < luminance < 160  # neither white nor black: the dark sky and the white arms stand out
    assert sum(v.ARMS) > 600 and sum(v.UAV_BODY) > 500


def test_the_software_webgl_notice_is_hidden_by_a_style_rule_only() -> None:
    html = v.HIDE_SOFTWARE_WEBGL_NOTICE
    assert html.startswith("<style>") and html.endswith("</style>")
    assert "orange" in html and "<script" not in html  # viser's red notices (no WebGL) stay visible


# ------------------------------------------------------------------ in Debian chromium (issue 28)

# software WebGL, as on a machine without a GPU (the dashboard's operators' laptops have one)
_CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


def _luminance(png: bytes) -> Any:
    import io

    import numpy as np
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/usr/bin/chromium"), reason="needs /usr/bin/chromium")
async def test_the_view_is_lit_from_its_first_frame_and_its_status_is_in_the_dashboard(tmp_path: Path) -> None:
    """The first frame after the viewer connects already shows the lit scene: the lights do not
    wait for an environment map (the default one kept the whole scene hidden for seconds while it
    decoded; the CPU is throttled 4x here, as on a loaded machine). The dashboard shows the view's
    status line under the view, and no panel of viser's covers the scene."""
    pw = pytest.importorskip("playwright.async_api")
    gs = GroundStation(Config(http="127.0.0.1:0", viser="127.0.0.1:0"),
                       services=["groundstation.dashboard", "groundstation.view3d"])
    await gs.start()
    try:
        async with pw.async_playwright() as p:
            browser = await p.chromium.launch(executable_path="/usr/bin/chromium", args=_CHROMIUM_ARGS)
            try:
                page = await browser.new_page(viewport={"width": 640, "height": 400})
                cdp = await page.context.new_cdp_session(page)
                await cdp.send("Emulation.setCPUThrottlingRate", {"rate": 4})
                await page.goto(gs.urls["viser"])
                await page.locator("canvas").first.wait_for(state="attached", timeout=60000)
                await page.get_by_text("Connected").first.wait_for(state="attached", timeout=60000)
                first = await page.screenshot()
                (tmp_path / "first.png").write_bytes(first)
                lum = _luminance(first)
                ground = lum[int(lum.shape[0] * 0.75):, :]  # the lower quarter: the ground plane
                # viser's floating panel is not over the scene (its status is in the dashboard)
                panel = await page.evaluate(
                    "() => { const e = document.querySelector('[data-floating-window]');"
                    " if (!e) return null; const r = e.getBoundingClientRect();"
                    " return getComputedStyle(e).display === 'none' || r.width * r.height === 0 ? 0 : r.width * r.height; }")
                dash = await browser.new_page(viewport={"width": 1366, "height": 768})
                await dash.goto(f"http://127.0.0.1:{gs.http_port}/")
                await dash.wait_for_function(
                    "document.getElementById('viser-status').textContent.includes('σ')", timeout=30000)
                status = await dash.text_content("#viser-status")
                await dash.locator("#viser-status").scroll_into_view_if_needed()
                await dash.screenshot(path=str(tmp_path / "dashboard.png"))
            finally:
                await browser.close()
    finally:
        await gs.stop()
    # the lit ground plane (88, 100, 90) under the lights, not the dark background (20, 20, 20)
    assert float(ground.mean()) > 50.0, (float(ground.mean()), float(lum.mean()))
    assert float(lum.std()) > 15.0  # the scene's parts, not a uniform canvas
    assert panel in (None, 0), panel
    assert "no autopilot" in (status or "")
