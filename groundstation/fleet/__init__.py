"""The observers' fleet view: every vehicle on the broker from the `gs/{vehicle}/...` mirror."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.core.config import ConfigError
from groundstation.fleet.routes import make_router
from groundstation.fleet.service import FleetService, broker_urls
from groundstation.fleet.view import Fleet

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Subscribe to the mirror on `[fleet] brokers` (comma-separated URLs), else `gs.config.mqtt`."""
    spec = str(gs.config.sections.get("fleet", {}).get("brokers") or gs.config.mqtt)
    try:
        urls = broker_urls(spec)
    except ValueError as exc:
        raise ConfigError(f"mqtt: {exc}") from None
    svc = FleetService(urls, Fleet())
    gs.services.register("fleet", svc)
    gs.links.add(svc.monitor)
    gs.add_router(make_router(svc))
    gs.supervisor.start("fleet", svc.run)
