"""Everything in one command: the simulated aircraft, the ground station and an embedded MQTT
broker, on the default ports. Open the printed dashboard URL; Ctrl-C ends all of it.

The simulator runs as its own process (`groundstation sim`, as the aircraft is its own
machine), so its physics never sits in the ground station's teleop path.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import subprocess
import sys
import threading
import time
from typing import TYPE_CHECKING

from groundstation.commands.common import add_config_flag, add_endpoint_flags, load_config

if TYPE_CHECKING:
    from groundstation.app import GroundStation
    from groundstation.core.config import Config
    from sim.world import SimSettings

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
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop by itself after S seconds (for scripts and tests)")


def _peer(addr: str) -> str:
    """The address a local peer sends to for a socket bound to `addr`."""
    from devices.urls import peer_address

    host, port = peer_address(addr)
    return f"{host}:{port}"


def sim_options(config: Config, args: argparse.Namespace) -> SimSettings:
    from devices.urls import mqtt_client_urls, parse_mavlink_url
    from sim.world import SimSettings

    ep = parse_mavlink_url(config.mavlink)
    if ep.kind == "udpin":
        sim_mavlink = "udpout:" + _peer(f"{ep.host}:{ep.port}")
    elif ep.kind == "tcpin":
        sim_mavlink = "tcp:" + _peer(f"{ep.host}:{ep.port}")
    else:
        raise SystemExit(f"demo: --mavlink {config.mavlink} is not a listening address (udpin:HOST:PORT)")
    return SimSettings(
        vehicle=config.vehicle,
        mavlink=sim_mavlink,
        licas=config.licas,
        licas_keepalive=config.licas_keepalive,
        licas_feedback=_peer(config.licas_feedback),
        leader=_peer(config.leader) if args.leader_sim == "on" else "none",
        mqtt=mqtt_client_urls(config.mqtt),
        payload_kg=args.payload_kg,
        start=args.start,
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
                "--start", o.start]

    def start(self, timeout_s: float = 30.0) -> None:
        """Start it and wait for its ready line; SystemExit with its output if it fails."""
        self.proc = subprocess.Popen(self.argv(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)  # our Ctrl-C stops it through stop()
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
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(1.0)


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
    sim = SimProcess(sim_options(config, args))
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


def main(args: argparse.Namespace) -> int:
    config = load_config(args, NAMES, {"mocap_to_autopilot": args.mocap_to_autopilot})
    return asyncio.run(run_demo(config, args))
