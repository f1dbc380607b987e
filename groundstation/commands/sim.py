"""Run the simulated aircraft: an ArduPilot Copter carrying the VSL and the LiCAS arms.

Live (default): the paper's coupled dynamics in real time behind real protocols: MAVLink to the
ground station (udpout:127.0.0.1:14550), the LiCAS control program (23000/22000, feedback to
24003), the simulated VSL Arduino with the real VSL node on MQTT, a simulated AC1 leader sending
to 25000 (`--leader none` turns it off), a simulated OptiTrack on MQTT. Start `groundstation run`
beside it, or use `groundstation demo` for both in one command. It needs an MQTT broker (the
demo's embedded one, or mosquitto): `--mqtt mqtt://HOST:PORT`.

With `--autopilot sitl --sitl PATH` the real ArduCopter (ArduPilot's SITL build, the user's own
binary; default from the environment variable GROUNDSTATION_SITL) flies the same physics through
its JSON backend: the aircraft starts landed and disarmed, and the MAVLink the ground station
sees is ArduCopter's own (sim/sitl_backend.py, sim/sitl_copter.parm).

Headless (`--headless`): no sockets, as fast as the machine allows, writing a CSV trace:

  groundstation sim --headless --scenario paper --sigma 1 --duration 10 --trace rigid.csv
  groundstation sim --headless --scenario impacts --duration 60 --trace impacts.csv
"""

from __future__ import annotations

import argparse
import asyncio
import signal
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.sim.world import SimSettings

HELP = "run the simulated aircraft (live, or --headless scenarios writing CSV traces)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.sim.scenarios import add_headless_arguments

    p.add_argument("--config", metavar="FILE", help="TOML config file (its [sim] table); flags win")
    live = p.add_argument_group("live simulation endpoints (the other end of `groundstation run`)")
    live.add_argument("--vehicle", default=None, help="vehicle id (default uav1)")
    live.add_argument("--mavlink", default=None, action="append", metavar="URL",
                      help="autopilot MAVLink connection (default udpout:127.0.0.1:14550); repeatable: "
                           "more links to the ground station, each carrying every frame")
    live.add_argument("--sysid", type=int, default=None, metavar="N",
                      help="the autopilot's MAVLink system id (default 1; one per aircraft)")
    live.add_argument("--mavlink-signing-key", default=None, metavar="FILE",
                      help="MAVLink 2 signing key file, as the ground station's (sign, drop unsigned)")
    live.add_argument("--licas", default=None, metavar="HOST:PORT",
                      help="LiCAS control program reference port to listen on (default 127.0.0.1:23000)")
    live.add_argument("--licas-keepalive", default=None, metavar="HOST:PORT",
                      help="LiCAS op-code/keep-alive port to listen on (default 127.0.0.1:22000)")
    live.add_argument("--licas-feedback", default=None, metavar="HOST:PORT",
                      help="where LiCAS feedback is sent (default 127.0.0.1:24003)")
    live.add_argument("--leader", default=None, metavar="HOST:PORT|none",
                      help="where the simulated AC1 leader sends (default 127.0.0.1:25000; none: off)")
    live.add_argument("--leader-csv", default=None, metavar="FILE",
                      help="replay leader joints from a CSV (t,qL1..qL4,qR1..qR4) instead of motions")
    live.add_argument("--mqtt", default=None, metavar="URL",
                      help="broker for the VSL node, OptiTrack and scenario control "
                           "(default mqtt://127.0.0.1:1883)")
    live.add_argument("--start", choices=["air", "ground"], default=None,
                      help="air: armed, hovering at 2 m in POSHOLD (default); ground: landed, disarmed")
    live.add_argument("--no-mocap-noise", action="store_true", help="exact OptiTrack poses")
    live.add_argument("--autopilot", choices=["sim", "sitl"], default=None,
                      help="sim: our ArduPilot emulation (default); sitl: the real ArduCopter SITL "
                           "flies the model (starts on the ground)")
    live.add_argument("--sitl", default=None, metavar="PATH",
                      help="the arducopter SITL binary (default: $GROUNDSTATION_SITL)")
    live.add_argument("--sitl-instance", type=int, default=None, metavar="N",
                      help="SITL instance number: its ports are offset by 10 x N (default 0)")
    live.add_argument("--sitl-speedup", type=float, default=None, metavar="X",
                      help="run SITL and the physics X times faster than real time (default 1)")
    live.add_argument("--no-mocap-dropouts", action="store_true", help="no OptiTrack dropouts")
    live.add_argument("--battery-start", type=float, default=None, metavar="PCT",
                      help="battery charge at start, %% (default 100; e.g. 25 to try the battery alarms)")
    add_headless_arguments(p)


