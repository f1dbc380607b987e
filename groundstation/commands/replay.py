"""Play a recorded flight (MCAP) into the dashboard and 3D view, with no aircraft present.

The recorded messages are published on the ground station's bus at their recorded timing
(scaled by --speed); the dashboard, `/api/state` and the viser view show them as live. Control
it with `POST /api/replay/pause`, `/play`, `/seek {"t_s": S}` and `/speed {"speed": X}`; its
position is under `replay` in `/api/state`. Stop it with Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import logging
import sys

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config

HELP = "play a recorded MCAP log into the dashboard (pause, seek, speed)"
NAMES = ["http", "viser", "token_file"]
VIEW_SERVICES = ["groundstation.view3d", "groundstation.dashboard"]

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", metavar="FILE.mcap", help="a log written by --record (or a ROS bag)")
    p.add_argument("--topic-map", metavar="FILE.toml",
                   help="for a ROS 1 .bag or ROS 2 bag folder: which topics hold what (docs/recording.md)")
    add_config_flag(p)
    add_endpoint_flags(p, NAMES)
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1.0, real time)")
    p.add_argument("--start", type=float, default=0.0, metavar="S", help="start S seconds into the log")
    p.add_argument("--paused", action="store_true", help="start paused (POST /api/replay/play)")
    p.add_argument("--loop", action="store_true", help="start over at the end")
    p.add_argument("--salvage", action="store_true",
                   help="use a file cut inside a record (a partial copy) up to the cut")


def main(args: argparse.Namespace) -> int:
    from groundstation.app import GroundStation
    from groundstation.recording.reader import LogError, Progress
    from groundstation.replay import attach
    from groundstation.replay.service import MAX_SPEED, LoadedLog, ReplaySettings

    if not 0 < args.speed <= MAX_SPEED:
        print(f"groundstation replay: --speed {args.speed:g} must be > 0 and <= {MAX_SPEED:g}",
              file=sys.stderr)
        return 2
    bar = Progress("loading") if sys.stderr.isatty() else None
    try:
        loaded = LoadedLog(args.file, progress=bar, salvage=args.salvage, topic_map=args.topic_map)
    except LogError as exc:
        if bar:
            bar.end()
        print(f"groundstation replay: {exc}", file=sys.stderr)
        return 2
    if bar:
        bar.end()
    if loaded.truncated:
        print(f"groundstation replay: warning: {loaded.truncated}", file=sys.stderr)
    config = load_config(args, NAMES)
    services = [s for s in VIEW_SERVICES if importlib.util.find_spec(s) is not None]
    settings = ReplaySettings(file=args.file, speed=args.speed, paused=args.paused, loop=args.loop,
                              start_s=args.start)

    async def run() -> None:
        gs = GroundStation(config, services)
        rep = attach(gs, settings, loaded)

        def started() -> None:
            gs.supervisor.start("replay", rep.run, restart=False)
            print(f"replaying {args.file} ({len(loaded)} messages, {loaded.duration_s:.1f} s) at "
                  f"x{args.speed:g}: {gs.urls.get('dashboard')}", flush=True)

        await gs.run_until_signal(started)

    asyncio.run(run())
    return 0
