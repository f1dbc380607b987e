"""The live Foxglove server (`--foxglove`): it has no token, so it never listens off loopback
unless the operator says so (`[foxglove] allow_remote`); on loopback it starts (positive
control). Its read-only-ness (no client publishing) is the SDK's default, kept: no capabilities.
A web page of another origin, or a rebound name, reads no telemetry from it (foxglove_guard.py);
the desktop apps and an origin in `[web] allowed_origins` do (positive controls)."""

from __future__ import annotations

import asyncio
import json
import ssl
import struct
import time
from collections.abc import AsyncIterator

import pytest
import pytest_asyncio
import websockets
from websockets.typing import Origin, Subprotocol

from groundstation.core import messages as m
from groundstation.core.bus import Bus
from groundstation.core.config import ConfigError
from groundstation.recording.foxglove_live import FoxgloveLive, FoxgloveSettings
from tests.support.ports import free_tcp_port


def test_off_loopback_needs_allow_remote() -> None:
    with pytest.raises(ConfigError, match="allow_remote"):
        FoxgloveLive(Bus(), FoxgloveSettings(live=f"0.0.0.0:{free_tcp_port()}"))
    FoxgloveLive(Bus(), FoxgloveSettings(live=f"0.0.0.0:{free_tcp_port()}", allow_remote=True))


def test_on_loopback_it_serves() -> None:
    pytest.importorskip("foxglove", reason="pip install 'groundstation[foxglove]'")
    live = FoxgloveLive(Bus(), FoxgloveSettings(live="127.0.0.1:0"))
    url = live.start()
    try:
        assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")
    finally:
        live.stop()


# --- Host / Origin on the live port (foxglove_guard.py) -----------------------------------------
# foxglove-sdk has no handshake hook, so the operator's port is the guard, and the SDK listens on
# an internal loopback port, TLS-only with this process's certificate. The attacker is a web page
# in the operator's browser (it sends its Origin and cannot set it) or a DNS-rebinding name (its
# Host); the positive controls are Foxglove/Lichtblick desktop (no Origin, or `file://`) and an
# origin the operator listed in `[web] allowed_origins`.

EVIL = "http://evil.example"
SUB = [Subprotocol("foxglove.sdk.v1")]


def _state(sigma: float) -> m.VslState:
    return m.VslState(time.time(), 1.0, sigma, 0, 0, 20.0, True, None, None)


@pytest_asyncio.fixture
async def live() -> AsyncIterator[FoxgloveLive]:
    pytest.importorskip("foxglove", reason="pip install 'groundstation[foxglove]'")
    bus = Bus()
    bus.publish("vsl/state", _state(0.5))
    srv = FoxgloveLive(bus, FoxgloveSettings(live="127.0.0.1:0"),
                       allowed_origins=["https://ops.example:8443"])
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


