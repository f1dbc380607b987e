"""The viser 3D view of the aircraft, the link and the arms."""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Start viser on `gs.config.viser` and the scene update task.

    Args:
        gs: the ground station; `gs.urls["viser"]` gets the real URL.

    Raises:
        ConfigError: when the requested port is busy (viser would silently move).
    """
    # imported here: the package stays viser-free for the recorder (view3d/settings.py)
    from groundstation.view3d.proxy import make_router as make_proxy_router
    from groundstation.view3d.service import View3d, View3dSettings

    cfg = gs.config.section("view3d", View3dSettings)
    view = View3d(gs, cfg)
    gs.services.register("view3d", view)
    gs.urls["viser"] = view.url
    # the view through the API's own port, behind the token (proxy.py)
    gs.add_router(make_proxy_router(gs, view.port))
    gs.add_state("view3d", lambda: {"url": view.url, "port": view.port, "bind_host": view.bind_host,
                                     "loopback_only": view.loopback_only, "updates": view.updates,
                                     "pushes": view.pushes, "skipped": view.skipped,
                                     "update_ms": round(view.update_ms, 3),
                                     "refused": dict(view.guard.refused), "proxy": "/viser/",
                                     "status": view.status_line})
    gs.supervisor.start("view3d", view.run)
    gs.on_stop(view.stop)
