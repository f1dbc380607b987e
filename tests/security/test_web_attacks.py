"""The web surfaces attacked as an attacker would, against a real `groundstation run` flying a
real `groundstation sim` (docs/security.md, "Web surfaces"). Every attack is paired with its
positive control (the same request from the dashboard's own origin, or with the token,
succeeds) and checks that nothing changed: armed, mode, teleop state, recording, VSL target.

The attacker's requests are written byte for byte with `http.client` (what a `<form>`, a
`fetch(..., {mode: "no-cors"})` or a DNS-rebinding page makes a browser send), so no client
library adds or fixes a header.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import psutil
import pytest
import websockets

from tests.support.procs import GsProcess, Ports, Process, env, sim_args
from tests.support.waiting import wait_for

pytestmark = pytest.mark.slow

ATTACKER = "http://attacker.example:8000"
TOKEN = "web-attack-token-0123456789abcdef"


# ------------------------------------------------------------------ raw requests


def raw(port: int, method: str, path: str, headers: dict[str, str] | None = None,
        body: bytes | None = None, source: str | None = None) -> tuple[int, dict[str, str], Any]:
    """One request with exactly these headers (plus `Host` unless given)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30,
                                      source_address=(source, 0) if source else None)
    try:
        hdrs = dict(headers or {})
        conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
        if not any(k.lower() == "host" for k in hdrs):
            hdrs["Host"] = f"127.0.0.1:{port}"
        if body is not None and not any(k.lower() == "content-length" for k in hdrs):
            hdrs["Content-Length"] = str(len(body))
        for k, v in hdrs.items():
            conn.putheader(k, v)
        conn.endheaders(body)
        r = conn.getresponse()
        data = r.read()
        try:
            parsed: Any = json.loads(data) if data else None
        except ValueError:
            parsed = data.decode(errors="replace")
        return r.status, {k.lower(): v for k, v in r.getheaders()}, parsed
    finally:
        conn.close()


def own(port: int) -> dict[str, str]:
    """What the dashboard's own page sends with a command (web/app.js `post`)."""
    return {"Origin": f"http://127.0.0.1:{port}", "Content-Type": "application/json",
            "Accept": "application/json"}


def observed(s: dict[str, Any]) -> dict[str, Any]:
    """What an accepted command would change."""
    return {"armed": s["vehicle"]["armed"], "mode": s["vehicle"]["mode"],
            "teleop": s["teleop"]["state"], "recording": s["record"]["recording"],
            "record_files": list(s["record"].get("files") or []),
            "vsl_target": s["vsl"]["sigma_target"]}


def state(port: int, token: str | None = None) -> dict[str, Any]:
    hdrs = {"Authorization": f"Bearer {token}"} if token else {}
    code, _, s = raw(port, "GET", "/api/state", hdrs)
    assert code == 200, (code, s)
    return s  # type: ignore[no-any-return]


def is_problem(code: int, headers: dict[str, str], body: Any, status: int) -> bool:
    return (code == status and headers.get("content-type", "").startswith("application/problem+json")
            and isinstance(body, dict) and body.get("status") == status and "title" in body)


# ------------------------------------------------------------------ the station


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    """`groundstation run` (defaults: loopback, no token) with `groundstation sim` as the aircraft,
    landed and disarmed (so an arm that got through would show)."""
    tmp = tmp_path_factory.mktemp("webattack")
    (tmp / "cwd").mkdir()
    p = Ports()
    v = "atk"
    gs = GsProcess(p, tmp, vehicle=v, cwd=tmp / "cwd",
                   config='[web]\nmax_clients_per_origin = 3\nws_max_message_bytes = 4096\n').start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none", "--start", "ground"]),
                  tmp / "sim.log").start()
    try:
        wait_for(lambda: (s := gs.state())["vehicle"]["connected"] and s["vehicle"]["mode"]
                 and s["vsl"]["sigma"] is not None, 120, "the simulated aircraft and VSL")
        yield gs
    finally:
        sim.stop()
        gs.stop()