async def _handshake(port: int, host: str, origin: str | None) -> tuple[int, bytes]:
    """A WebSocket upgrade with the headers a browser would send; (status, all bytes answered)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    lines = ["GET / HTTP/1.1", f"Host: {host}", "Upgrade: websocket", "Connection: Upgrade",
             "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13",
             "Sec-WebSocket-Protocol: foxglove.sdk.v1"]
    if origin is not None:
        lines.append(f"Origin: {origin}")
    writer.write(("\r\n".join(lines) + "\r\n\r\n").encode())
    await writer.drain()
    head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10)
    status = int(head.split(b" ", 2)[1])
    rest = b""
    if status != 101:  # a refusal: read to the end (the server closes); telemetry would be here
        rest = await asyncio.wait_for(reader.read(), 10)
    writer.close()
    return status, head + rest


async def _reads_telemetry(ws: websockets.ClientConnection, bus: Bus) -> None:
    """serverInfo, the vsl/state advertisement, then a vsl/state message through a subscription."""
    async def recv_json(op: str) -> dict:
        while True:
            raw = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(raw, str) and json.loads(raw)["op"] == op:
                return json.loads(raw)

    assert (await recv_json("serverInfo"))["capabilities"] == []  # read-only, as before the guard
    channels: dict[str, int] = {}
    while "vsl/state" not in channels:
        channels.update({c["topic"]: c["id"] for c in (await recv_json("advertise"))["channels"]})
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": channels["vsl/state"]}]}))
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        bus.publish("vsl/state", _state(0.25))
        try:
            raw = await asyncio.wait_for(ws.recv(), 0.5)
        except TimeoutError:
            continue
        if isinstance(raw, bytes) and raw[0] == 1:
            assert struct.unpack_from("<I", raw, 1)[0] == 3 and json.loads(raw[13:])["sigma"] == 0.25
            return
    pytest.fail("no vsl/state message through the guard")


async def test_a_foreign_origin_is_refused_before_any_telemetry(live: FoxgloveLive) -> None:
    port = live.guard.port  # type: ignore[union-attr]
    for origin in (EVIL, "https://app.foxglove.dev", "null", f"http://127.0.0.1:{port + 1}"):
        status, answer = await _handshake(port, f"127.0.0.1:{port}", origin)
        assert status == 403, (origin, answer)
        assert b"serverInfo" not in answer and b"vsl/state" not in answer
    with pytest.raises(websockets.InvalidStatus) as refused:  # and as a client library does it
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUB, origin=Origin(EVIL),
                                      open_timeout=10):
            pass
    assert refused.value.response.status_code == 403
    assert live.guard.refused == {"origin": 5} and live.guard.clients == 0  # type: ignore[union-attr]


async def test_a_foreign_host_is_refused(live: FoxgloveLive) -> None:
    port = live.guard.port  # type: ignore[union-attr]
    for host in (f"evil.example:{port}", f"127.0.0.1:{port + 1}", "evil.example"):
        status, answer = await _handshake(port, host, None)  # DNS rebinding: no Origin needed
        assert status == 421, (host, answer)
        assert b"serverInfo" not in answer
    assert live.guard.refused == {"host": 3}  # type: ignore[union-attr]


async def test_the_sdks_internal_port_is_unreadable_to_a_browser(live: FoxgloveLive) -> None:
    """A page that finds the internal port by scanning: plain ws:// gets no handshake, and wss://
    fails on the certificate, which a browser never lets a page accept."""
    inner = int(live.server.port)  # type: ignore[union-attr]
    assert inner != live.guard.port  # type: ignore[union-attr]
    with pytest.raises((websockets.InvalidHandshake, OSError, EOFError, TimeoutError)):
        async with websockets.connect(f"ws://127.0.0.1:{inner}", subprotocols=SUB, origin=Origin(EVIL),
                                      open_timeout=5):
            pass
    with pytest.raises(ssl.SSLCertVerificationError):
        async with websockets.connect(f"wss://127.0.0.1:{inner}", subprotocols=SUB, origin=Origin(EVIL),
                                      ssl=ssl.create_default_context(), open_timeout=5):
            pass


async def test_desktop_app_without_origin_reads_telemetry(live: FoxgloveLive) -> None:
    """Positive control: Foxglove/Lichtblick desktop (no Origin, as a native client) on loopback."""
    port = live.guard.port  # type: ignore[union-attr]
    for url in (f"ws://127.0.0.1:{port}", f"ws://localhost:{port}"):
        async with websockets.connect(url, subprotocols=SUB, open_timeout=10) as ws:
            assert ws.subprotocol == "foxglove.sdk.v1"
            await _reads_telemetry(ws, live.bus)
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUB, origin=Origin("file://"),
                                  open_timeout=10) as ws:  # an Electron page loaded from a file
        await _reads_telemetry(ws, live.bus)
    assert live.guard.refused == {}  # type: ignore[union-attr]


async def test_an_allowed_origin_reads_telemetry(live: FoxgloveLive) -> None:
    """Positive control: an origin in `[web] allowed_origins`, and the port's own origin."""
    port = live.guard.port  # type: ignore[union-attr]
    for origin in ("https://ops.example:8443", f"http://127.0.0.1:{port}"):
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUB, origin=Origin(origin),
                                      open_timeout=10) as ws:
            await _reads_telemetry(ws, live.bus)
    assert live.guard.refused == {}  # type: ignore[union-attr]


async def test_web_allowed_origins_reach_the_live_port() -> None:
    """The station's wiring: `[web] allowed_origins` (here app.foxglove.dev, which is refused by
    default above) lets Foxglove in a browser read `run --foxglove`; another origin stays out."""
    pytest.importorskip("foxglove", reason="pip install 'groundstation[foxglove]'")
    from groundstation.app import GroundStation
    from groundstation.core.config import Config

    port = free_tcp_port()
    gs = GroundStation(Config(http="127.0.0.1:0", sections={
        "foxglove": {"live": f"127.0.0.1:{port}"},
        "web": {"allowed_origins": ["https://app.foxglove.dev"]}}), services=["groundstation.recording"])
    await gs.start()
    try:
        gs.bus.publish("vsl/state", _state(0.5))
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUB,
                                      origin=Origin("https://app.foxglove.dev"), open_timeout=10) as ws:
            await _reads_telemetry(ws, gs.bus)
        status, _ = await _handshake(port, f"127.0.0.1:{port}", EVIL)
        assert status == 403
    finally:
        await gs.stop()
