"""Who may read the live Foxglove server: the API's Host/Origin rule in front of foxglove-sdk.

foxglove-sdk (0.30) serves its WebSocket from native code with no hook to look at a client's
handshake: it answers any `Host` and any `Origin`, so any web page the operator opens could read
the telemetry from `ws://127.0.0.1:8765` (a browser lets a page open a WebSocket anywhere, and
the `Origin` header is the only sign of who asks). So the SDK's server is not the one on the
operator's port:

- the SDK listens on an internal loopback port chosen by the kernel, TLS only, with a
  certificate made for this process (`internal_tls`): a browser refuses that certificate, so a
  page that finds the internal port by scanning still reads nothing; the guard trusts exactly
  that certificate;
- `FoxgloveGuard` listens on the operator's `HOST:PORT` (`websockets`), answers a foreign `Host`
  with 421 and a WebSocket from a foreign `Origin` with 403 before the upgrade (the
  `api.security.AccessPolicy` of that port: its own origin plus `[web] allowed_origins` /
  `allowed_hosts`), and relays each accepted client to the SDK message by message, keeping the
  subprotocol (`foxglove.sdk.v1`) and text/binary framing.

A client without `Origin` is not a browser page (the Foxglove and Lichtblick desktop apps, a
script) and is let in, as is `Origin: file://`, which an Electron app that loads its page from a
file sends and which no web page can claim. `https://app.foxglove.dev` (Foxglove in a browser) is
another site: refused unless listed in `[web] allowed_origins`.

The guard runs its own event loop on its own thread: the ground station's loop (and the teleop
relay, its own process) never runs a line of it; it wakes only for Foxglove clients.
"""

from __future__ import annotations

import asyncio
import datetime
import http
import ipaddress
import logging
import ssl
import threading
from typing import Any

import websockets
import websockets.asyncio.client
import websockets.asyncio.server

from groundstation.api.security import AccessPolicy, policy_for

log = logging.getLogger(__name__)

__all__ = ["FoxgloveGuard", "internal_tls", "NATIVE_ORIGINS", "SUBPROTOCOLS"]

SUBPROTOCOLS = ("foxglove.sdk.v1",)  # what foxglove-sdk 0.30 accepts (foxglove.websocket.v1: 400)
NATIVE_ORIGINS = frozenset({"file://"})  # an Electron app's page loaded from a file; no web page sends it


