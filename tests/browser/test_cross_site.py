"""A page of another origin attacks the ground station from Debian Chromium (docs/security.md,
"Web surfaces"): an attacker's page, served from another loopback port, tries a `<form>` POST,
`fetch` no-cors, `fetch` with JSON, reading `/api/state` and a WebSocket to `/ws`, against a
real `groundstation run` flying `groundstation sim` (landed, disarmed). Nothing changes and the
page reads nothing. Positive control: the dashboard itself, from its own origin, arms and
records (its hold-to-confirm Arm button and its Record button)."""

from __future__ import annotations

import asyncio
import http.server
import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.procs import GsProcess, Ports, Process, sim_args
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.browser]

ATTACK_JS = """
async (station) => {
  const out = {};
  const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
  // 1. a <form> POST (text/plain and urlencoded), into a hidden iframe
  for (const [i, enc] of ["text/plain", "application/x-www-form-urlencoded"].entries()) {
    const frame = document.createElement("iframe"); frame.name = "sink" + i; document.body.appendChild(frame);
    const f = document.createElement("form");
    f.method = "POST"; f.action = station + "/api/vehicle/arm"; f.enctype = enc; f.target = frame.name;
    const inp = document.createElement("input"); inp.name = '{"confirm":true,"x'; inp.value = '":1}';
    f.appendChild(inp); document.body.appendChild(f); f.submit();
  }
  // 2. fetch no-cors: no body, and a text/plain "JSON" body (both need no preflight)
  out.nocors = [];
  for (const path of ["/api/vehicle/arm", "/api/teleop/enable", "/api/vehicle/land", "/api/record/start",
                      "/api/vehicle/mode"]) {
    for (const body of [undefined, '{"mode":"GUIDED"}']) {
      try {
        const r = await fetch(station + path, { method: "POST", mode: "no-cors", body,
                                                headers: body ? { "Content-Type": "text/plain" } : {} });
        out.nocors.push(r.type);  // "opaque": the page never sees the answer
      } catch (e) { out.nocors.push("error"); }
    }
  }
  // 3. fetch with JSON (a CORS request: preflighted)
  try {
    const r = await fetch(station + "/api/vehicle/arm", { method: "POST", body: "{}",
                                                          headers: { "Content-Type": "application/json" } });
    out.json = "status " + r.status;
  } catch (e) { out.json = "blocked"; }
  // 4. read the telemetry
  try {
    const r = await fetch(station + "/api/state");
    out.state = "read " + (await r.text()).slice(0, 40);
  } catch (e) { out.state = "blocked"; }
  // 5. a WebSocket to /ws
  out.ws = await new Promise((resolve) => {
    let ws;
    try { ws = new WebSocket(station.replace("http", "ws") + "/ws"); } catch (e) { resolve("throw"); return; }
    const timer = setTimeout(() => resolve("timeout"), 8000);
    ws.onmessage = (ev) => { clearTimeout(timer); resolve("message " + String(ev.data).slice(0, 30)); };
    ws.onerror = () => { clearTimeout(timer); resolve("error"); };
    ws.onclose = (ev) => { clearTimeout(timer); resolve("closed " + ev.code); };
  });
  await sleep(1000);  // the form posts land
  return out;
}
"""


class _Attacker(http.server.BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
        body = b"<!doctype html><title>attacker</title><p>nothing to see</p>"
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: Any) -> None:
        pass


@pytest.fixture
def attacker() -> Iterator[str]:
    srv = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Attacker)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{srv.server_address[1]}"
    finally:
        srv.shutdown()
        srv.server_close()


@pytest.fixture
def aircraft(tmp_path: Path) -> Iterator[GsProcess]:
    (tmp_path / "cwd").mkdir()
    p = Ports()
    gs = GsProcess(p, tmp_path, vehicle="xss", cwd=tmp_path / "cwd").start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", "xss", ["--leader", "none", "--start", "ground"]),
                  tmp_path / "sim.log").start()
    try:
        wait_for(lambda: (s := gs.state())["vehicle"]["connected"] and s["vehicle"]["mode"]
                 and s["vsl"]["sigma_target"] is not None, 120, "the simulated aircraft and VSL")
        yield gs
    finally:
        sim.stop()
        gs.stop()


