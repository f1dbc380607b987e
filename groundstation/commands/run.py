"""Run the ground station against an aircraft (real or `groundstation sim`).

It listens for the autopilot's MAVLink, the AC1 leader and LiCAS feedback, talks to the VSL
node over MQTT, and serves the dashboard and API. Once listening it prints where the dashboard,
the 3D view and the API are. Stop it with Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
from typing import TYPE_CHECKING

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config

if TYPE_CHECKING:
    from groundstation.app import GroundStation
    from groundstation.core.config import Config

HELP = "run the ground station (MAVLink + VSL + LiCAS + dashboard)"
NAMES = ["vehicle", "mavlink", "mavlink_out", "leader", "licas", "licas_feedback", "licas_keepalive",
         "mqtt", "http", "viser", "token_file", "record"]
EPILOG = """\
examples:
  groundstation run                                   against `groundstation sim` on this machine
  groundstation run --mavlink /dev/ttyACM0,115200 --mqtt mqtt://192.168.1.10:1883 \\
      --http 0.0.0.0:8000 --token-file ~/.gs-token --record recordings/
                                                      a real aircraft, dashboard on the LAN
  groundstation run --mavlink-out udpout:127.0.0.1:14551
                                                      QGroundControl beside it (UDP link on 14551)
  groundstation run --mavlink serial:///dev/ttyUSB0:57600 --mavlink udpin://0.0.0.0:14560 --sysid 253
                                                      a radio plus an LTE link to one aircraft (MAVSDK's
                                                      URLs), our GCS system id 253
  groundstation run --foxglove 127.0.0.1:8765         Foxglove/Lichtblick live on ws://127.0.0.1:8765

every flag can also be set in --config FILE or as GROUNDSTATION_<NAME> (docs/configuration.md).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_flag(p)
    add_endpoint_flags(p, NAMES)
    p.add_argument("--mocap-to-autopilot", action="store_true", default=None,
                   help="forward the motion-capture UAV pose to ArduPilot as VISION_POSITION_ESTIMATE")
    p.add_argument("--foxglove", default=None, metavar="HOST:PORT",
                   help="also serve the recording's channels live to Foxglove/Lichtblick on ws://HOST:PORT "
                        "(needs the foxglove extra; [foxglove] live in the config file)")


def print_urls(gs: GroundStation, config: Config, title: str) -> None:
    """Where the operator goes: the dashboard, the 3D view, the API (as `demo` prints them)."""
    print(title, flush=True)
    base = gs.urls.get("dashboard")
    print(f"  dashboard  {base}", flush=True)
    if "viser" in gs.urls:
        print(f"  3D view    {gs.urls['viser']}", flush=True)
    print(f"  API        {base}docs  (state: {gs.urls.get('api')})", flush=True)
    if "teleop_commands" in gs.urls:
        print(f"  arms stop  {gs.urls['teleop_commands']}  (the relay's own e-stop/enable/disable port)", flush=True)
    if "foxglove" in gs.urls:
        print(f"  Foxglove   {gs.urls['foxglove']}", flush=True)
    if "mqtt" in gs.urls:  # the embedded broker (its port picked when asked for port 0)
        print(f"  MQTT       {gs.urls['mqtt']}  (the embedded broker)", flush=True)
    if config.record:
        print(f"  recording  {config.record}", flush=True)
    print("Ctrl-C to stop.", flush=True)


async def serve(config: Config) -> int:
    from groundstation.app import GroundStation

    gs = GroundStation(config)
    await gs.run_until_signal(lambda: print_urls(
        gs, config, f"groundstation run: vehicle {config.vehicle}, MAVLink {config.mavlink}"))
    return 0


def main(args: argparse.Namespace) -> int:
    config = load_config(args, NAMES, {"mocap_to_autopilot": args.mocap_to_autopilot})
    if args.foxglove:
        config.sections.setdefault("foxglove", {})["live"] = args.foxglove
    return asyncio.run(serve(config))
