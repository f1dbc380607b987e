"""Who may talk to the web port: one pure ASGI middleware in front of every route and `/ws`.

A browser the operator opens elsewhere is the attacker here: any page can send a `<form>` POST
or `fetch(..., {mode: "no-cors"})` to a loopback port, and a DNS-rebinding page (a name of the
attacker's that resolves to 127.0.0.1) can even become same-origin. `WebGuard` refuses, before a
route runs and before a body byte is read:

- a `Host` that is not one the station serves itself on (421 Misdirected Request): this is what
  stops DNS rebinding, on loopback too. Allowed: the bind address, `localhost`/`127.0.0.1`/`[::1]`
  when on loopback, any IP literal and this machine's names when bound to all interfaces (an IP
  literal cannot be rebound), on the listening port, plus `[web] allowed_hosts`;
- a state-changing request (anything but GET/HEAD/OPTIONS) or a WebSocket upgrade whose `Origin`
  is not the station's own (scheme and `Host` of this very request) nor in `[web]
  allowed_origins` (403). Requests without `Origin` (curl, scripts, `groundstation.client`) pass:
  browsers always send it on those requests;
- a state-changing request whose body is not `application/json` (415): a body-less request may
  omit `Content-Type` (the dashboard's and the client's commands without a body do), but a form's
  or a `no-cors` fetch's `text/plain`, `application/x-www-form-urlencoded` or `multipart/form-data`
  is refused even when empty;
- a body over `[web] max_body_bytes` (413): from `Content-Length` before the app is called, and
  while a chunked body streams in (the connection is then closed, the rest never read);
- with a token configured, a state-changing request without it (401, `WWW-Authenticate: Bearer`)
  before its body is read (the routes check it again: `api.common.require_token`);
- credentials after too many wrong ones from one address (429 with `Retry-After`): a wrong
  bearer token (header, or on `/ws` the `token` query parameter or `bearer.` subprotocol) counts
  as one guess; after `[web] auth_max_failures` in `auth_window_s` every request from that
  address that carries a credential is refused until the window has passed.

Every refusal is RFC 9457 problem+json (`api.problems`). The routes still check the token
themselves (`api.common.require_token`).
"""

from __future__ import annotations

import contextlib
import hmac
import ipaddress
import socket
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from groundstation.api.problems import problem_response
from groundstation.devices import urls

__all__ = ["AccessPolicy", "AuthLimiter", "WebGuard", "policy_for", "split_host"]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::"})
LOOPBACK_NAMES = frozenset({"localhost", "127.0.0.1", "::1"})


def split_host(value: str) -> tuple[str, int | None]:
    """`Host`-header text -> (name, port or None): `a:80`, `[::1]:8000`, `::1`, `name`."""
    value = value.strip().lower()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            return value, None
        name, rest = value[1:end], value[end + 1:]
        port = rest[1:] if rest.startswith(":") else ""
    elif value.count(":") == 1:
        name, port = value.split(":")
    else:
        name, port = value, ""  # no port, or a bare IPv6 literal
    if port and not port.isdigit():
        return name, -1  # never a port we serve on
    return name.rstrip("."), int(port) if port else None


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class AccessPolicy:
    """What `WebGuard` lets in (built by `policy_for`).

    Attributes:
        scheme: the listener's, `http` or `https`.
        port: the listening port (a `Host` without a port means the scheme's default).
        names: host names (lower case, IPv6 without brackets) allowed on `port`.
        any_ip: any IP literal is allowed on `port` (bound to every interface).
        extra_hosts: `[web] allowed_hosts` entries: `name` (any port) or `name:port`.
        origins: `[web] allowed_origins`, normalised (`scheme://host[:port]`).
        max_body_bytes: the largest request body.
        auth_max_failures, auth_window_s: the guess limit per client address.
    """

    scheme: str
    port: int
    names: frozenset[str]
    any_ip: bool = False
    extra_hosts: frozenset[tuple[str, int | None]] = frozenset()
    origins: frozenset[str] = frozenset()
    max_body_bytes: int = 64 * 1024
    auth_max_failures: int = 10
    auth_window_s: float = 60.0

    def host_ok(self, host: str | None) -> bool:
        if not host:
            return False  # HTTP/1.1 requires it; a request without one is not a browser's
        name, port = split_host(host)
        if (name, port) in self.extra_hosts or (name, None) in self.extra_hosts:
            return True
        if (port or (443 if self.scheme == "https" else 80)) != self.port:
            return False
        return name in self.names or (self.any_ip and _is_ip(name))

    def origin_ok(self, origin: str, host: str | None) -> bool:
        """The station's own origin (this request's scheme and Host) or an allowed one."""
        norm = normalise_origin(origin)
        if norm in self.origins:
            return True
        scheme, _, netloc = norm.partition("://")
        if scheme != self.scheme or not netloc or host is None:
            return False
        default = 443 if scheme == "https" else 80
        o_name, o_port = split_host(netloc)
        h_name, h_port = split_host(host)
        return o_name == h_name and (o_port or default) == (h_port or default)