def options_from_args(args: argparse.Namespace) -> SimSettings:
    from groundstation.core import config as cfgmod
    from groundstation.sim.world import SimSettings

    file_cfg = cfgmod.load(args.config, env={}) if args.config else None
    table = dict(file_cfg.sections.get("sim", {})) if file_cfg else {}
    opts = cfgmod.build_dataclass(SimSettings, table, where="[sim]")
    links = getattr(args, "mavlink", None)
    if isinstance(links, list):  # a repeated --mavlink: the first link, then the others
        args.mavlink, opts.mavlink_extra = links[0], list(links[1:])
    for name in ("vehicle", "mavlink", "mavlink_signing_key", "licas", "licas_keepalive", "licas_feedback", "leader",
                 "leader_csv", "mqtt", "start", "sysid", "autopilot", "sitl", "sitl_instance",
                 "sitl_speedup"):
        value = getattr(args, name, None)
        if value is not None:
            setattr(opts, name, value)
    if not 1 <= int(opts.sysid) <= 255:
        raise cfgmod.ConfigError(f"sysid: {opts.sysid} is not a MAVLink system id (1 to 255)")
    if opts.autopilot == "sitl":
        import os

        opts.sitl = opts.sitl or os.environ.get("GROUNDSTATION_SITL") or None
        if not opts.sitl:
            raise SystemExit("sim: --autopilot sitl needs the ArduCopter SITL binary: --sitl PATH "
                             "(or GROUNDSTATION_SITL)")
        if not 0 <= opts.sitl_instance <= 99 or not opts.sitl_speedup > 0:
            raise SystemExit("sim: --sitl-instance must be 0..99 and --sitl-speedup positive")
    if getattr(args, "payload_kg", None) is not None:
        opts.payload_kg = float(args.payload_kg)
    if getattr(args, "battery_start", None) is not None:
        if not 0.0 <= args.battery_start <= 100.0:
            raise SystemExit(f"sim: --battery-start {args.battery_start:g} must be 0..100 (%)")
        opts.battery_start_pct = float(args.battery_start)
    if args.no_mocap_noise:
        opts.mocap_noise = False
    if args.no_mocap_dropouts:
        opts.mocap_dropouts = False
    if opts.mqtt.startswith("embedded"):
        from groundstation.devices.urls import mqtt_client_urls

        opts.mqtt = mqtt_client_urls(opts.mqtt)
    cfgmod.check_mavlink_url(opts.mavlink, "mavlink")
    for i, url in enumerate(opts.mavlink_extra):
        cfgmod.check_mavlink_url(url, f"mavlink[{i + 1}]")
    if opts.mavlink_extra and opts.autopilot == "sitl":
        raise SystemExit("sim: --autopilot sitl takes one --mavlink (SITL's own --serial1 gives a second link)")
    cfgmod.check_mqtt_url(opts.mqtt, "mqtt")
    for name in ("licas", "licas_keepalive", "licas_feedback"):
        cfgmod.split_hostport(getattr(opts, name), name)
    if opts.leader != "none":
        cfgmod.split_hostport(opts.leader, "leader")
    return opts


async def run_live(opts: SimSettings) -> None:
    from groundstation.sim.world import SimWorld

    try:
        world = SimWorld(opts)
    except ValueError as exc:
        raise SystemExit(f"sim: {exc}") from None
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, world.request_stop)
    try:
        await world.start()
    except (ValueError, OSError) as exc:  # a SITL binary or parameter file missing, a bad --mavlink
        await world.stop()
        raise SystemExit(f"sim: {exc}") from None
    try:
        pilot = f" (ArduCopter SITL {opts.sitl}, x{opts.sitl_speedup:g})" if opts.autopilot == "sitl" else ""
        print(f"simulated aircraft {opts.vehicle}: MAVLink {opts.mavlink}{pilot}, LiCAS {opts.licas}, "
              f"leader -> {opts.leader}, MQTT {opts.mqtt}; Ctrl-C to stop", flush=True)
        await world.wait()
    finally:
        await world.stop()


def main(args: argparse.Namespace) -> int:
    if args.headless:
        from groundstation.sim.scenarios import run_headless

        return int(run_headless(args) or 0)
    asyncio.run(run_live(options_from_args(args)))
    return 0