# ------------------------------------------------------------------ cross-site commands

# what a cross-site page can send without a CORS preflight: a <form> (urlencoded, multipart,
# text/plain) or fetch no-cors (text/plain, or no body at all), each with the page's Origin
SIMPLE_REQUESTS = [
    ({"Origin": ATTACKER, "Content-Type": "text/plain"}, b""),
    ({"Origin": ATTACKER, "Content-Type": "text/plain;charset=UTF-8"}, b'{"confirm": true}'),
    ({"Origin": ATTACKER, "Content-Type": "application/x-www-form-urlencoded"}, b"a=1"),
    ({"Origin": ATTACKER, "Content-Type": "multipart/form-data; boundary=x"}, b"--x--\r\n"),
    ({"Origin": ATTACKER}, None),
    ({"Origin": "null", "Content-Type": "text/plain"}, b""),  # a sandboxed iframe, a file:// page
    # JSON with the attacker's Origin (a preflighted fetch, or a page that got same-site)
    ({"Origin": ATTACKER, "Content-Type": "application/json"}, b"{}"),
    # no Origin but a form's type (an old browser, a proxy that strips Origin): 415
    ({"Content-Type": "text/plain"}, b""),
    ({"Content-Type": "application/x-www-form-urlencoded"}, b"mode=LAND"),
]
COMMANDS = ["/api/vehicle/arm", "/api/teleop/enable", "/api/vehicle/land", "/api/record/start",
            "/api/vehicle/mode", "/api/vsl/stiffness"]


def test_cross_site_simple_requests_are_refused_and_change_nothing(station: GsProcess) -> None:
    port = station.p.http
    before = observed(state(port))
    for path in COMMANDS:
        for headers, body in SIMPLE_REQUESTS:
            code, hdrs, res = raw(port, "POST", path, headers, body)
            want = 403 if "Origin" in headers else 415
            assert is_problem(code, hdrs, res, want), (path, headers, code, res)
    time.sleep(0.5)  # anything that got through would have reached the aircraft by now
    assert observed(state(port)) == before
    # and the page cannot read the answer's data either (no CORS header on a refusal)
    code, hdrs, _ = raw(port, "POST", "/api/vehicle/arm", {"Origin": ATTACKER})
    assert "access-control-allow-origin" not in hdrs


def test_positive_control_the_dashboards_own_requests_arm_land_and_record(station: GsProcess) -> None:
    port = station.p.http
    assert not state(port)["vehicle"]["armed"]
    # arm: GUIDED, then arm, exactly as the page sends it (JSON, its own Origin)
    code, _, res = raw(port, "POST", "/api/vehicle/mode", own(port), b'{"mode": "GUIDED"}')
    assert code == 200, res
    code, _, res = raw(port, "POST", "/api/vehicle/arm", own(port))  # no body, as web/app.js sends it
    assert code == 200, res
    wait_for(lambda: state(port)["vehicle"]["armed"], 30, "armed")
    code, _, res = raw(port, "POST", "/api/vehicle/land", own(port), b"{}")
    assert code == 200, res
    wait_for(lambda: state(port)["vehicle"]["mode"] == "LAND", 30, "LAND")
    # a script without Origin (groundstation.client, curl) with JSON: also accepted
    code, _, res = raw(port, "POST", "/api/record/start", {"Content-Type": "application/json"}, b"{}")
    assert code == 200 and res["recording"], res
    code, _, res = raw(port, "POST", "/api/record/stop", own(port))
    assert code == 200, res
    # teleop enable reaches the relay's gates (no leader stream here: their refusal, not ours)
    code, hdrs, res = raw(port, "POST", "/api/teleop/enable", own(port), b"{}")
    assert code not in (403, 415, 421), (code, res)
    code, _, res = raw(port, "POST", "/api/vehicle/disarm", own(port))
    assert code in (200, 409), res  # landed and disarmed, or disarmed by the autopilot already


