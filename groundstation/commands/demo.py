"""Everything in one command: the simulated aircraft, the ground station and an embedded MQTT
broker, on the default ports. Open the printed dashboard URL; Ctrl-C ends all of it.

The simulator runs as its own process (`groundstation sim`, as the aircraft is its own
machine), so its physics never sits in the ground station's teleop path. With `--autopilot sitl
--sitl PATH` the real ArduCopter SITL flies the simulator's physics (`groundstation sim
--autopilot sitl`): the aircraft waits on the ground; take off with `POST /api/vehicle/takeoff`.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import functools
import logging
import signal
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config
from groundstation.core.config import Config, ConfigError

if TYPE_CHECKING:
    from groundstation.app import GroundStation
    from groundstation.sim.world import SimSettings

HELP = "simulated aircraft + ground station + embedded broker, one command"
NAMES = ["vehicle", "mavlink", "mavlink_out", "leader", "licas", "licas_feedback", "licas_keepalive",
         "mqtt", "http", "viser", "token_file", "record"]

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_flag(p)
    add_endpoint_flags(p, NAMES)
    p.add_argument("--payload-kg", type=float, default=2.0, help="mass at the VSL tip (default 2: LiCAS)")
    p.add_argument("--start", choices=["air", "ground"], default="air",
                   help="air: hovering at 2 m in POSHOLD (default); ground: landed, disarmed")
    p.add_argument("--leader-sim", choices=["on", "off"], default="on",
                   help="the simulated AC1 leader (off: use the dashboard's virtual leader)")
    p.add_argument("--teleop", choices=["on", "off"], default="on",
                   help="enable teleoperation once the arms report (default on, so the arms follow "
                        "the simulated leader; off: start disabled as `run` always does)")
    p.add_argument("--mocap-to-autopilot", action="store_true", default=None,
                   help="forward the simulated OptiTrack's UAV pose to the autopilot")
    p.add_argument("--vehicles", type=int, default=1, metavar="N",
                   help="fly N simulated aircraft (uav1..uavN), each with its own ground station, VSL "
                        "node, LiCAS and leader, on one broker, plus a read-only fleet view. Aircraft k "
                        "gets MAVLink system id k and the flags' ports shifted: HTTP and viser by k-1, "
                        "MAVLink by 10(k-1), leader and LiCAS by 100(k-1) (default 1)")
    p.add_argument("--fleet-http", default="127.0.0.1:8100", metavar="HOST:PORT",
                   help="with --vehicles N > 1: where the fleet view listens (default 127.0.0.1:8100)")
    p.add_argument("--battery-start", type=float, default=100.0, metavar="PCT",
                   help="the simulated battery's charge at start, %% (e.g. 25 to try the battery alarms)")
    p.add_argument("--autopilot", choices=["sim", "sitl"], default="sim",
                   help="sim: our ArduPilot emulation (default); sitl: the real ArduCopter SITL flies "
                        "the simulator's physics (starts on the ground)")
    p.add_argument("--sitl", default=None, metavar="PATH",
                   help="the arducopter SITL binary (default: $GROUNDSTATION_SITL)")
    p.add_argument("--sitl-instance", type=int, default=0, metavar="N",
                   help="SITL instance number: its ports are offset by 10 x N (default 0)")
    p.add_argument("--sitl-speedup", type=float, default=1.0, metavar="X",
                   help="SITL and the physics X times faster than real time (default 1)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop by itself after S seconds (for scripts and tests)")


def _peer(addr: str) -> str:
    """The address a local peer sends to for a socket bound to `addr`."""
    from groundstation.devices.urls import peer_address

    host, port = peer_address(addr)
    return f"{host}:{port}"


def sim_options(config: Config, args: argparse.Namespace) -> SimSettings:
    from groundstation.devices.urls import mqtt_client_urls, parse_mavlink_url
    from groundstation.sim.world import SimSettings

    def sim_end(url: str) -> str:
        """The simulated aircraft's end of a ground-station link that listens."""
        ep = parse_mavlink_url(url)
        if ep.kind == "udpin":
            return "udpout:" + _peer(f"{ep.host}:{ep.port}")
        if ep.kind == "tcpin":
            return "tcp:" + _peer(f"{ep.host}:{ep.port}")
        raise SystemExit(f"demo: --mavlink {url} is not a listening address (udpin:HOST:PORT)")

    return SimSettings(
        vehicle=config.vehicle,
        mavlink=sim_end(config.mavlink),
        # a repeated --mavlink: the aircraft sends every frame on each link (a radio plus LTE)
        mavlink_extra=[sim_end(u) for u in config.mavlink_extra],
        licas=config.licas,
        licas_keepalive=config.licas_keepalive,
        licas_feedback=_peer(config.licas_feedback),
        leader=_peer(config.leader) if args.leader_sim == "on" else "none",
        mqtt=mqtt_client_urls(config.mqtt),
        payload_kg=args.payload_kg,
        start=args.start,
        mavlink_signing_key=getattr(args, "mavlink_signing_key", None) or "",
        battery_start_pct=float(getattr(args, "battery_start", 100.0)),
        autopilot=getattr(args, "autopilot", "sim"),
        sitl=getattr(args, "sitl", None),
        sitl_speedup=getattr(args, "sitl_speedup", 1.0),
        sitl_instance=getattr(args, "sitl_instance", 0),
    )


