"""Recording: the MCAP recorder, markers, the log reader, export and repair."""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import TYPE_CHECKING

from groundstation.recording.foxglove_live import FoxgloveLive, FoxgloveSettings
from groundstation.recording.recorder import Recorder, RecordError, RecordSettings
from groundstation.recording.routes import make_router

if TYPE_CHECKING:
    from groundstation.core.station import Station


def recording_roots(settings: RecordSettings, record: str | None) -> list[Path]:
    """Where `POST /api/record/start` may record: the `[record] directory`, and the folder the
    operator gave with `--record` (that directory, or a FILE.mcap's), all resolved."""
    roots = [Path(settings.directory).expanduser().resolve()]
    if record:
        p = Path(record).expanduser().resolve()
        roots.append(p.parent if p.suffix.lower() == ".mcap" else p)
    return list(dict.fromkeys(roots))


def install(gs: Station) -> None:
    """The recorder service: API routes, `cmd/marker`, and recording from start if configured.

    Args:
        gs: the ground station; `gs.config.record` (a FILE.mcap or a directory) starts a
            recording at start-up; `[record]` holds `RecordSettings`; `[foxglove] live`
            (`run --foxglove HOST:PORT`) starts a live Foxglove server on the same channels.
    """
    settings = gs.config.section("record", RecordSettings)
    rec = Recorder(gs.bus, settings, {"vehicle": gs.config.vehicle})
    gs.bus.handle("cmd/marker", rec.on_marker)
    gs.add_router(make_router(rec, recording_roots(settings, gs.config.record)))
    gs.add_state("record", rec.status)

    async def watch() -> None:
        if gs.config.record:
            try:
                await rec.start(gs.config.record)
            except RecordError as exc:
                gs.alarms.raise_("record.error", "warning", "recorder", str(exc))
        while True:
            rec.poll()
            if rec.error:
                gs.alarms.raise_("record.error", "warning", "recorder", f"recording failed: {rec.error}")
            if rec.dropped:
                gs.alarms.raise_("record.dropped", "warning", "recorder",
                                 f"recorder dropped {rec.dropped} messages (disk too slow?)")
            await asyncio.sleep(1.0)

    async def stop() -> None:
        if rec.recording:
            with contextlib.suppress(RecordError):
                await rec.stop()

    gs.supervisor.start("recorder", watch)
    gs.on_stop(stop)

    fox = gs.config.section("foxglove", FoxgloveSettings)
    if fox.live:  # `run --foxglove HOST:PORT`: the same channels, live
        from groundstation.dashboard.service import WebSettings

        web = gs.config.section("web", WebSettings)  # the API's Host/Origin allow-list, on this port too
        live = FoxgloveLive(gs.bus, fox, name=f"groundstation {gs.config.vehicle}",
                            allowed_hosts=web.allowed_hosts, allowed_origins=web.allowed_origins)
        gs.urls["foxglove"] = live.start()

        async def stop_live() -> None:
            live.stop()

        gs.on_stop(stop_live)
