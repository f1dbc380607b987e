"""Replay: a recorded flight played back onto the bus, with seek and speed."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.core import messages as m
from groundstation.replay.routes import make_router
from groundstation.replay.service import LoadedLog, Replayer, ReplaySettings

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


def attach(gs: Station, settings: ReplaySettings, loaded: LoadedLog | None = None) -> Replayer:
    """Add a replayer to a ground station: routes, `/api/state` section, the playback task.

    Call before `gs.start()` (the routes are collected then); the task starts with it.

    Args:
        gs: the ground station (typically with the web and 3D view services only).
        settings: the file and playback settings.
        loaded: an already loaded log (the command loads it first to fail early).
    """

    def mirror(a: m.Alarm) -> None:
        if a.active:
            gs.alarms.raise_(a.id, a.severity, a.source, a.text)
        elif gs.alarms.is_active(a.id):
            gs.alarms.clear(a.id)
        if a.acked:
            gs.alarms.ack(a.id)

    rep = Replayer(gs.bus, settings, on_alarm=mirror)
    rep.log = loaded
    gs.add_router(make_router(rep))
    gs.add_state("replay", rep.status)
    return rep