class SimProcess:
    """The simulator as its own process (`groundstation sim`), as the aircraft is its own machine.

    A process rather than a thread: the simulator's physics, MQTT clients and device loops do
    not share a GIL with the ground station's teleop relay, and the two use both cores.
    """

    READY = "simulated aircraft"

    def __init__(self, opts: SimSettings) -> None:
        self.opts = opts
        self.proc: subprocess.Popen[str] | None = None

    def argv(self) -> list[str]:
        o = self.opts
        return [sys.executable, "-m", "groundstation", "sim", "--vehicle", o.vehicle, "--mavlink", o.mavlink,
                "--licas", o.licas, "--licas-keepalive", o.licas_keepalive, "--licas-feedback",
                o.licas_feedback, "--leader", o.leader, "--mqtt", o.mqtt, "--payload-kg", str(o.payload_kg),
                "--start", o.start, "--sysid", str(o.sysid), "--battery-start", f"{o.battery_start_pct:g}",
                *[a for url in o.mavlink_extra for a in ("--mavlink", url)]] + (
                    ["--mavlink-signing-key", o.mavlink_signing_key] if o.mavlink_signing_key else []) + self.sitl_argv()

    def sitl_argv(self) -> list[str]:
        o = self.opts
        if o.autopilot != "sitl":
            return []
        return ["--autopilot", "sitl", "--sitl-speedup", f"{o.sitl_speedup:g}", "--sitl-instance",
                str(o.sitl_instance)] + (["--sitl", o.sitl] if o.sitl else [])

    def start(self, timeout_s: float = 30.0) -> None:
        """Start it and wait for its ready line; SystemExit with its output if it fails."""
        from groundstation.devices.process import start_process

        # its own session (our Ctrl-C reaches it through stop()), but it dies with us: a killed
        # demo leaves no simulator holding the LiCAS ports
        self.proc = start_process(self.argv(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  start_new_session=True)
        lines: list[str] = []
        deadline = time.monotonic() + timeout_s
        assert self.proc.stdout is not None
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith(self.READY):
                threading.Thread(target=self._pump, name="sim-log", daemon=True).start()
                return
        self.stop()
        raise SystemExit("demo: the simulator failed to start:\n" + "".join(lines[-20:]))

    def _pump(self) -> None:
        """Pass the simulator's log on, prefixed, so one terminal shows both."""
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            sys.stderr.write("[sim] " + line)

    def stop(self, timeout_s: float = 3.0) -> None:
        from groundstation.devices.process import stop_process

        stop_process(self.proc, timeout_s, kill_wait_s=1.0)


async def _enable_teleop(gs: GroundStation, timeout_s: float = 20.0) -> None:
    """Enable teleoperation once the follower reports and the leader streams (demo only)."""
    from groundstation.core.messages import TeleopCommand

    deadline = asyncio.get_running_loop().time() + timeout_s
    while asyncio.get_running_loop().time() < deadline:
        if gs.bus.latest("licas/feedback") is not None and gs.bus.latest("teleop/leader") is not None:
            result = await gs.bus.request("cmd/teleop", TeleopCommand("enable", source="demo"))
            if result.ok:
                log.info("demo: teleoperation enabled: the arms align to the simulated leader")
                return
            log.info("demo: teleop not enabled yet: %s", result.detail)
        await asyncio.sleep(0.5)
    log.warning("demo: teleoperation left disabled: no LiCAS feedback or leader within %.0f s", timeout_s)


async def run_demo(config: Config, args: argparse.Namespace) -> int:
    from groundstation.app import GroundStation

    gs = GroundStation(config)
    await gs.start()  # starts the embedded broker first: the simulator's VSL node needs it
    # the broker's own address once it listens (`embedded://HOST:0` picked its port)
    sim = SimProcess(sim_options(dataclasses.replace(config, mqtt=gs.urls.get("mqtt") or config.mqtt), args))
    try:
        await asyncio.get_running_loop().run_in_executor(None, sim.start)
    except SystemExit:
        await gs.stop()
        raise
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, gs.stopping.set)
    if args.teleop == "on" and args.leader_sim == "on":
        gs.supervisor.start("demo.teleop", lambda: _enable_teleop(gs), restart=False)
    print("groundstation demo: simulated aircraft, ground station and embedded MQTT broker running", flush=True)
    print(f"  dashboard  {gs.urls.get('dashboard')}", flush=True)
    if "viser" in gs.urls:
        print(f"  3D view    {gs.urls['viser']}", flush=True)
    print(f"  API        {gs.urls.get('dashboard')}docs", flush=True)
    if "teleop_commands" in gs.urls:
        print(f"  arms stop  {gs.urls['teleop_commands']}  (the relay's own e-stop/enable/disable port)", flush=True)
    if config.record:
        print(f"  recording  {config.record}", flush=True)
    print("Ctrl-C to stop.", flush=True)
    try:
        if args.duration is not None:
            try:
                await asyncio.wait_for(gs.stopping.wait(), args.duration)
            except TimeoutError:
                pass
        else:
            await gs.stopping.wait()
    finally:
        await loop.run_in_executor(None, sim.stop)
        await gs.stop()
    print("groundstation demo: stopped", flush=True)
    return 0


