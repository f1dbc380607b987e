"""The operator's dashboard: the page, `WS /ws` frames and acks."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.api.operations import operations_of
from groundstation.dashboard.routes import make_router
from groundstation.dashboard.service import Dashboard, WebSettings

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Serve the dashboard page and `WS /ws`, and start the frame task.

    Args:
        gs: the ground station.
    """
    cfg = gs.config.section("web", WebSettings)
    dash = Dashboard(gs, cfg)
    gs.services.register("dashboard", dash)
    gs.add_router(make_router(dash))
    gs.supervisor.start("web.frames", dash.run)
    operations_of(gs).listeners.append(dash.push_event)  # `WS /ws` hears each operation end

    gs.on_stop(dash.close)
