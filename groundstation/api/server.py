"""The HTTP API: FastAPI served by uvicorn on the ground station's own event loop.

Every service adds its routes with `gs.add_router`; this module builds the app from them, adds
`GET /api/state` and serves it. The dashboard uses exactly this API, like any script.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import uvicorn
from fastapi import FastAPI, HTTPException
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from groundstation import __version__
from groundstation.api import errors
from groundstation.api.common import require_token, result_response
from groundstation.api.security import WebGuard, declare_bearer, policy_for
from groundstation.api.state_routes import router as state_router
from groundstation.api.webassets import web_dir
from groundstation.core.config import ConfigError, split_hostport
from groundstation.dashboard.service import WebSettings
from groundstation.devices import urls

if TYPE_CHECKING:
    from groundstation.core.station import Station

__all__ = ["create_app", "serve", "result_response", "require_token"]

log = logging.getLogger(__name__)


# Swagger UI (npm swagger-ui-dist 5, Apache-2.0, in web/vendor/): served from here, so `/docs`
# works in a field without internet. FastAPI's own page would load it from a CDN.
DOCS_ASSETS = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
               "swagger-ui-favicon.png": "image/png"}


def create_app(gs: Station) -> FastAPI:
    app = FastAPI(
        title="groundstation",
        version=__version__,
        docs_url=None,
        redoc_url=None,
        description=(
            "Ground station for long-reach aerial manipulation with a Variable Stiffness Link. "
            "Commands need `Authorization: Bearer TOKEN` when the server is not on loopback."
        ),
    )
    app.state.gs = gs
    errors.install(app)  # every error is an RFC 9457 problem (api/errors.py)
    app.include_router(state_router)
    for r in gs.routers:
        app.include_router(r)
    _add_docs(app)
    # each route's error statuses in the OpenAPI schema, and the bearer scheme
    errors.document(app, extra=lambda schema: declare_bearer(app, schema))
    web = gs.config.section("web", WebSettings)
    app.state.public_state = web.public_state  # GET /api/state without the token (state_routes)
    host, port = split_hostport(gs.config.http, "http")
    policy = policy_for(host, gs.http_port or port, tls=web.tls_cert is not None,
                        allowed_hosts=web.allowed_hosts, allowed_origins=web.allowed_origins,
                        max_body_bytes=web.max_body_bytes, auth_max_failures=web.auth_max_failures,
                        auth_window_s=web.auth_window_s)
    # Host, Origin, media type, body size and token guesses, before any route (api/security.py)
    app.add_middleware(WebGuard, policy=policy, token=lambda: gs.config.token)
    return app


def _add_docs(app: FastAPI) -> None:
    vendor = web_dir() / "vendor"

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json", title="groundstation API",
            swagger_js_url="/docs/assets/swagger-ui-bundle.js",
            swagger_css_url="/docs/assets/swagger-ui.css",
            swagger_favicon_url="/docs/assets/swagger-ui-favicon.png")

    @app.get("/docs/assets/{name}", include_in_schema=False)
    async def docs_asset(name: str) -> FileResponse:
        if name not in DOCS_ASSETS:
            raise HTTPException(404, f"no docs asset {name!r}")
        return FileResponse(vendor / name, media_type=DOCS_ASSETS[name],
                            headers={"Cache-Control": "max-age=86400"})


def _bind(host: str, port: int) -> socket.socket:
    """Bind the listening socket ourselves, so a busy port is an error, not a silent move."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    # accepted sockets inherit it: without it Nagle + delayed ACK add ~40 ms to every answer
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ConfigError(
            f"http: cannot listen on {host}:{port} ({exc.strerror}); another groundstation may be "
            f"running: stop it or pick another address with --http HOST:PORT"
        ) from None
    sock.listen(128)
    sock.setblocking(False)
    return sock


class _Server(uvicorn.Server):
    """uvicorn without its own signal handling: the ground station owns SIGINT/SIGTERM."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


async def serve(gs: Station) -> None:
    """Start the HTTP server under the supervisor; returns once it accepts connections."""
    host, port = split_hostport(gs.config.http, "http")
    web = gs.config.section("web", WebSettings)
    tls: dict[str, Any] = {}
    if web.tls_cert and web.tls_key:
        tls = {"ssl_certfile": web.tls_cert, "ssl_keyfile": web.tls_key}
    elif not urls.is_loopback(host):
        log.warning("http: serving %s without TLS: the bearer token crosses the network in clear "
                    "text; use --tls-cert/--tls-key (docs/security.md)", gs.config.http)
    sock = _bind(host, port)
    real_port = sock.getsockname()[1]
    gs.http_port = real_port  # before create_app: the Host allow-list is the real port's
    app = create_app(gs)
    config = uvicorn.Config(app, log_level="warning", lifespan="off", ws_ping_interval=5.0,
                            ws_ping_timeout=10.0, timeout_graceful_shutdown=1,
                            ws_max_size=web.ws_max_message_bytes, **tls)
    if tls:
        try:
            config.load()  # the certificate and key are read here: a bad pair is a clear error
        except (OSError, ValueError) as exc:
            sock.close()
            raise ConfigError(f"[web].tls_cert/tls_key (--tls-cert/--tls-key): cannot load "
                              f"{web.tls_cert!r} with {web.tls_key!r}: {exc}") from None
    server = _Server(config)
    gs.http_server = server
    shown_host = "127.0.0.1" if host in ("0.0.0.0", "") else (f"[{host}]" if ":" in host else host)
    scheme = "https" if tls else "http"
    gs.urls["dashboard"] = f"{scheme}://{shown_host}:{real_port}/"
    gs.urls["api"] = f"{scheme}://{shown_host}:{real_port}/api/state"

    async def run_server() -> None:
        try:
            await server.serve(sockets=[sock])
        finally:
            # uvicorn's asyncio servers stay registered on the loop unless closed: a later
            # server on the same port in this process would never be served
            for srv in getattr(server, "servers", []):
                srv.close()
            sock.close()

    gs.supervisor.start("http", run_server, restart=False)

    async def stop_server() -> None:
        server.should_exit = True

    gs.on_stop(stop_server)
    for _ in range(200):
        if server.started:
            return
        await asyncio.sleep(0.01)
    log.warning("http server did not report started within 2 s")