def test_the_relays_command_port_without_a_token_refuses_other_pages(station: GsProcess) -> None:
    """The relay's own e-stop/enable port (`urls.teleop_commands`, no token as shipped on loopback):
    a form, a no-cors fetch, a JSON fetch from another page and a rebound name's same-origin
    request are refused and move nothing; the dashboard's own origin e-stops (positive control)."""
    port = station.p.http
    s = state(port)
    relay = urlsplit(s["urls"]["teleop_commands"])
    assert relay.hostname == "127.0.0.1" and relay.port and relay.port != port, relay
    rport, path = relay.port, relay.path
    before = observed(s)
    rebound = f"rebind.attacker.example:{rport}"
    attacks = [({"Origin": ATTACKER, "Content-Type": "text/plain"}, b'{"op": "enable"}'),
               ({"Origin": ATTACKER, "Content-Type": "application/x-www-form-urlencoded"}, b"op=estop"),
               ({"Origin": ATTACKER, "Content-Type": "application/json"}, b'{"op": "estop"}'),
               ({"Origin": "null", "Content-Type": "text/plain"}, b'{"op": "enable"}'),
               ({"Origin": f"http://127.0.0.1:{rport}", "Content-Type": "application/json"}, b'{"op": "estop"}'),
               ({"Host": rebound, "Origin": f"http://{rebound}", "Content-Type": "application/json"},
                b'{"op": "enable"}')]
    for headers, body in attacks:
        code, hdrs, res = raw(rport, "POST", path, headers, body)
        assert code == 403, (headers, code, res)
        assert "access-control-allow-origin" not in hdrs
    time.sleep(0.5)
    assert observed(state(port)) == before
    # positive control: the dashboard's page (its origin is the API's port) e-stops the arms
    code, hdrs, res = raw(rport, "POST", path, own(port), b'{"op": "estop"}')
    assert code == 200, (code, res)
    assert hdrs.get("access-control-allow-origin") == f"http://127.0.0.1:{port}"
    wait_for(lambda: state(port)["teleop"]["state"] == "estop", 10, "the e-stop at main")


# ------------------------------------------------------------------ DNS rebinding


def test_foreign_host_is_refused_on_reads_and_commands(station: GsProcess) -> None:
    port = station.p.http
    before = observed(state(port))
    for host in (f"attacker.example:{port}", "attacker.example", f"127.0.0.1.nip.io:{port}",
                 f"localhost.attacker.example:{port}", f"127.0.0.1:{port + 1}"):
        code, hdrs, res = raw(port, "GET", "/api/state", {"Host": host})
        assert is_problem(code, hdrs, res, 421), (host, code, res)
        assert "vehicle" not in res  # no telemetry in the refusal
        # same-origin for the rebinding page: JSON with its own Origin; still 421
        code, hdrs, res = raw(port, "POST", "/api/vehicle/arm",
                              {"Host": host, "Origin": f"http://{host}", "Content-Type": "application/json"},
                              b"{}")
        assert is_problem(code, hdrs, res, 421), (host, code, res)
    code, _, _ = raw(port, "GET", "/", {"Host": f"attacker.example:{port}"})
    assert code == 421  # not even the page shell
    assert observed(state(port)) == before
    # positive control: the names the station serves itself on
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"LOCALHOST:{port}"):
        code, _, res = raw(port, "GET", "/api/state", {"Host": host})
        assert code == 200 and "vehicle" in res, host


# ------------------------------------------------------------------ /ws


async def _ws(port: int, origin: str | None, **kw: Any) -> Any:
    return await websockets.connect(f"ws://127.0.0.1:{port}/ws", origin=origin,  # type: ignore[arg-type]
                                    open_timeout=10, **kw)