def normalise_origin(origin: str) -> str:
    return origin.strip().lower().rstrip("/")


def _machine_names() -> set[str]:
    names = set()
    with contextlib.suppress(OSError):
        hn = socket.gethostname().lower()
        names |= {hn, f"{hn}.local"}
        names.add(socket.getfqdn().lower())
    return {n for n in names if n}


def policy_for(bind_host: str, port: int, *, tls: bool = False, allowed_hosts: Iterable[str] = (),
               allowed_origins: Iterable[str] = (), max_body_bytes: int = 64 * 1024,
               auth_max_failures: int = 10, auth_window_s: float = 60.0) -> AccessPolicy:
    """The policy of a listener on `bind_host:port` (see the module docstring for the defaults)."""
    host = bind_host.strip("[]").lower()
    names = {host} | _machine_names()
    any_ip = host in WILDCARD_HOSTS
    if any_ip or urls.is_loopback(host):
        names |= LOOPBACK_NAMES
    extra = frozenset(split_host(h) for h in allowed_hosts if h.strip())
    return AccessPolicy(scheme="https" if tls else "http", port=port, names=frozenset(names - {""}),
                        any_ip=any_ip, extra_hosts=extra,
                        origins=frozenset(normalise_origin(o) for o in allowed_origins if o.strip()),
                        max_body_bytes=max_body_bytes, auth_max_failures=auth_max_failures,
                        auth_window_s=auth_window_s)