# ------------------------------------------------------------------ several aircraft

PORT_STRIDE = {"http": 1, "viser": 1, "mavlink": 10, "leader": 100, "licas": 100, "licas_feedback": 100,
               "licas_keepalive": 100}


def _shift(addr: str, by: int) -> str:
    """`HOST:PORT` with the port moved by `by` (port 0, "any free", stays 0)."""
    host, _, port = addr.rpartition(":")
    p = int(port)
    return f"{host}:{p + by if p else 0}"


def vehicle_id(base: str, k: int) -> str:
    """Aircraft k's id from the first one's: uav1 -> uav2, ..., lab -> lab2."""
    stem = base.rstrip("0123456789")
    return f"{stem}{k}" if stem != base or k > 1 else base


def vehicle_config(base: Config, k: int, broker: str) -> Config:
    """The ground-station config of aircraft k (1-based): its id, its ports, the shared broker."""
    if k == 1:
        return dataclasses.replace(base, vehicle=vehicle_id(base.vehicle, 1))
    d = k - 1
    kind, _, addr = base.mavlink.partition(":")
    record = base.record
    if record and record.endswith(".mcap"):
        record = f"{record[:-5]}-{vehicle_id(base.vehicle, k)}.mcap"
    return dataclasses.replace(
        base, vehicle=vehicle_id(base.vehicle, k), mqtt=broker, record=record,
        mavlink=f"{kind}:{_shift(addr, PORT_STRIDE['mavlink'] * d)}",
        mavlink_out=[],  # another GCS (QGC) follows the first aircraft only
        mavlink_extra=[],  # the further links (a repeated --mavlink) are the first aircraft's
        http=_shift(base.http, PORT_STRIDE["http"] * d), viser=_shift(base.viser, PORT_STRIDE["viser"] * d),
        leader=_shift(base.leader, PORT_STRIDE["leader"] * d), licas=_shift(base.licas, PORT_STRIDE["licas"] * d),
        licas_feedback=_shift(base.licas_feedback, PORT_STRIDE["licas_feedback"] * d),
        licas_keepalive=_shift(base.licas_keepalive, PORT_STRIDE["licas_keepalive"] * d))