def internal_tls() -> tuple[bytes, bytes, ssl.SSLContext]:
    """A certificate for 127.0.0.1 made now: (cert PEM, PKCS#8 key PEM, a client context trusting it)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "groundstation foxglove (internal)")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=3650))
            .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                           critical=False)
            .sign(key, hashes.SHA256()))
    cert_pem = cert.public_bytes(serialization.Encoding.PEM)
    key_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                serialization.NoEncryption())
    ctx = ssl.create_default_context(cadata=cert_pem.decode())
    return cert_pem, key_pem, ctx


class FoxgloveGuard:
    """The operator's Foxglove port: the handshake check, then a relay to the SDK's internal port.

    Args:
        host, port: where to listen (port 0: the kernel picks; `port` holds it after `start`).
        upstream: the SDK's internal `wss://127.0.0.1:P` URL.
        upstream_ssl: the client context that trusts the SDK's internal certificate.
        allowed_hosts, allowed_origins: `[web] allowed_hosts` / `allowed_origins`.
        max_message_bytes: the largest message a Foxglove client may send (subscribe and the like).
        max_clients: clients relayed at once; more are refused (503).

    Attributes:
        policy: hosts and origins allowed (set once the port is bound; before, all is refused).
        refused: refusals by reason (`host`, `origin`, `clients`, `upstream`).
        clients: clients relayed now.
    """

    def __init__(self, host: str, port: int, upstream: str, upstream_ssl: ssl.SSLContext, *,
                 allowed_hosts: tuple[str, ...] | list[str] = (), allowed_origins: tuple[str, ...] | list[str] = (),
                 max_message_bytes: int = 1 << 20, max_clients: int = 16) -> None:
        self.host = host
        self.port = port
        self.upstream = upstream
        self.upstream_ssl = upstream_ssl
        self.allowed_hosts = list(allowed_hosts)
        self.allowed_origins = list(allowed_origins)
        self.max_message_bytes = max_message_bytes
        self.max_clients = max_clients
        self.policy: AccessPolicy | None = None
        self.refused: dict[str, int] = {}
        self.clients = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Any = None
        self._thread: threading.Thread | None = None

    def count(self, reason: str) -> None:
        self.refused[reason] = self.refused.get(reason, 0) + 1

    def check(self, connection: Any, request: Any) -> Any:
        """A `websockets` `process_request`: a Response to refuse, None to go on."""
        policy = self.policy
        if policy is None:
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "starting\n")
        hosts = request.headers.get_all("Host")
        host = hosts[0] if len(hosts) == 1 else None
        if not policy.host_ok(host):
            self.count("host")
            log.warning("foxglove live: refused a client for the host %r (docs/security.md)", host)
            return connection.respond(http.HTTPStatus.MISDIRECTED_REQUEST,
                                      f"this Foxglove server does not serve the host {host!r}\n")
        origins = request.headers.get_all("Origin")
        if origins:
            origin = origins[0] if len(origins) == 1 else ""
            if not (origin.strip().lower() in NATIVE_ORIGINS or policy.origin_ok(origin, host)):
                self.count("origin")
                log.warning("foxglove live: refused the origin %r; add it to [web] allowed_origins to let "
                            "it in (docs/security.md)", origin)
                return connection.respond(http.HTTPStatus.FORBIDDEN,
                                          f"the origin {origin!r} may not read this Foxglove server\n")
        if self.clients >= self.max_clients:
            self.count("clients")
            return connection.respond(http.HTTPStatus.SERVICE_UNAVAILABLE, "too many Foxglove clients\n")
        return None

    async def _relay(self, client: Any) -> None:
        self.clients += 1
        try:
            try:
                upstream = await websockets.asyncio.client.connect(
                    self.upstream, ssl=self.upstream_ssl, subprotocols=[client.subprotocol],
                    max_size=None, compression=None, open_timeout=5, ping_interval=None)
            except (OSError, TimeoutError, websockets.InvalidHandshake) as exc:
                self.count("upstream")
                log.warning("foxglove live: the SDK's server did not take the client (%s)", exc)
                await client.close(1011, "foxglove server unavailable")
                return
            async with upstream:
                pumps = [asyncio.ensure_future(_pump(client, upstream)),
                         asyncio.ensure_future(_pump(upstream, client))]
                _done, pending = await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
                for task in pending:
                    task.cancel()
                await asyncio.gather(*pending, return_exceptions=True)
            await client.close()
        finally:
            self.clients -= 1

    async def _serve(self, ready: threading.Event, box: list[Any]) -> None:
        try:
            self._server = await websockets.asyncio.server.serve(
                self._relay, self.host, self.port, process_request=self.check,
                subprotocols=list(SUBPROTOCOLS),  # type: ignore[arg-type]
                max_size=self.max_message_bytes, compression=None)
        except OSError as exc:
            box.append(exc)
            ready.set()
            return
        self.port = int(self._server.sockets[0].getsockname()[1])
        self.policy = policy_for(self.host, self.port, allowed_hosts=self.allowed_hosts,
                                 allowed_origins=self.allowed_origins)
        ready.set()
        await self._server.wait_closed()

    def start(self) -> int:
        """Listen (in the guard's thread); returns the bound port. Raises OSError (busy port)."""
        ready = threading.Event()
        box: list[Any] = []
        self._loop = asyncio.new_event_loop()
        loop = self._loop

        def run() -> None:
            asyncio.set_event_loop(loop)
            loop.run_until_complete(self._serve(ready, box))
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

        self._thread = threading.Thread(target=run, name="foxglove-guard", daemon=True)
        self._thread.start()
        if not ready.wait(10):
            raise OSError(f"foxglove live: the guard did not start on {self.host}:{self.port}")
        if box:
            self._thread.join(2)
            raise box[0]
        return self.port

    def stop(self) -> None:
        loop, server = self._loop, self._server
        if loop is not None and server is not None and not loop.is_closed():
            loop.call_soon_threadsafe(server.close)
        if self._thread is not None:
            self._thread.join(3)
        self._server = None


async def _pump(src: Any, dst: Any) -> None:
    """Every message from `src` to `dst`, as it came (text or binary), until either closes."""
    try:
        async for message in src:
            await dst.send(message)
    except websockets.ConnectionClosed:
        pass
