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

from sim.dynamics import FullModel

log = logging.getLogger(__name__)


def _hostport(value: str) -> tuple[str, int]:
    host, _, port = value.rpartition(":")
    return host or "127.0.0.1", int(port)


@dataclass
class SimSettings:
    """Where the simulated aircraft's devices listen and talk (INTERFACES.md defaults).

    Args:
        vehicle: vehicle id (MQTT topics).
        mavlink: the autopilot's MAVLink connection string (to the ground station).
        licas: where the LiCAS control program listens for references (HOST:PORT).
        licas_keepalive: where it listens for op-codes and the keep-alive.
        licas_feedback: where it sends feedback.
        leader: where the simulated AC1 leader sends, or "none".
        mqtt: the broker of the VSL node, the OptiTrack and scenario control, or "none".
        payload_kg: mass at the tip: 0, 2 (plate or LiCAS).
        start: "air" (armed, hovering at 2 m in POSHOLD) or "ground" (landed, disarmed).
        mocap_noise, mocap_dropouts: realism of the simulated OptiTrack.
    """

    vehicle: str = "uav1"
    mavlink: str = "udpout:127.0.0.1:14550"
    licas: str = "127.0.0.1:23000"
    licas_keepalive: str = "127.0.0.1:22000"
    licas_feedback: str = "127.0.0.1:24003"
    leader: str = "127.0.0.1:25000"
    leader_rate_hz: float = 100.0
    leader_csv: str | None = None
    mqtt: str = "mqtt://127.0.0.1:1883"
    payload_kg: float = 2.0
    start: str = "air"
    physics_hz: float = 400.0
    mocap: bool = True
    mocap_rate_hz: float = 100.0
    mocap_noise: bool = True
    mocap_dropouts: bool = True
    licas_sim: bool = True
    seed: int = 0
    vsl_calibration: dict[str, Any] = field(default_factory=dict)


class SimWorld:
    """All simulated devices around one `FullModel`.

    Use as `async with SimWorld(opts) as world: await world.wait()` or `await world.run()`.
    """

    def __init__(self, opts: SimSettings | None = None) -> None:
        self.opts = opts or SimSettings()
        self.model = FullModel(payload_kg=self.opts.payload_kg, start=self.opts.start)
        self.parts: dict[str, Any] = {}
        self._stop = asyncio.Event()
        self._tasks: list[asyncio.Task[None]] = []
        self.steps = 0
        self.overruns = 0

    # ------------------------------------------------------------------ life cycle

    async def start(self) -> None:
        o = self.opts
        from sim.aircraft import AircraftEndpoint

        self.parts["aircraft"] = AircraftEndpoint(self.model, url=o.mavlink)
        if o.mqtt != "none":
            from devices.vsl.node import VslNode
            from sim.vsl_hardware import VslHardware

            hw = VslHardware(tension_n=self.model.link_tension_n)
            self.parts["vsl_hardware"] = hw
            serial_url = await hw.start()
            self.parts["vsl_node"] = VslNode(serial_url=serial_url, mqtt_url=o.mqtt, vehicle=o.vehicle,
                                             **o.vsl_calibration)
            if o.mocap:
                from sim.mocap import MocapSim

                self.parts["mocap"] = MocapSim(
                    self.model, o.mqtt, vehicle=o.vehicle, rate_hz=o.mocap_rate_hz,
                    noise=o.mocap_noise, dropouts=o.mocap_dropouts, seed=o.seed,
                )
            from sim.control import SimControl

            self.parts["control"] = SimControl(self.model, o.mqtt, vehicle=o.vehicle)
        if o.licas_sim:
            from sim.licas import LicasSim

            self.parts["licas"] = LicasSim(
                ref_addr=_hostport(o.licas), opcode_addr=_hostport(o.licas_keepalive),
                feedback_to=_hostport(o.licas_feedback),
            )
        if o.leader != "none":
            from sim.leader import LeaderSim

            self.parts["leader"] = LeaderSim(to=_hostport(o.leader), rate_hz=o.leader_rate_hz,
                                             csv_path=o.leader_csv)
        for name, part in self.parts.items():
            if name == "vsl_hardware":
                continue
            await part.start()
            log.info("sim: %s started", name)
        self._tasks.append(asyncio.get_running_loop().create_task(self._physics(), name="sim.physics"))

    async def stop(self) -> None:
        self._stop.set()
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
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