def test_foreign_origin_websocket_is_refused_own_origin_gets_frames(station: GsProcess) -> None:
    port = station.p.http

    async def go() -> None:
        for origin in (ATTACKER, "null", f"http://127.0.0.1:{port + 1}", f"https://127.0.0.1:{port}"):
            with pytest.raises(websockets.InvalidStatus) as exc:
                await _ws(port, origin)
            assert exc.value.response.status_code == 403, origin
        # a rebinding page's upgrade (its own name as Host): refused before the handshake
        code, _, _ = raw(port, "GET", "/ws", {"Host": f"attacker.example:{port}", "Upgrade": "websocket",
                                              "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                                              "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="})
        assert code == 421
        # positive control: the page's own origin gets the hello and a frame
        ws = await _ws(port, f"http://127.0.0.1:{port}")
        try:
            hello = json.loads(await asyncio.wait_for(ws.recv(), 10))
            frame = json.loads(await asyncio.wait_for(ws.recv(), 10))
            assert hello["type"] == "hello" and frame["type"] == "frame"
        finally:
            await ws.close()

    asyncio.run(go())


def test_ws_clients_per_origin_and_message_size_are_bounded(station: GsProcess) -> None:
    port = station.p.http
    mine = f"http://127.0.0.1:{port}"

    async def go() -> None:
        held = [await _ws(port, mine) for _ in range(3)]  # [web] max_clients_per_origin = 3
        try:
            for ws in held:
                assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "hello"
            extra = await _ws(port, mine)
            with pytest.raises(websockets.ConnectionClosed) as exc:
                for _ in range(5):
                    await asyncio.wait_for(extra.recv(), 10)
            assert exc.value.rcvd is not None and exc.value.rcvd.code == 1013
            # positive control: another source (a script without Origin) still gets in
            other = await _ws(port, None)
            assert json.loads(await asyncio.wait_for(other.recv(), 10))["type"] == "hello"
            await other.send("x" * 100)  # small messages are ignored, the stream goes on
            assert json.loads(await asyncio.wait_for(other.recv(), 10))["type"] == "frame"
            # a message over [web] ws_max_message_bytes closes that connection with 1009
            await other.send("x" * 10_000)
            with pytest.raises(websockets.ConnectionClosed) as exc:
                for _ in range(100):
                    await asyncio.wait_for(other.recv(), 10)
            assert exc.value.rcvd is not None and exc.value.rcvd.code == 1009
            # ... and only that one: the held clients still get frames
            assert json.loads(await asyncio.wait_for(held[0].recv(), 10))["type"] == "frame"
        finally:
            for ws in held:
                await ws.close()

    asyncio.run(go())


# ------------------------------------------------------------------ body size


def test_huge_bodies_are_refused_before_they_are_read_and_memory_does_not_grow(station: GsProcess) -> None:
    port = station.p.http
    proc = psutil.Process(station.pid)
    before = observed(state(port))
    rss0 = proc.memory_info().rss
    # a Content-Length of 4 GiB: answered at once from the headers
    code, hdrs, res = raw(port, "POST", "/api/vehicle/mode",
                          {"Content-Type": "application/json", "Content-Length": str(4 << 30)}, b"")
    assert is_problem(code, hdrs, res, 413), (code, res)
    # 256 MiB streamed chunked (no length announced): cut at the limit, the rest never read
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(f"POST /api/vehicle/mode HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                  "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n".encode())
        chunk = b"%x\r\n%s\r\n" % (1 << 20, b" " * (1 << 20))
        try:
            for _ in range(256):
                s.sendall(chunk)
                sent += 1 << 20
        except OSError:
            pass  # the station closed the connection: what it should do
        s.settimeout(10)
        answer = b""
        try:
            while b"\r\n\r\n" not in answer:
                data = s.recv(65536)
                if not data:
                    break
                answer += data
        except OSError:
            pass
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    rss1 = proc.memory_info().rss
    assert rss1 - rss0 < 40 << 20, f"RSS grew {(rss1 - rss0) >> 20} MiB for a refused body"
    assert station.alive() and observed(state(port)) == before
    # positive control: a body under the limit is read and answered
    code, _, res = raw(port, "POST", "/api/record/marker", {"Content-Type": "application/json"},
                       json.dumps({"text": "x" * 400}).encode())
    assert code == 200, res


# ------------------------------------------------------------------ record paths


def test_record_paths_outside_the_recordings_folder_are_refused(station: GsProcess, tmp_path: Path) -> None:
    port = station.p.http
    cwd = Path(station.cwd)
    outside = tmp_path / "outside"
    outside.mkdir()
    (cwd / "recordings").mkdir(exist_ok=True)
    link = cwd / "recordings" / "escape"
    link.symlink_to(outside, target_is_directory=True)
    before = observed(state(port))
    for path in (str(outside / "x.mcap"), str(outside), "../x.mcap", "recordings/../../x.mcap",
                 "recordings/escape/x.mcap", "recordings/escape", "/etc/cron.d/x.mcap", "~/x.mcap",
                 "/proc/self/x.mcap", "x.mcap"):
        code, hdrs, res = raw(port, "POST", "/api/record/start", own(port), json.dumps({"path": path}).encode())
        assert is_problem(code, hdrs, res, 403), (path, code, res)
    assert list(outside.iterdir()) == [] and not (cwd.parent / "x.mcap").exists() and not (cwd / "x.mcap").exists()
    assert observed(state(port)) == before
    # positive control: inside the folder, relative or absolute
    for path in ("recordings/inside.mcap", str(cwd / "recordings" / "sub")):
        code, _, res = raw(port, "POST", "/api/record/start", own(port), json.dumps({"path": path}).encode())
        assert code == 200 and res["recording"], (path, res)
        assert Path(res["file"]).resolve().is_relative_to((cwd / "recordings").resolve())
        assert raw(port, "POST", "/api/record/stop", own(port))[0] == 200


# ------------------------------------------------------------------ tokens


def test_a_short_groundstation_token_is_refused_at_start(tmp_path: Path) -> None:
    p = Ports()
    args = [sys.executable, "-m", "groundstation", "run", "--http", f"127.0.0.1:{p.http}",
            "--viser", f"127.0.0.1:{p.viser}", "--mqtt", f"embedded://127.0.0.1:{p.mqtt}",
            "--mavlink", f"udpin:127.0.0.1:{p.mav}", "--leader", f"127.0.0.1:{p.leader}",
            "--licas-feedback", f"127.0.0.1:{p.fb}"]
    r = subprocess.run(args, env={**env(), "GROUNDSTATION_TOKEN": "short-1234"}, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode != 0 and "GROUNDSTATION_TOKEN is shorter than 16" in r.stderr + r.stdout
    # positive control: a long one is taken (the station comes up and asks for it)
    proc = subprocess.Popen(args, env={**env(), "GROUNDSTATION_TOKEN": TOKEN}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: _status(p.http, "/api/health") == 200, 60, "the station with a long token")
        assert _status(p.http, "/api/state") == 401
        assert _status(p.http, "/api/state", TOKEN) == 200
    finally:
        proc.terminate()
        proc.wait(15)


def _status(port: int, path: str, token: str | None = None) -> int | None:
    try:
        return raw(port, "GET", path, {"Authorization": f"Bearer {token}"} if token else {})[0]
    except OSError:
        return None


@pytest.fixture(scope="module")
def tokened(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    tmp = tmp_path_factory.mktemp("webtoken")
    (tmp / "token").write_text(TOKEN)
    os.chmod(tmp / "token", 0o600)
    p = Ports()
    gs = GsProcess(p, tmp, vehicle="tok", extra=["--token-file", str(tmp / "token")],
                   config="[web]\nauth_max_failures = 5\nauth_window_s = 4.0\n")
    super(GsProcess, gs).start()
    try:
        wait_for(lambda: _status(p.http, "/api/health") == 200, 60, "the station with a token")
        yield gs
    finally:
        gs.stop()


def test_with_a_token_state_and_ws_need_it(tokened: GsProcess) -> None:
    port = tokened.p.http
    code, hdrs, res = raw(port, "GET", "/api/state")
    assert is_problem(code, hdrs, res, 401) and "vehicle" not in res
    assert hdrs.get("www-authenticate") == "Bearer"
    assert "vehicle" in state(port, TOKEN)  # positive control

    async def go() -> None:
        ws = await _ws(port, f"http://127.0.0.1:{port}")
        with pytest.raises(websockets.ConnectionClosed) as exc:
            await asyncio.wait_for(ws.recv(), 10)
        assert exc.value.rcvd is not None and exc.value.rcvd.code == 4401
        ws = await _ws(port, f"http://127.0.0.1:{port}", additional_headers={"Authorization": f"Bearer {TOKEN}"})
        assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "hello"
        await ws.close()

    asyncio.run(go())


def test_token_guesses_are_rate_limited(tokened: GsProcess) -> None:
    port = tokened.p.http
    before = observed(state(port, TOKEN))
    bad = {"Authorization": "Bearer wrong-guess-0123456789abcdef", "Content-Type": "application/json"}
    codes = [raw(port, "GET", "/api/web/auth", bad)[0] for _ in range(3)]
    codes += [raw(port, "POST", "/api/vehicle/arm", bad, b"{}")[0] for _ in range(2)]
    assert codes == [200, 200, 200, 401, 401], codes  # /api/web/auth answers ok: false, counted
    code, hdrs, res = raw(port, "POST", "/api/vehicle/arm", bad, b"{}")
    assert is_problem(code, hdrs, res, 429), (code, res)
    retry = int(hdrs["retry-after"])
    assert 1 <= retry <= 5
    # blocked: the right token from the guessing address too (the guesses cannot go on)
    right = {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}
    assert raw(port, "GET", "/api/state", right)[0] == 429
    # ... but not another address, and not a request without credentials
    code, _, res = raw(port, "GET", "/api/state", right, source="127.0.0.2")
    assert code == 200 and "vehicle" in res
    assert raw(port, "GET", "/api/health")[0] == 200
    # websocket guesses count and are refused the same way
    with pytest.raises(websockets.InvalidStatus) as exc:
        asyncio.run(_ws(port, None, subprotocols=["groundstation.v1", "bearer.wrong-guess"]))
    assert exc.value.response.status_code == 429
    assert observed(raw(port, "GET", "/api/state", right, source="127.0.0.2")[2]) == before
    # positive control: after Retry-After the right token works again from the same address
    time.sleep(retry + 0.2)
    code, _, res = raw(port, "GET", "/api/web/auth", right)
    assert code == 200 and res == {"required": True, "ok": True}


def test_without_the_token_a_command_is_refused_before_its_body_is_read(tokened: GsProcess) -> None:
    port = tokened.p.http
    before = observed(state(port, TOKEN))
    with socket.create_connection(("127.0.0.1", port), timeout=10) as s:
        # a body announced and never sent: the answer comes anyway, from the headers alone
        s.sendall(f"POST /api/vehicle/mode HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                  "Content-Type: application/json\r\nContent-Length: 60000\r\n\r\n".encode())
        answer = s.recv(65536)
    assert answer.startswith(b"HTTP/1.1 401"), answer[:200]
    assert b"www-authenticate: bearer" in answer.lower()
    assert observed(state(port, TOKEN)) == before
    # positive control: with the token the body is read and the command answered
    code, _, res = raw(port, "POST", "/api/alarms/ack",
                       {"Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"}, b'{"id": "*"}')
    assert code == 200, res