@dataclass
class AuthLimiter:
    """Wrong credentials per client address in a sliding window (bounded in addresses)."""

    max_failures: int = 10
    window_s: float = 60.0
    max_addresses: int = 4096
    failures: dict[str, deque[float]] = field(default_factory=dict)
    refused: int = 0  # requests answered 429

    def _recent(self, key: str, now: float) -> deque[float] | None:
        q = self.failures.get(key)
        if q is None:
            return None
        while q and q[0] <= now - self.window_s:
            q.popleft()
        if not q:
            del self.failures[key]
            return None
        return q

    def retry_after(self, key: str, now: float | None = None) -> float:
        """Seconds until `key` may try again (0: now)."""
        now = time.monotonic() if now is None else now
        q = self._recent(key, now)
        if q is None or len(q) < self.max_failures:
            return 0.0
        return max(0.0, q[-self.max_failures] + self.window_s - now)

    def fail(self, key: str, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        q = self._recent(key, now)
        if q is None:
            if len(self.failures) >= self.max_addresses:  # forget the oldest address
                self.failures.pop(next(iter(self.failures)))
            q = self.failures[key] = deque(maxlen=max(1, self.max_failures))
        q.append(now)


def _media_type(content_type: str) -> str:
    return content_type.split(";", 1)[0].strip().lower()


def is_json(content_type: str) -> bool:
    media = _media_type(content_type)
    return media == "application/json" or (media.startswith("application/") and media.endswith("+json"))


class WebGuard:
    """The pure ASGI middleware (see the module docstring): no body is buffered.

    Args:
        app: the application it guards.
        policy: hosts, origins and limits (`policy_for`).
        token: returns the configured bearer token (None: no token, nothing to guess).
        limiter: the guess counter (shared with whoever reports on it).
    """

    def __init__(self, app: ASGIApp, policy: AccessPolicy, token: Callable[[], str | None],
                 limiter: AuthLimiter | None = None) -> None:
        self.app = app
        self.policy = policy
        self.token = token
        self.limiter = limiter or AuthLimiter(policy.auth_max_failures, policy.auth_window_s)
        self.counts: dict[str, int] = {}  # refusals by reason, for tests and diagnostics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = _headers(scope)
        host = headers.get("host")
        if not self.policy.host_ok(host):
            await self._refuse(scope, receive, send, "host", 421, "Misdirected Request",
                               f"this ground station does not serve the host {host!r}; add it to "
                               "[web] allowed_hosts if it is really its name")
            return
        method = scope.get("method", "GET") if kind == "http" else "GET"
        origin = headers.get("origin")
        changing = kind == "websocket" or method not in SAFE_METHODS
        if changing and origin is not None and not self.policy.origin_ok(origin, host):
            await self._refuse(scope, receive, send, "origin", 403, "Forbidden",
                               f"requests from the origin {origin!r} are not allowed; add it to "
                               "[web] allowed_origins if the operator uses it")
            return
        if changing and origin is None and headers.get("sec-fetch-site") == "cross-site":
            await self._refuse(scope, receive, send, "origin", 403, "Forbidden",
                               "cross-site requests are not allowed")
            return
        if not await self._credentials_ok(scope, receive, send, headers):
            return
        if kind == "websocket":
            await self.app(scope, receive, send)
            return
        if changing and not self._bearer_ok(headers):
            # every command needs the token (api.common.require_token): said before the body is read
            await self._refuse(scope, receive, send, "token", 401, "Unauthorized",
                               "a bearer token is required: send 'Authorization: Bearer TOKEN'",
                               headers={"WWW-Authenticate": "Bearer"},
                               close="content-length" in headers or "transfer-encoding" in headers)
            return
        length: int | None = None
        if changing or "content-length" in headers or "transfer-encoding" in headers:
            raw_length = headers.get("content-length")
            if raw_length is not None:
                try:
                    length = int(raw_length)
                except ValueError:
                    await self._refuse(scope, receive, send, "length", 400, "Bad Request",
                                       "Content-Length is not a number")
                    return
            if length is not None and length > self.policy.max_body_bytes:
                await self._refuse(scope, receive, send, "body_size", 413, "Content Too Large",
                                   f"the body is {length} bytes; at most {self.policy.max_body_bytes} "
                                   "are accepted ([web] max_body_bytes)", close=True)
                return
        if changing:
            ctype = headers.get("content-type")
            has_body = (length or 0) > 0 or "chunked" in headers.get("transfer-encoding", "")
            if (ctype is not None and not is_json(ctype)) or (ctype is None and has_body):
                await self._refuse(scope, receive, send, "content_type", 415, "Unsupported Media Type",
                                   "commands take a JSON body: send 'Content-Type: application/json'")
                return
        if length is not None or not (changing or "transfer-encoding" in headers):
            await self.app(scope, receive, send)  # the server delivers at most Content-Length
            return
        await self._stream_limited(scope, receive, send)

    # ------------------------------------------------------------ parts

    async def _credentials_ok(self, scope: Scope, receive: Receive, send: Send,
                              headers: dict[str, str]) -> bool:
        token = self.token()
        if not token:
            return True
        offered = _credentials(scope, headers)
        if not offered:
            return True
        key = _client(scope)
        wait = self.limiter.retry_after(key)
        if wait > 0:
            self.limiter.refused += 1
            await self._refuse(scope, receive, send, "auth_rate", 429, "Too Many Requests",
                               "too many wrong tokens from this address: try again later",
                               headers={"Retry-After": str(max(1, round(wait + 0.5)))})
            return False
        good = token.encode()
        if not any(hmac.compare_digest(c.encode(), good) for c in offered):
            self.limiter.fail(key)
        return True

    def _bearer_ok(self, headers: dict[str, str]) -> bool:
        """No token configured, or `Authorization: Bearer` carries it (as `require_token` checks)."""
        token = self.token()
        if not token:
            return True
        auth = headers.get("authorization") or ""
        return auth.startswith("Bearer ") and hmac.compare_digest(auth[7:].strip().encode(), token.encode())

    async def _stream_limited(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Run the app with a receive that counts the body and cuts it at the limit."""
        limit = self.policy.max_body_bytes
        seen = 0
        started = False
        refused = False

        async def guarded_send(message: Message) -> None:
            nonlocal started
            if refused:
                return  # our 413 is the answer; the app's (a 400 for the cut body) is dropped
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        async def guarded_receive() -> Message:
            nonlocal seen, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    if not started:
                        self.counts["body_size"] = self.counts.get("body_size", 0) + 1
                        await problem_response(
                            413, "Content Too Large",
                            f"the body is over {limit} bytes ([web] max_body_bytes)",
                            headers={"Connection": "close"})(scope, receive, send)
                    refused = True
                    return {"type": "http.disconnect"}  # the app stops reading; nothing more is read
            return message

        await self.app(scope, guarded_receive, guarded_send)

    async def _refuse(self, scope: Scope, receive: Receive, send: Send, reason: str, status: int,
                      title: str, detail: str, headers: dict[str, str] | None = None,
                      close: bool = False) -> None:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        hdrs = dict(headers or {})
        if close:
            hdrs["Connection"] = "close"
        response = problem_response(status, title, detail, headers=hdrs)
        if scope["type"] == "websocket":
            message = await receive()  # websocket.connect
            if message["type"] != "websocket.connect":
                return
            if "websocket.http.response" in scope.get("extensions", {}):
                await response(scope, receive, send)  # an HTTP answer to the upgrade
            else:
                await send({"type": "websocket.close", "code": 1008})  # the server answers 403
            return
        await response(scope, receive, send)


def _headers(scope: Scope) -> dict[str, str]:
    out: dict[str, str] = {}
    for k, v in scope.get("headers", ()):
        name = k.decode("latin-1").lower()
        value = v.decode("latin-1")
        out[name] = f"{out[name]},{value}" if name in out else value
    return out


def _client(scope: Scope) -> str:
    client = scope.get("client")
    return str(client[0]) if client else "?"


def _credentials(scope: Scope, headers: dict[str, str]) -> list[str]:
    """Every token the request offers: the bearer header, the query's `token` and on a WebSocket
    a `bearer.` subprotocol (as `Dashboard.ws_authorized` and the viser proxy read them)."""
    out: list[str] = []
    auth = headers.get("authorization")
    if auth is not None:
        out.append(auth[7:].strip() if auth.startswith("Bearer ") else auth)
    query: Any = scope.get("query_string", b"")
    if b"token=" in query:  # `/ws` and `/viser/?token=` (the dashboard's iframe)
        out += parse_qs(query.decode("latin-1")).get("token", [])
    if scope["type"] == "websocket":
        out += [p.strip()[7:] for p in headers.get("sec-websocket-protocol", "").split(",")
                if p.strip().startswith("bearer.")]
    return out


def declare_bearer(app: Any, schema: dict[str, Any]) -> None:
    """OpenAPI: the bearer scheme in `components.securitySchemes`, on every route that checks it
    (an `errors.document` extra step)."""
    from fastapi.routing import APIRoute

    from groundstation.api.common import require_token

    schema.setdefault("components", {}).setdefault("securitySchemes", {})["bearer"] = {
        "type": "http", "scheme": "bearer",
        "description": "the ground station's token (--token-file or GROUNDSTATION_TOKEN): "
                       "required off loopback, and whenever one is configured"}
    from fastapi import routing

    gs = getattr(app.state, "gs", None)
    required = bool(gs is not None and gs.config.token)
    paths = schema.get("paths", {})
    # included routers are `_IncludedRouter`s in app.routes: walk their routes' contexts
    for ctx in routing.iter_route_contexts(app.routes):
        route = ctx.original_route
        if not isinstance(route, APIRoute) or not route.include_in_schema:
            continue
        if not _checks_token(route, require_token):
            continue
        for method in route.methods or ():
            op = paths.get(ctx.path_format or route.path_format, {}).get(method.lower())
            if op is not None:
                # with no token configured (loopback) the bearer is optional: `{}` says so
                op["security"] = [{"bearer": []}] if required else [{"bearer": []}, {}]
    # GET /api/state checks it too (`state_routes.state_access`), unless [web] public_state
    state = paths.get("/api/state", {}).get("get")
    if state is not None:
        public = bool(getattr(app.state, "public_state", False))
        state["security"] = [{"bearer": []}] if required and not public else [{"bearer": []}, {}]


def _checks_token(route: Any, require_token: Any) -> bool:
    stack = list(route.dependant.dependencies)
    while stack:
        dep = stack.pop()
        if dep.call is require_token:
            return True
        stack.extend(dep.dependencies)
    return False
