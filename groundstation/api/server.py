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
from typing import TYPE_CHECKING

import uvicorn
from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse

from groundstation import __version__
from groundstation.api.common import invalid_response, require_token, result_response, validation_errors
from groundstation.api.state_routes import router as state_router
from groundstation.api.webassets import web_dir
from groundstation.core.config import ConfigError, split_hostport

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
    app.add_exception_handler(RequestValidationError, _invalid_body)  # type: ignore[arg-type]
    app.include_router(state_router)
    for r in gs.routers:
        app.include_router(r)
    _add_docs(app)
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


async def _invalid_body(request: Request, exc: RequestValidationError) -> JSONResponse:
    """The one way the API answers a bad body: 422 in `api.common`'s shape, the input not echoed."""
    detail, errors = validation_errors(exc.errors())
    return invalid_response(detail, errors)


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
    sock = _bind(host, port)
    real_port = sock.getsockname()[1]
    app = create_app(gs)
    config = uvicorn.Config(app, log_level="warning", lifespan="off", ws_ping_interval=5.0,
                            ws_ping_timeout=10.0, timeout_graceful_shutdown=1)
    server = _Server(config)
    gs.http_server = server
    shown_host = "127.0.0.1" if host in ("0.0.0.0", "") else host
    gs.urls["dashboard"] = f"http://{shown_host}:{real_port}/"
    gs.urls["api"] = f"http://{shown_host}:{real_port}/api/state"
    gs.http_port = real_port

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
