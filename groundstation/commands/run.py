"""Run the ground station against an aircraft (real or `groundstation sim`).

It listens for the autopilot's MAVLink, the AC1 leader and LiCAS feedback, talks to the VSL
node over MQTT, and serves the dashboard and API. Stop it with Ctrl-C.
"""

from __future__ import annotations

import argparse

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config

HELP = "run the ground station (MAVLink + VSL + LiCAS + dashboard)"
NAMES = ["vehicle", "mavlink", "mavlink_out", "leader", "licas", "licas_feedback", "licas_keepalive",
         "mqtt", "http", "viser", "token_file", "record"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_flag(p)
    add_endpoint_flags(p, NAMES)
    p.add_argument("--mocap-to-autopilot", action="store_true", default=None,
                   help="forward the motion-capture UAV pose to ArduPilot as VISION_POSITION_ESTIMATE")


def main(args: argparse.Namespace) -> int:
    from groundstation.app import run

    config = load_config(args, NAMES, {"mocap_to_autopilot": args.mocap_to_autopilot})
    return run(config)