async def run_fleet_demo(config: Config, args: argparse.Namespace) -> int:
    """N aircraft, N ground stations (one per operator, own ports), one broker, a fleet view."""
    from groundstation.app import GroundStation
    from groundstation.devices.urls import mqtt_client_urls

    n = args.vehicles
    loop = asyncio.get_running_loop()
    stations: list[GroundStation] = []
    sims: list[SimProcess] = []
    stopping = asyncio.Event()
    try:
        first = GroundStation(vehicle_config(config, 1, config.mqtt))
        await first.start()  # the embedded broker, if it is ours, starts with it
        stations.append(first)
        broker = first.urls.get("mqtt") or config.mqtt
        broker = mqtt_client_urls(broker)
        for k in range(2, n + 1):
            gs = GroundStation(vehicle_config(config, k, broker))
            await gs.start()
            stations.append(gs)
        for k, gs in enumerate(stations, start=1):
            opts = sim_options(gs.config, args)
            opts.sysid = k
            opts.mqtt = broker
            opts.sitl_instance += k - 1  # SITL's own ports, one instance per aircraft
            sim = SimProcess(opts)
            await loop.run_in_executor(None, sim.start)
            sims.append(sim)
            if args.teleop == "on" and args.leader_sim == "on":
                gs.supervisor.start("demo.teleop", functools.partial(_enable_teleop, gs), restart=False)
        fleet = GroundStation(Config(mqtt=broker.split(",")[0], http=args.fleet_http,
                                        sections={"fleet": {"brokers": broker}}),
                              services=["groundstation.fleet"], commands=False)
        await fleet.start()
        stations.append(fleet)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stopping.set)
        print(f"groundstation demo: {n} simulated aircraft, {n} ground stations and one MQTT broker "
              f"({broker}) running", flush=True)
        for k, gs in enumerate(stations[:n], start=1):
            print(f"  {gs.config.vehicle:<6} sysid {k}  dashboard {gs.urls.get('dashboard')}  "
                  f"3D view {gs.urls.get('viser', '-')}  leader {gs.config.leader}", flush=True)
        print(f"  fleet view (read-only)  {fleet.urls.get('dashboard')}fleet", flush=True)
        print("Ctrl-C to stop.", flush=True)
        try:
            await asyncio.wait_for(stopping.wait(), args.duration)
        except TimeoutError:
            pass
    finally:
        for sim in sims:
            await loop.run_in_executor(None, sim.stop)
        for gs in reversed(stations):
            await gs.stop()
    print("groundstation demo: stopped", flush=True)
    return 0


def main(args: argparse.Namespace) -> int:
    config = load_config(args, NAMES, {"mocap_to_autopilot": args.mocap_to_autopilot})
    if not 1 <= args.vehicles <= 9:
        raise ConfigError(f"--vehicles {args.vehicles}: fly 1 to 9 simulated aircraft")
    if args.vehicles > 1:
        return asyncio.run(run_fleet_demo(config, args))
    return asyncio.run(run_demo(config, args))
