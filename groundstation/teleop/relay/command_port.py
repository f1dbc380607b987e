"""The relay's own HTTP command port: e-stop, enable and disable without the main process.

The main process's API (`POST /api/estop`, ...) hands a command to the relay over the channel:
on a loaded machine main is often not scheduled for tens of milliseconds, and that is most of
an e-stop's way (docs/benchmarks.md "Commands"). The relay process, niced and otherwise idle,
therefore also answers the three commands itself, on a TCP port of its own (`[teleop]
command_http`, default: the API's host and a free port; the URL is in `/api/state`
`urls.teleop_commands`). The dashboard's buttons and `Client.teleop` use it, and fall back to
main's API when it does not answer.

HTTP/1.1 is parsed by h11 (sans-I/O), driven by the relay's `selectors` loop: non-blocking,
bounded (connections, request size, idle time), so no client can stall the relay. Routes (the
same paths, bodies and answers as main's API, docs/interfaces.md):

| route | what |
| --- | --- |
| `POST /api/estop` | emergency stop: nothing more is sent to the arms until enabled |
| `POST /api/teleop/disable` | close the gate |
| `POST /api/teleop/enable` | body optional `{"source": "leader" or "virtual"}`: align, then track |
| `POST /api/teleop/command` | body `{"op": "estop", "disable", "enable" or "ping", "source"?}`: one URL for all (a browser's CORS preflight is cached per URL; "ping" warms it) |
| `GET /api/teleop/state` | `{"ok", "state", "reason"}`, no token |

Access: the API's bearer token when main has one (it reaches the relay over the channel, not
the command line). A request carrying an `Origin` header must come from the dashboard's origin
(the API's port; a loopback host when the API is on loopback): another web page the operator
has open cannot e-stop or enable the arms. Preflights (`OPTIONS`) are answered for that origin.
"""

from __future__ import annotations

import hmac
import json
import logging
import selectors
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

import h11

from groundstation.devices.urls import is_loopback

log = logging.getLogger("groundstation.teleop.relay")

MAX_CONNECTIONS = 32  # one more closes the longest idle (counted as "evicted")
MAX_REQUEST_BYTES = 8192  # request line + headers
MAX_BODY_BYTES = 1024
IDLE_TIMEOUT_S = 30.0  # a connection that sends nothing this long is closed
PREFLIGHT_MAX_AGE_S = 600
COMMAND_OPS = ("estop", "disable", "enable", "ping")
ROUTES = {"/api/estop": "estop", "/api/teleop/disable": "disable", "/api/teleop/enable": "enable",
          "/api/teleop/command": None}
STATE_PATH = "/api/teleop/state"
REASONS = {400: "Bad Request", 401: "Unauthorized", 403: "Forbidden", 404: "Not Found",
           405: "Method Not Allowed", 409: "Conflict", 413: "Content Too Large", 422: "Unprocessable Content",
           503: "Service Unavailable"}
CODES = {"accepted": 200, "refused": 409, "invalid": 422, "unavailable": 503}

# (op, source, now) -> (ok, status, detail, data): the relay's own command entry (gates.Relay.port_command)
Command = Callable[[str, str, float], tuple[bool, str, str, "dict[str, Any] | None"]]
# (op, source, result): called once the answer is written (the relay tells main)
Done = Callable[[str, str, tuple[Any, ...]], None]


class Reply(Exception):
    """An answer other than the command's own: (code, status, detail)."""

    def __init__(self, code: int, status: str, detail: str, reason: str) -> None:
        super().__init__(detail)
        self.code, self.status, self.detail, self.reason = code, status, detail, reason


@dataclass
class Conn:
    sock: socket.socket
    h: h11.Connection
    last: float
    out: bytearray = field(default_factory=bytearray)
    closing: bool = False
    request: h11.Request | None = None  # the request being read (its body may come in later reads)
    body: bytearray = field(default_factory=bytearray)


