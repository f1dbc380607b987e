"""The operator dashboard: the page (`web/`), the live `WS /ws` telemetry stream, alarm ack.

One supervised task (`web.frames`) builds a frame at `rate_hz` from `state.snapshot(gs)` plus the
fast series (attitude, UAV and tip positions, stiffness, load) that arrived on the bus since the
previous frame, encodes it to JSON once, and hands the same text to every client. Each client has
a one-frame mailbox (latest frame wins): a slow or stalled client simply gets fewer frames, never
grows memory and never delays another client (an operation's end, `{"type": "operation"}`, is
queued beside it and always sent, api/operations.py); one that cannot take a frame for `send_timeout_s`
is closed. The WebSocket carries telemetry only: every command goes through the HTTP API.

Access (docs/interfaces.md, docs/security.md): every request first passes `api.security`'s
Host/Origin allow-list and limits, on loopback too. Without a token that is all. With one, the
page shell is readable by anyone who can reach the port, while `GET /api/state`, every
command and `WS /ws` need the token: `Authorization: Bearer TOKEN`, or for browsers (which cannot
set headers on a WebSocket) the `token` query parameter or the subprotocol `bearer.TOKEN`
offered together with `groundstation.v1`. A WebSocket without it is accepted and closed at once
with code 4401; an HTTP command gets 401.

Routes (the page, its assets, `WS /ws`, alarm ack, `GET /api/meta`): `routes.py`.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import math
import time
from collections import deque
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from typing import TYPE_CHECKING, Annotated, Any

from fastapi import WebSocket, WebSocketDisconnect
from pydantic import Field

from groundstation.api.common import token_ok
from groundstation.core.messages import Attitude, LocalPosition, TipState, VehiclePose, VslState
from groundstation.core.state import snapshot

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)

SUBPROTOCOL = "groundstation.v1"
CLOSE_UNAUTHORIZED = 4401  # the HTTP 401 of WebSockets (4000-4999 are the application's own)
SERIES_TOPICS = ("vehicle/attitude", "vehicle/pose", "vehicle/local_position", "tip/state", "vsl/state")


@dataclass
class WebSettings:
    """`[web]` table of the config file.

    Args:
        rate_hz: WebSocket frames per second (20-30 is what the page is designed for).
        send_timeout_s: a client that cannot take one frame within this long is disconnected.
        max_clients: further WebSocket connections are refused (close 1013, try again later).
        max_clients_per_origin: WebSocket clients with one `Origin` from one address (a
            script without `Origin`: per address); further ones are refused (close 1013).
        ws_max_message_bytes: the largest WebSocket message a client may send (the server
            closes the connection with 1009 beyond it); `/ws` takes no commands.
        allowed_hosts: `Host` names the station also answers to (`name` or `name:PORT`), beside
            the address it serves on (and `localhost`/`127.0.0.1`/`[::1]` on loopback): a
            reverse proxy's name, a DNS name of the laptop. Any other `Host` gets 421.
        allowed_origins: origins (`https://name:PORT`) beside the station's own whose pages may
            send commands and open `/ws`; any other `Origin` gets 403.
        max_body_bytes: the largest request body (413 beyond it, before it is read).
        auth_max_failures: wrong tokens from one address within `auth_window_s` after which
            every request from it that carries a token is refused (429, `Retry-After`).
        auth_window_s: the sliding window of `auth_max_failures`, in seconds.
        tls_cert: PEM certificate file: serve HTTPS/WSS (with `tls_key`; `--tls-cert`).
        tls_key: PEM private key file of `tls_cert` (`--tls-key`).
        public_state: with a token configured, let anyone who passes the Host/Origin check read
            `GET /api/state` without it (the dashboard's read-only observers); off: it needs the token.
    """

    rate_hz: float = 25.0
    send_timeout_s: float = 5.0
    max_clients: int = 32
    max_clients_per_origin: Annotated[int, Field(ge=1)] = 16
    ws_max_message_bytes: Annotated[int, Field(ge=1024)] = 64 * 1024
    allowed_hosts: list[str] = dataclass_field(default_factory=list)
    allowed_origins: list[str] = dataclass_field(default_factory=list)
    max_body_bytes: Annotated[int, Field(ge=1024)] = 64 * 1024
    auth_max_failures: Annotated[int, Field(ge=1)] = 10
    auth_window_s: Annotated[float, Field(gt=0, allow_inf_nan=False)] = 60.0
    tls_cert: str | None = None
    tls_key: str | None = None
    public_state: bool = False

    def __post_init__(self) -> None:
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert, tls_key: give both (--tls-cert FILE --tls-key FILE) or neither")
        for origin in self.allowed_origins:
            if "://" not in origin:
                raise ValueError(f"allowed_origins: {origin!r} is not an origin; write it as "
                                 "scheme://host[:port], e.g. https://gs.lab:8000")


class _Client:
    """One WebSocket client's mailbox: the latest frame not yet sent, and counters."""

    def __init__(self, peer: str, ws: WebSocket | None = None) -> None:
        self.peer = peer
        self.ws = ws
        self.frame: str | None = None
        self.events: deque[str] = deque(maxlen=64)  # one-off messages (an operation ended), all sent
        self.event = asyncio.Event()
        self.sent = 0
        self.skipped = 0  # frames replaced before this client could take them
        self.connected_at = time.time()
        self.source: tuple[str, str] = ("", peer)  # (Origin, address): the per-origin bound

    def offer(self, frame: str) -> None:
        if self.frame is not None:
            self.skipped += 1
        self.frame = frame
        self.event.set()

    def push(self, message: str) -> None:
        self.events.append(message)
        self.event.set()

    async def take(self) -> str:
        while self.frame is None and not self.events:
            self.event.clear()
            await self.event.wait()
        if self.events:
            return self.events.popleft()
        frame, self.frame = self.frame, None
        assert frame is not None
        return frame


def _clean(value: Any) -> Any:
    """JSON-safe copy: non-finite floats become null (JSON.parse rejects NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _r(x: float, nd: int = 4) -> float | None:
    return round(x, nd) if math.isfinite(x) else None


class Dashboard:
    """The frame builder and the WebSocket clients of one ground station.

    Args:
        gs: the ground station whose bus feeds the frames.
        cfg: rates and limits (`[web]`).
    """

    def __init__(self, gs: Station, cfg: WebSettings) -> None:
        self.gs = gs
        self.cfg = cfg
        self.clients: set[_Client] = set()
        self.seq = 0
        self.build_ms = 0.0  # last frame's build + encode time, shown in /api/web/clients
        self._series_sub = gs.bus.subscribe(*SERIES_TOPICS, maxsize=4096)

    # ------------------------------------------------------------ frames

    def _series(self) -> dict[str, list[list[float | None]]]:
        att: list[list[float | None]] = []
        uav: list[list[float | None]] = []
        lpos: list[list[float | None]] = []
        tip: list[list[float | None]] = []
        vsl: list[list[float | None]] = []
        for topic, m in self._series_sub.drain():
            if topic == "vehicle/attitude" and isinstance(m, Attitude):
                att.append([m.t, _r(m.roll), _r(m.pitch), _r(m.yaw)])
            elif topic == "vehicle/pose" and isinstance(m, VehiclePose):
                uav.append([m.t, *(_r(v) for v in m.position)])
            elif topic == "vehicle/local_position" and isinstance(m, LocalPosition):
                lpos.append([m.t, _r(m.x), _r(m.y), _r(m.z)])
            elif topic == "tip/state" and isinstance(m, TipState):
                tip.append([m.t, *(_r(v) for v in m.position), _r(m.alpha[0]), _r(m.alpha[1])])
            elif topic == "vsl/state" and isinstance(m, VslState):
                vsl.append([m.t, _r(m.sigma_target), _r(m.sigma), _r(m.load_n, 3)])
        if not uav:
            # The autopilot's own position stands in only when nobody publishes a fused pose.
            age = self.gs.bus.age_s("vehicle/pose")
            if age is None or age > 1.0:
                uav = lpos
        return {"att": att, "uav": uav, "tip": tip, "vsl": vsl}

    def build_frame(self) -> str:
        """One telemetry frame as JSON text: the `/api/state` snapshot plus the fast series."""
        t0 = time.perf_counter()
        self.seq += 1
        frame = {"type": "frame", "seq": self.seq, "t": time.time(), "rate_hz": self.cfg.rate_hz,
                 "state": _clean(snapshot(self.gs)), "series": self._series()}
        text = json.dumps(frame, separators=(",", ":"), allow_nan=False)
        self.build_ms = (time.perf_counter() - t0) * 1e3
        return text

    async def run(self) -> None:
        """Build and fan out frames at `rate_hz`; idle (only draining) while nobody watches."""
        period = 1.0 / max(1.0, min(self.cfg.rate_hz, 60.0))
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            if self.clients:
                frame = self.build_frame()
                for c in list(self.clients):
                    c.offer(frame)
            else:
                self._series_sub.drain()
            next_t += period
            delay = next_t - loop.time()
            if delay < -period:  # fell behind (CPU starved): do not burst to catch up
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    # ------------------------------------------------------------ WebSocket

    def ws_authorized(self, ws: WebSocket) -> bool:
        """The token check of `WS /ws`: header, `token` query parameter or `bearer.` subprotocol."""
        token = self.gs.config.token
        if not token:
            return True
        if token_ok(self.gs, ws.headers.get("authorization")):
            return True
        candidates = [ws.query_params.get("token") or ""]
        candidates += [p[7:] for p in _offered(ws) if p.startswith("bearer.")]
        return any(c and hmac.compare_digest(c.encode(), token.encode()) for c in candidates)

    async def serve_ws(self, ws: WebSocket) -> None:
        """One client's connection: auth, then frames until it leaves or stalls."""
        offered = _offered(ws)
        subprotocol = SUBPROTOCOL if SUBPROTOCOL in offered else None
        await ws.accept(subprotocol=subprotocol)
        if not self.ws_authorized(ws):
            await ws.close(code=CLOSE_UNAUTHORIZED, reason="token required")
            return
        if len(self.clients) >= self.cfg.max_clients:
            await ws.close(code=1013, reason="too many dashboard clients")
            return
        # one origin on one address (a page, or a script by its address) cannot take every slot
        source = (ws.headers.get("origin") or "", ws.client.host if ws.client else "?")
        if sum(1 for c in self.clients if c.source == source) >= self.cfg.max_clients_per_origin:
            await ws.close(code=1013, reason="too many dashboard clients from this origin")
            return
        peer = f"{ws.client.host}:{ws.client.port}" if ws.client else "?"
        client = _Client(peer, ws)
        client.source = source
        self.clients.add(client)
        try:
            # Two halves scoped to this connection (not long-lived core tasks): the sender,
            # and a reader that notices the client's close and answers its pings.
            async with asyncio.TaskGroup() as tg:
                reader = tg.create_task(self._read(ws), name=f"ws-read {peer}")
                await self._send(ws, client)
                reader.cancel()
        except* (WebSocketDisconnect, OSError, RuntimeError):
            pass  # the client went away; nothing to clean but our own entry
        except* TimeoutError:
            log.info("dashboard client %s stalled for %.1f s: closed", peer, self.cfg.send_timeout_s)
            with contextlib.suppress(Exception):
                await ws.close(code=1008, reason="client too slow")
        finally:
            self.clients.discard(client)

    async def _read(self, ws: WebSocket) -> None:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(msg.get("code", 1000))
            # Anything else a client sends is ignored: the WebSocket carries no commands.

    async def _send(self, ws: WebSocket, client: _Client) -> None:
        hello = {"type": "hello", "vehicle_id": self.gs.config.vehicle, "rate_hz": self.cfg.rate_hz,
                 "token_required": bool(self.gs.config.token), "urls": dict(self.gs.urls)}
        await ws.send_text(json.dumps(hello))
        while True:
            frame = await client.take()
            await asyncio.wait_for(ws.send_text(frame), self.cfg.send_timeout_s)
            client.sent += 1

    def push_event(self, event: dict[str, Any]) -> None:
        """`{"type": "operation", "operation": {...}}` to every client, never replaced by a frame."""
        text = json.dumps({"type": "operation", "operation": _clean(event)}, separators=(",", ":"))
        for c in list(self.clients):
            c.push(text)

    def clients_info(self) -> list[dict[str, Any]]:
        return [{"peer": c.peer, "sent": c.sent, "skipped": c.skipped,
                 "connected_s": round(time.time() - c.connected_at, 1)} for c in self.clients]

    async def close(self) -> None:
        """Close every client with 1001 (going away): the pages reconnect to the next server."""
        self._series_sub.close()
        async def bye(ws: WebSocket) -> None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(ws.close(code=1001, reason="ground station stopping"), 0.5)

        await asyncio.gather(*(bye(c.ws) for c in list(self.clients) if c.ws is not None))
        self.clients.clear()


def _offered(ws: WebSocket) -> list[str]:
    raw = ws.headers.get("sec-websocket-protocol") or ""
    return [p.strip() for p in raw.split(",") if p.strip()]