def observed(gs: GsProcess) -> dict[str, Any]:
    s = gs.state()
    return {"armed": s["vehicle"]["armed"], "mode": s["vehicle"]["mode"], "teleop": s["teleop"]["state"],
            "recording": s["record"]["recording"], "files": list(s["record"].get("files") or []),
            "vsl_target": s["vsl"]["sigma_target"]}


async def test_an_attacker_page_changes_nothing_and_reads_nothing_the_dashboard_still_works(
        browser: Any, aircraft: GsProcess, attacker: str) -> None:
    gs = aircraft
    station = gs.base
    before = observed(gs)
    assert before["armed"] is False and before["recording"] is False
    page = await browser.new_page()
    await page.goto(attacker + "/")
    out = await page.evaluate(ATTACK_JS, station)
    await asyncio.sleep(0.5)  # anything that got through would have reached the aircraft
    assert observed(gs) == before, out
    assert out["json"] == "blocked" and out["state"] == "blocked", out  # nothing read, nothing sent
    assert not out["ws"].startswith("message"), out  # the socket never carried telemetry
    assert set(out["nocors"]) <= {"opaque", "error"}, out
    # the station saw the attacks and refused them (its log stays quiet: a refusal is no error)
    assert gs.alive()

    # positive control: the dashboard, from its own origin, arms and records
    dash = await browser.new_page()
    await dash.goto(station + "/")
    await dash.wait_for_function("document.getElementById('conn').textContent.toLowerCase().includes('live')"
                                 " || document.getElementById('conn').className.includes('ok')", timeout=30000)
    await dash.click("#btn-rec-start")
    await dash.wait_for_function("document.getElementById('rec-state').textContent.startsWith('REC')", timeout=10000)
    assert gs.state()["record"]["recording"] is True
    await dash.select_option("#mode-select", "GUIDED")  # a command with a JSON body
    await dash.click("#btn-mode")
    await dash.wait_for_function("document.getElementById('mode').textContent.includes('GUIDED')", timeout=15000)
    arm = dash.locator("#btn-arm")
    await arm.scroll_into_view_if_needed()
    box = await arm.bounding_box()
    assert box is not None
    await dash.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    await dash.mouse.down()
    await dash.wait_for_timeout(1500)  # the 1 s hold-to-confirm
    await dash.mouse.up()
    try:
        wait_for(lambda: gs.state()["vehicle"]["armed"], 30, "armed by the dashboard")
    except AssertionError:
        raise AssertionError(f"not armed; the page said {await dash.text_content('#toast')!r}") from None
    code, res = gs.post("/api/record/stop")
    assert code == 200, res
    print("attacker page saw:", json.dumps(out))


TOKEN = "cross-site-token-0123456789"


async def test_behind_a_token_the_3d_view_comes_through_the_api_port(browser: Any) -> None:
    """The dashboard embeds viser through `/viser/` (the token checked there); the viser page's
    own WebSocket gets through to viser with the proxy's cookie."""
    from groundstation.app import GroundStation
    from groundstation.core.config import Config
    from tests.support.waiting import wait_for_async

    cfg = Config(http="127.0.0.1:0", viser="127.0.0.1:0")
    cfg.token = TOKEN
    gs = GroundStation(cfg, services=["groundstation.dashboard", "groundstation.view3d"])
    await gs.start()
    try:
        view = gs.services["view3d"]
        page = await browser.new_page()
        await page.goto(gs.urls["dashboard"])
        await page.wait_for_selector("#token-dialog:not(.hidden)", timeout=15000)
        assert len(view.server._websock_server._live_connections) == 0  # nothing before the token
        await page.fill("#token-input", TOKEN)
        await page.click("#token-ok")
        await page.wait_for_function("document.getElementById('viser').src.includes('/viser/')", timeout=15000)
        src = await page.get_attribute("#viser", "src")
        assert src is not None and src.startswith(gs.urls["dashboard"] + "viser/")
        await wait_for_async(lambda: len(view.server._websock_server._live_connections) >= 1, 60,
                             "the 3D view's socket through the proxy")
    finally:
        await gs.stop()
