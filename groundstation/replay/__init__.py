"""Replay: a recorded flight played back onto the bus, with seek and speed."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.replay.service import ReplaySettings, attach

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """The replay service: plays `[replay] file` (loaded in a thread, so this does not block).

    Args:
        gs: the ground station; `[replay]` holds `ReplaySettings`.
    """
    settings = gs.config.section("replay", ReplaySettings)
    rep = attach(gs, settings)
    gs.supervisor.start("replay", rep.run, restart=False)