class CommandPort:
    """The listening socket and its connections, served from the relay's `selectors` loop.

    Args:
        listener: a bound, listening, non-blocking TCP socket.
        command: the relay's command entry (`Relay.port_command`); `done`: called after the answer.
        state: () -> (state, reason), for `GET /api/teleop/state`.
        token_required: main has a token; until it arrives over the channel, commands get 503.

    Main sends the access (`set_access`: the token, the API's real port and whether it is on
    loopback) over the channel once its HTTP server listens; until then a request with an
    `Origin` is refused (no dashboard is known yet).
    """

    def __init__(self, listener: socket.socket, command: Command, done: Done,
                 state: Callable[[], tuple[str, str]], token_required: bool) -> None:
        self.listener = listener
        self.command = command
        self.done = done
        self.state = state
        self.token_required = token_required
        self.token: bytes | None = None
        self.http_port: int | None = None
        self.http_loopback = True
        self.conns: dict[int, Conn] = {}
        self.sel: selectors.BaseSelector | None = None
        self.counts: dict[str, int] = {"requests": 0, "commands": 0, "connections": 0}
        self.rejected: dict[str, int] = {}
        self._next_sweep = 0.0

    @property
    def port(self) -> int:
        return int(self.listener.getsockname()[1])

    def set_access(self, token: Any, http_port: Any, http_loopback: Any) -> None:
        """From main's `auth` message: its token, the API's port, loopback or not."""
        self.token = token.encode() if isinstance(token, str) and token else None
        self.http_port = http_port if isinstance(http_port, int) and not isinstance(http_port, bool) else None
        self.http_loopback = http_loopback is not False

    def stats(self) -> dict[str, Any]:
        return {**self.counts, "open": len(self.conns), "rejected": dict(self.rejected)}

    # ------------------------------------------------------------ the loop's hooks

    def register(self, sel: selectors.BaseSelector) -> None:
        self.sel = sel
        sel.register(self.listener, selectors.EVENT_READ, self)

    def on_event(self, key: selectors.SelectorKey, mask: int) -> None:
        if key.fileobj is self.listener:
            self._accept()
            return
        conn = self.conns.get(key.fd)
        if conn is None:
            return
        if mask & selectors.EVENT_WRITE:
            self._flush(conn)
        if mask & selectors.EVENT_READ and conn.sock.fileno() >= 0:
            self._read(conn)

    def sweep(self, now: float) -> None:
        """Close idle connections (at most once a second)."""
        if now < self._next_sweep:
            return
        self._next_sweep = now + 1.0
        for conn in [c for c in self.conns.values() if now - c.last > IDLE_TIMEOUT_S]:
            self._close(conn)

    def close(self) -> None:
        for conn in list(self.conns.values()):
            self._close(conn)
        self._unregister(self.listener)
        self.listener.close()

    # ------------------------------------------------------------ connections

    def _accept(self) -> None:
        for _ in range(16):
            try:
                sock, _addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            self.counts["connections"] += 1
            if len(self.conns) >= MAX_CONNECTIONS:  # the longest idle makes room: idle clients cannot lock out an e-stop
                self._count("evicted")
                self._close(min(self.conns.values(), key=lambda c: c.last))
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            conn = Conn(sock, h11.Connection(h11.SERVER, max_incomplete_event_size=MAX_REQUEST_BYTES),
                        time.monotonic())
            self.conns[sock.fileno()] = conn
            assert self.sel is not None
            self.sel.register(sock, selectors.EVENT_READ, self)

    def _read(self, conn: Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._close(conn)
            return
        conn.last = time.monotonic()
        conn.h.receive_data(data)  # b"": the peer closed
        while conn.h.our_state is not h11.CLOSED and not conn.closing:
            try:
                event = conn.h.next_event()
            except h11.RemoteProtocolError:
                self._count("bad_http")
                if conn.h.our_state in (h11.IDLE, h11.SEND_RESPONSE):
                    self._send(conn, 400, {"ok": False, "status": "invalid", "detail": "bad HTTP request (this port speaks HTTP/1.1)"},
                               close=True)
                else:
                    self._close(conn)
                return
            if event is h11.NEED_DATA or event is h11.PAUSED:
                break
            if isinstance(event, h11.Request):
                conn.request, conn.body = event, bytearray()
            elif isinstance(event, h11.Data):
                conn.body += event.data
                if len(conn.body) > MAX_BODY_BYTES:
                    self._count("too_large")
                    self._send(conn, 413, {"ok": False, "status": "invalid",
                                           "detail": f"a command body is at most {MAX_BODY_BYTES} bytes"}, close=True)
                    return
            elif isinstance(event, h11.EndOfMessage) and conn.request is not None:
                request, body = conn.request, bytes(conn.body)
                conn.request, conn.body = None, bytearray()
                self._respond(conn, request, body)
                if conn.h.our_state is h11.MUST_CLOSE or conn.closing:
                    self._close_when_sent(conn)
                    return
                if conn.h.our_state is h11.DONE and conn.h.their_state is h11.DONE:
                    conn.h.start_next_cycle()
            elif isinstance(event, h11.ConnectionClosed):
                self._close_when_sent(conn)
                return
        if conn.h.their_state is h11.CLOSED or not data:
            self._close_when_sent(conn)

    def _respond(self, conn: Conn, req: h11.Request, body: bytes) -> None:
        self.counts["requests"] += 1
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in req.headers}
        method, path = req.method.decode("latin-1"), req.target.decode("latin-1").split("?", 1)[0]
        origin = headers.get("origin")
        cors = self._cors(origin)
        try:
            if origin is not None and cors is None:
                raise Reply(403, "refused", f"origin {origin!r} is not the dashboard's", "origin")
            if path not in ROUTES and path != STATE_PATH:
                raise Reply(404, "invalid", f"no route {path} on the relay's command port "
                            f"(it takes {', '.join(ROUTES)} and {STATE_PATH})", "not_found")
            if method == "OPTIONS":
                self._send(conn, 204, None, cors, preflight=True)
                return
            if path == STATE_PATH:
                if method != "GET":
                    raise Reply(405, "invalid", f"{path} takes GET", "method")
                state, reason = self.state()
                self._send(conn, 200, {"ok": True, "state": state, "reason": reason, "via": "relay"}, cors)
                return
            if method != "POST":
                raise Reply(405, "invalid", f"{path} takes POST", "method")
            self._check_token(headers.get("authorization"))
            op, source = self._parse(ROUTES[path], body)
            if op == "ping":
                state, _ = self.state()
                self._send(conn, 200, {"ok": True, "status": "accepted", "detail": "pong", "state": state,
                                       "via": "relay"}, cors)
                return
            res = self.command(op, source, time.monotonic())
            ok, status, detail, data = res
            self.counts["commands"] += 1
            answer: dict[str, Any] = {"ok": ok, "status": status, "detail": detail, **(data or {}), "via": "relay"}
            self._send(conn, CODES.get(status, 500) if not ok else 200, answer, cors)
            self.done(op, source, res)
        except Reply as r:
            self._count(r.reason)
            extra = [("WWW-Authenticate", "Bearer")] if r.code == 401 else []
            self._send(conn, r.code, {"ok": False, "status": r.status, "detail": r.detail, "via": "relay"},
                       cors, extra=extra)

    def _parse(self, op: str | None, body: bytes) -> tuple[str, str]:
        """(op, source) from the route and the JSON body."""
        doc: Any = {}
        if body.strip():
            try:
                doc = json.loads(body)
            except (ValueError, UnicodeDecodeError):
                raise Reply(422, "invalid", "the body must be JSON", "body") from None
            if not isinstance(doc, dict):
                raise Reply(422, "invalid", "the body must be a JSON object", "body")
        if op is None:
            op = doc.get("op")
            if op not in COMMAND_OPS:
                raise Reply(422, "invalid", f"op must be one of {', '.join(COMMAND_OPS)}", "body")
        source = doc.get("source", "leader")
        if op == "enable":
            if source not in ("leader", "virtual"):
                raise Reply(422, "invalid", "source must be \"leader\" or \"virtual\"", "body")
            return op, "virtual" if source == "virtual" else "relay-http"
        return op, "relay-http"

    def _check_token(self, header: str | None) -> None:
        if not self.token_required:
            return
        if self.token is None:
            raise Reply(503, "unavailable", "the relay is starting (no token from main yet): retry, "
                        "or use the API", "starting")
        if not header or not header.startswith("Bearer ") or \
                not hmac.compare_digest(header[7:].strip().encode(), self.token):
            raise Reply(401, "refused", "a bearer token is required: send 'Authorization: Bearer TOKEN'", "token")

    def _cors(self, origin: str | None) -> list[tuple[str, str]] | None:
        """The CORS headers for the dashboard's origin; None for any other origin."""
        if origin is None:
            return []
        try:
            u = urlsplit(origin)
            port = u.port or (443 if u.scheme == "https" else 80)
        except ValueError:
            return None
        if u.scheme not in ("http", "https") or self.http_port is None or port != self.http_port or not u.hostname:
            return None
        if self.http_loopback and not (u.hostname == "localhost" or is_loopback(u.hostname)):
            return None
        return [("Access-Control-Allow-Origin", origin), ("Vary", "Origin")]

    # ------------------------------------------------------------ writing

    def _send(self, conn: Conn, code: int, doc: dict[str, Any] | None, cors: list[tuple[str, str]] | None = None,
              *, close: bool = False, preflight: bool = False, extra: list[tuple[str, str]] | None = None) -> None:
        payload = b"" if doc is None else json.dumps(doc).encode()
        headers = [("Content-Type", "application/json"), ("Content-Length", str(len(payload))),
                   ("Cache-Control", "no-store"), *(cors or []), *(extra or [])]
        if preflight and cors:
            headers += [("Access-Control-Allow-Methods", "POST, GET, OPTIONS"),
                        ("Access-Control-Allow-Headers", "Authorization, Content-Type"),
                        ("Access-Control-Max-Age", str(PREFLIGHT_MAX_AGE_S))]
        if close:
            headers.append(("Connection", "close"))
            conn.closing = True
        try:
            out = conn.h.send(h11.Response(status_code=code, headers=headers, reason=REASONS.get(code, "OK")))
            out = (out or b"") + (conn.h.send(h11.Data(data=payload)) or b"") + (conn.h.send(h11.EndOfMessage()) or b"")
        except h11.LocalProtocolError:
            self._close(conn)
            return
        conn.out += out
        self._flush(conn)
        if close:
            self._close_when_sent(conn)

    def _flush(self, conn: Conn) -> None:
        while conn.out:
            try:
                n = conn.sock.send(conn.out)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._close(conn)
                return
            del conn.out[:n]
        if self.sel is not None and conn.sock.fileno() >= 0:
            want = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.out else 0)
            try:
                if self.sel.get_key(conn.sock).events != want:
                    self.sel.modify(conn.sock, want, self)
            except (KeyError, ValueError):
                pass
        if not conn.out and conn.closing:
            self._close(conn)

    def _close_when_sent(self, conn: Conn) -> None:
        conn.closing = True
        if not conn.out:
            self._close(conn)

    def _close(self, conn: Conn) -> None:
        fd = conn.sock.fileno()
        if fd >= 0:
            self._unregister(conn.sock)
            conn.sock.close()
        self.conns.pop(fd, None)

    def _unregister(self, sock: socket.socket) -> None:
        if self.sel is not None:
            try:
                self.sel.unregister(sock)
            except (KeyError, ValueError):
                pass

    def _count(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


def listen(host: str, port: int) -> socket.socket:
    """A non-blocking TCP listener on (host, port); port 0: a free one."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
        sock.setblocking(False)
    except OSError:
        sock.close()
        raise
    return sock
