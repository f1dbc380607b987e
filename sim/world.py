"""The simulated aircraft, whole: dynamics, MAVLink autopilot, VSL hardware + the real VSL node,
LiCAS control program, AC1 leader, OptiTrack, scenario control; `groundstation sim` runs it.

The physics steps in real time at `physics_hz` on this loop; every device speaks its real wire
protocol on real sockets, so the ground station cannot tell it from the aircraft. Each part can
be switched off, and every endpoint moved, for tests (`SimSettings`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from dataclasses import dataclass, field
from typing import Any

from groundstation.devices.urls import split_hostport
from groundstation.sim.dynamics import FullModel

log = logging.getLogger(__name__)


@dataclass
class SimSettings:
    """Where the simulated aircraft's devices listen and talk (the defaults of docs/interfaces.md).

    Args:
        vehicle: vehicle id (MQTT topics).
        mavlink: the autopilot's MAVLink connection string (to the ground station).
        mavlink_extra: more links to the ground station (a repeated `--mavlink`): every frame
            goes out on each, the same bytes, and commands are taken from any of them.
        licas: where the LiCAS control program listens for references (HOST:PORT).
        licas_keepalive: where it listens for op-codes and the keep-alive.
        licas_feedback: where it sends feedback.
        leader: where the simulated AC1 leader sends, or "none".
        mqtt: the broker of the VSL node, the OptiTrack and scenario control, or "none".
        payload_kg: mass at the tip: 0, 2 (plate or LiCAS).
        start: "air" (armed, hovering at 2 m in POSHOLD) or "ground" (landed, disarmed).
        mocap_noise, mocap_dropouts: realism of the simulated OptiTrack.
        mavlink_signing_key: a MAVLink 2 signing key file (as the ground station's), "" = unsigned.
        sysid: the autopilot's MAVLink system id (one per aircraft when several fly).
        battery_start_pct: the battery's charge at start, % (a low one tries the battery alarms).
        autopilot: "sim" (our ArduPilot emulation, sim/aircraft.py) or "sitl" (the real
            ArduCopter SITL at `sitl` flies the model through its JSON backend,
            sim/sitl_backend.py; the aircraft starts on the ground and the MAVLink is SITL's).
        sitl: path of the `arducopter` SITL binary (autopilot "sitl").
        sitl_instance, sitl_speedup, sitl_rate_hz: its instance number (ports), clock speed-up
            and physics frame rate (>= 720 Hz: ArduCopter checks the gyro rate against its loop).
        sitl_params: more parameter files applied after sim/sitl_copter.parm.
    """

    vehicle: str = "uav1"
    mavlink: str = "udpout:127.0.0.1:14550"
    mavlink_extra: list[str] = field(default_factory=list)
    licas: str = "127.0.0.1:23000"
    licas_keepalive: str = "127.0.0.1:22000"
    licas_feedback: str = "127.0.0.1:24003"
    leader: str = "127.0.0.1:25000"
    leader_rate_hz: float = 100.0
    leader_csv: str | None = None
    mqtt: str = "mqtt://127.0.0.1:1883"
    payload_kg: float = 2.0
    mavlink_signing_key: str = ""
    sysid: int = 1
    start: str = "air"
    physics_hz: float = 400.0
    mocap: bool = True
    mocap_rate_hz: float = 100.0
    mocap_noise: bool = True
    mocap_dropouts: bool = True
    licas_sim: bool = True
    seed: int = 0
    vsl_calibration: dict[str, Any] = field(default_factory=dict)
    battery_start_pct: float = 100.0
    autopilot: str = "sim"
    sitl: str | None = None
    sitl_instance: int = 0
    sitl_speedup: float = 1.0
    sitl_rate_hz: int = 800
    sitl_params: list[str] = field(default_factory=list)


class SimWorld:
    """All simulated devices around one `FullModel`.

    Use as `async with SimWorld(opts) as world: await world.wait()` or `await world.run()`.
    """

    def __init__(self, opts: SimSettings | None = None) -> None:
        self.opts = opts or SimSettings()
        if self.opts.autopilot not in ("sim", "sitl"):
            raise ValueError(f"autopilot must be 'sim' or 'sitl', got {self.opts.autopilot!r}")
        start = "ground" if self.opts.autopilot == "sitl" else self.opts.start
        self.model = FullModel(payload_kg=self.opts.payload_kg, start=start)
        self.sitl: Any = None  # the SITL process and its JSON backend (autopilot "sitl")
        self.sitl_backend: Any = None
        self.parts: dict[str, Any] = {}
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self.steps = 0
        self.overruns = 0

    # ------------------------------------------------------------------ life cycle

    async def start(self) -> None:
        o = self.opts
        from groundstation.sim.aircraft import AircraftEndpoint

        key = None
        if o.mavlink_signing_key:
            from groundstation.devices.mavlink.link import load_signing_key

            key = load_signing_key(o.mavlink_signing_key)
        if o.autopilot == "sim":
            self.parts["aircraft"] = AircraftEndpoint(self.model, url=o.mavlink, sysid=o.sysid, signing_key=key,
                                                       battery_start=o.battery_start_pct / 100.0,
                                                       extra_urls=o.mavlink_extra)
        if o.mqtt != "none":
            from groundstation.devices.vsl.node import VslNode
            from groundstation.sim.vsl_hardware import VslHardware

            hw = VslHardware(tension_n=self.model.link_tension_n)
            self.parts["vsl_hardware"] = hw
            serial_url = await hw.start()
            self.parts["vsl_node"] = VslNode(serial_url=serial_url, mqtt_url=o.mqtt, vehicle=o.vehicle,
                                             **o.vsl_calibration)
            if o.mocap:
                from groundstation.sim.mocap import MocapSim

                self.parts["mocap"] = MocapSim(
                    self.model, o.mqtt, vehicle=o.vehicle, rate_hz=o.mocap_rate_hz,
                    noise=o.mocap_noise, dropouts=o.mocap_dropouts, seed=o.seed,
                )
            from groundstation.sim.control import SimControl

            self.parts["control"] = SimControl(self.model, o.mqtt, vehicle=o.vehicle)
        if o.licas_sim:
            from groundstation.sim.licas import LicasSim

            self.parts["licas"] = LicasSim(
                ref_addr=split_hostport(o.licas), opcode_addr=split_hostport(o.licas_keepalive),
                feedback_to=split_hostport(o.licas_feedback),
            )
        if o.leader != "none":
            from groundstation.sim.leader import LeaderSim

            self.parts["leader"] = LeaderSim(to=split_hostport(o.leader), rate_hz=o.leader_rate_hz,
                                             csv_path=o.leader_csv)
        for name, part in self.parts.items():
            if name == "vsl_hardware":
                continue
            await part.start()
            log.info("sim: %s started", name)
        if o.autopilot == "sitl":
            await self._start_sitl()
        else:
            self._tasks.append(asyncio.get_running_loop().create_task(self._physics(), name="sim.physics"))

    async def stop(self) -> None:
        self._stop.set()
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.sitl is not None:
            await asyncio.get_running_loop().run_in_executor(None, self.sitl.stop)
            self.sitl = None
        if self.sitl_backend is not None:
            await self.sitl_backend.stop()
        for name, part in reversed(list(self.parts.items())):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(part.stop(), 1.0)
            log.debug("sim: %s stopped", name)

    async def __aenter__(self) -> SimWorld:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def wait(self) -> None:
        await self._stop.wait()

    def request_stop(self) -> None:
        self._stop.set()

    async def run(self) -> None:
        async with self:
            await self.wait()

    # ------------------------------------------------------------------ the real autopilot

    async def _start_sitl(self) -> None:
        """ArduCopter SITL flying the model: the JSON backend first (SITL waits for it), then SITL
        with its MAVLink sent where our own endpoint would have sent it."""
        from pathlib import Path

        from groundstation.sim.sitl import SitlProcess, json_port, rc_port
        from groundstation.sim.sitl_backend import SitlBackend

        o = self.opts
        if not o.sitl:
            raise ValueError("autopilot 'sitl' needs the ArduCopter SITL binary: --sitl PATH")
        scheme, _, rest = o.mavlink.partition(":")
        host, _, port = rest.rpartition(":")
        if scheme != "udpout" or host not in ("127.0.0.1", "localhost") or not port.isdigit():
            raise ValueError(f"autopilot 'sitl': --mavlink must be udpout:127.0.0.1:PORT, got {o.mavlink!r}")
        backend = SitlBackend(self.model, json_port(o.sitl_instance), speedup=0.0, before_step=self._devices_step,
                              rc_port=rc_port(o.sitl_instance))
        await backend.start()
        self.sitl_backend = backend
        params = [Path(__file__).with_name("sitl_copter.parm"), *(Path(p) for p in o.sitl_params)]
        self.sitl = SitlProcess(o.sitl, o.sitl_instance, int(port), model="JSON:127.0.0.1",
                                speedup=o.sitl_speedup, defaults=params,
                                extra=["--rate", str(int(o.sitl_rate_hz))]).start()
        log.info("sim: ArduCopter SITL (instance %d, x%g) flies the model", o.sitl_instance, o.sitl_speedup)

    def _devices_step(self, dt: float) -> None:
        """The devices the model reads, stepped with it (what `_physics` does per step)."""
        hw = self.parts.get("vsl_hardware")
        if hw is not None:
            hw.step(dt)
            self.model.sigma = hw.sigma
        licas = self.parts.get("licas")
        if licas is not None and self.steps % 4 == 0:  # the arms move slowly: 200 Hz at 800 Hz frames
            self.model.payload_com_offset = licas.com_offset()
        self.steps += 1

    # ------------------------------------------------------------------ physics

    async def _physics(self) -> None:
        """Step the model in real time; the devices read it between steps."""
        dt = 1.0 / self.opts.physics_hz
        batch = 2  # two physics steps per loop wake-up: 200 Hz wake-ups at 400 Hz physics
        period = dt * batch
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        hw = self.parts.get("vsl_hardware")
        licas = self.parts.get("licas")
        aircraft = self.parts["aircraft"]
        while True:
            for _ in range(batch):
                if hw is not None:
                    hw.step(dt)
                    self.model.sigma = hw.sigma
                if licas is not None:
                    self.model.payload_com_offset = licas.com_offset()
                self.model.step(dt)
                self.steps += 1
            aircraft.tick(time.monotonic())
            next_t += period
            delay = next_t - loop.time()
            if delay < -0.1:  # fell far behind (machine busy): do not try to catch up in a burst
                self.overruns += 1
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))
