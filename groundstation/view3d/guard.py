"""Who may use the viser port: the same Host/Origin rule as the API, no share tunnel, few viewers.

viser (1.x) serves its page and its WebSocket from one `websockets` server that takes any
`Host` and any `Origin`, honours a `ShareUrlRequest` from any client (with internet access that
opens a public tunnel to the scene, through viser's share backend) and accepts any number of
clients. Here:

- `start_viser` builds the `ViserServer` with a `process_request` in front of viser's own that
  answers a foreign `Host` with 421 and a WebSocket upgrade from a foreign `Origin` with 403
  (`api.security.AccessPolicy`, the API's rule: the page viser serves is its own origin), and
  caps a client's message size;
- `refuse_share` replaces viser's `ShareUrlRequest` handler (and `request_share_url`) with a
  refusal that is counted and logged;
- `bound_clients` closes a viewer beyond `max_clients` at once (close 1013, try again later).

viser has no hook for these, so `start_viser` wraps `websockets.asyncio.server.serve` while
viser's constructor starts its server (viser looks the function up then, on its own thread,
and the constructor waits until it listens); nothing else starts a `websockets` server in the
ground station's process.
"""

from __future__ import annotations

import http
import logging
import threading
from collections.abc import Callable
from typing import Any

import viser
import websockets.asyncio.server

from groundstation.api.security import AccessPolicy

log = logging.getLogger(__name__)

__all__ = ["ViewerGuard", "start_viser", "refuse_share", "bound_clients"]

_PATCH_LOCK = threading.Lock()


class ViewerGuard:
    """The per-request check of the viser port (its policy is set once the port is known).

    Attributes:
        policy: hosts and origins allowed (None until set: nothing is refused before).
        max_message_bytes: the largest message a viewer may send.
        refused: refusals by reason (`host`, `origin`, `share`, `clients`).
    """

    def __init__(self, max_message_bytes: int = 1 << 20) -> None:
        self.policy: AccessPolicy | None = None
        self.max_message_bytes = max_message_bytes
        self.refused: dict[str, int] = {}

    def count(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def check(self, connection: Any, request: Any) -> Any:
        """A `websockets` `process_request`: a Response to refuse, None to go on."""
        policy = self.policy
        if policy is None:
            return None
        host = request.headers.get("Host")
        if not policy.host_ok(host):
            self.count("host")
            return connection.respond(http.HTTPStatus.MISDIRECTED_REQUEST,
                                      f"this 3D view does not serve the host {host!r}\n")
        origin = request.headers.get("Origin")
        upgrade = (request.headers.get("Upgrade") or "").lower() == "websocket"
        if upgrade and origin is not None and not policy.origin_ok(origin, host):
            self.count("origin")
            return connection.respond(http.HTTPStatus.FORBIDDEN,
                                      f"the origin {origin!r} may not open this 3D view\n")
        return None


def start_viser(host: str, port: int, guard: ViewerGuard, **kw: Any) -> viser.ViserServer:
    """`viser.ViserServer(host, port)` with `guard.check` before viser's own request handler."""
    original = websockets.asyncio.server.serve

    def serve(handler: Any, *args: Any, **options: Any) -> Any:
        inner: Callable[..., Any] | None = options.get("process_request")

        def process_request(connection: Any, request: Any) -> Any:
            verdict = guard.check(connection, request)
            if verdict is not None:
                return verdict
            return inner(connection, request) if inner is not None else None

        options["process_request"] = process_request
        options["max_size"] = min(int(options.get("max_size") or guard.max_message_bytes),
                                  guard.max_message_bytes)
        return original(handler, *args, **options)

    with _PATCH_LOCK:
        websockets.asyncio.server.serve = serve  # type: ignore[assignment,misc]
        try:
            return viser.ViserServer(host=host, port=port, **kw)
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[assignment,misc]


def refuse_share(server: viser.ViserServer, guard: ViewerGuard) -> None:
    """No public share tunnel: viser's `ShareUrlRequest` handler is replaced by a refusal."""
    from viser import _messages

    ws = server._websock_server

    def refused(client_id: Any, _msg: Any) -> None:
        guard.count("share")
        log.warning("3D view: client %s asked for a public share URL; refused (docs/security.md)", client_id)

    def no_share(*_a: Any, **_k: Any) -> None:
        guard.count("share")
        log.warning("3D view: request_share_url refused (docs/security.md)")
        return None

    if _messages.ShareUrlRequest in ws._incoming_handlers:
        ws.unregister_handler(_messages.ShareUrlRequest)
    ws.register_handler(_messages.ShareUrlRequest, refused)
    server.request_share_url = no_share  # type: ignore[method-assign]


def bound_clients(server: viser.ViserServer, guard: ViewerGuard, max_clients: int) -> None:
    """Close (1013) a viewer that connects while `max_clients` are already connected."""
    ws = server._websock_server

    async def on_connect(client: Any) -> None:
        live = ws._live_connections
        if len(live) > max_clients:
            conn = live.get(client.client_id)
            if conn is not None:
                guard.count("clients")
                await conn.close(1013, "too many 3D viewers")

    ws.on_client_connect(on_connect)
