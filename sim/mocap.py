"""The simulated OptiTrack: the UAV and the VSL tip as rigid bodies, over MQTT, like the bridge.

`MocapSim` reads a model with the simulator contract (docs/architecture.md: `position`,
`uav_quaternion()`, `tip_position()`, `tip_quaternion()`) and publishes what
`groundstation mocap-bridge` would publish from a real system (docs/mocap.md):

- `mocap/{vehicle}/{uav,tip}/pose` (QoS 0) `{"t", "p", "q"}`, ENU / FLU, `t` Unix time;
- `mocap/{vehicle}/{body}/status` (QoS 1, retained) `"tracking"` / `"lost"`;
- `mocap/{vehicle}/status` (QoS 1, retained) `"online"`, `"offline"` as the last will.

Realism, both switchable: Gaussian noise (0.2 mm per axis, 0.1 deg per rotation axis, what a
well-calibrated OptiTrack room shows on a rigid body) and occasional dropouts (markers occluded:
on average one every 20 s per body, 50-400 ms long). The model is stepped by whoever owns it
(`sim/world.py`); this only reads it, so `sample()` also serves stepped, headless runs.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import aiomqtt
import numpy as np

from groundstation.devices.frames import quat_from_axis_angle, quat_multiply, quat_normalize
from groundstation.devices.mocap import codec as codec
from groundstation.devices.mqtt import offline_will, run_session
from groundstation.devices.urls import parse_mqtt_urls

log = logging.getLogger(__name__)

Pose = tuple[tuple[float, float, float], tuple[float, float, float, float]]


class MocapSim:
    """Publishes the model's UAV and tip poses as the paper's OptiTrack would.

    Args:
        model: an object with `position`, `uav_quaternion()`, `tip_position()`, `tip_quaternion()`.
        mqtt_url: the broker (`mqtt://HOST:PORT`; `embedded` = 127.0.0.1:1883).
        vehicle: the vehicle id in the topics.
        rate_hz: frames per second (OptiTrack rooms stream 100-360 Hz).
        noise: add measurement noise.
        dropouts: drop a body now and then, as occluded markers do.
        seed: of the noise and dropout generator (runs are repeatable).
        pos_noise_m: position noise, standard deviation per axis.
        rot_noise_deg: orientation noise, standard deviation per rotation axis.
        dropout_rate_hz: mean dropouts per second per body.
        dropout_s: (shortest, longest) dropout, s.
        lost_after_s: silence after which a body's status goes "lost" (as the bridge does).
        clock: Unix time source for the `t` stamps.
    """

    bodies = ("uav", "tip")

    def __init__(
        self,
        model: Any,
        mqtt_url: str,
        vehicle: str = "uav1",
        rate_hz: float = 100.0,
        noise: bool = True,
        dropouts: bool = True,
        seed: int = 0,
        *,
        pos_noise_m: float = 0.0002,
        rot_noise_deg: float = 0.1,
        dropout_rate_hz: float = 0.05,
        dropout_s: tuple[float, float] = (0.05, 0.4),
        lost_after_s: float = 0.1,
        clock: Callable[[], float] = time.time,
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.model = model
        self.mqtt_urls = parse_mqtt_urls(mqtt_url)  # a cluster: its nodes, failover in order
        self.vehicle = vehicle
        self.rate_hz = rate_hz
        self.noise = noise
        self.dropouts = dropouts
        self.pos_noise_m = pos_noise_m
        self.rot_noise_rad = math.radians(rot_noise_deg)
        self.dropout_rate_hz = dropout_rate_hz
        self.dropout_s = dropout_s
        self.lost_after_s = lost_after_s
        self.clock = clock
        self._rng = np.random.default_rng(seed)
        self._g_buf: list[float] = []
        self._g_i = 0
        self._u_buf: list[float] = []
        self._u_i = 0
        self._dropout_until: dict[str, float] = {b: -math.inf for b in self.bodies}
        self._last_seen: dict[str, float | None] = {b: None for b in self.bodies}
        self._state: dict[str, str] = {b: "unknown" for b in self.bodies}
        self._last_sample_t: float | None = None
        self._task: asyncio.Task[None] | None = None
        self._client: aiomqtt.Client | None = None
        self.connected = asyncio.Event()
        self.frames = 0
        self.published = 0
        self.dropped = 0  # body-frames not seen (dropouts)
        self.lost_events = 0

    # ------------------------------------------------------------------ sampling

    def true_poses(self) -> dict[str, Pose]:
        """The model's exact poses now (ENU, FLU -> ENU quaternions)."""
        m = self.model
        return {
            "uav": (_vec3(m.position), quat_normalize(_quat(m.uav_quaternion()))),
            "tip": (_vec3(m.tip_position()), quat_normalize(_quat(m.tip_quaternion()))),
        }

    def sample(self, now: float) -> dict[str, Pose | None]:
        """One frame at Unix time `now`: each body's measured pose, or None when it is occluded.

        Args:
            now: Unix time, s; dropouts are scheduled on it.
        """
        dt = 0.0 if self._last_sample_t is None else max(0.0, now - self._last_sample_t)
        self._last_sample_t = now
        out: dict[str, Pose | None] = {}
        for body, (p, q) in self.true_poses().items():
            if self.dropouts and self._occluded(body, now, dt):
                out[body] = None
                continue
            if self.noise:
                g = self._gauss
                sp, sr = self.pos_noise_m, self.rot_noise_rad
                p = (p[0] + sp * g(), p[1] + sp * g(), p[2] + sp * g())
                r = (sr * g(), sr * g(), sr * g())
                angle = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
                if angle > 0.0:
                    q = quat_normalize(quat_multiply(q, quat_from_axis_angle(r, angle)))
            out[body] = (p, q)
        return out

    # numpy draws one value at a time cost ~5 us each: draw them in blocks instead
    def _gauss(self) -> float:
        if self._g_i >= len(self._g_buf):
            self._g_buf = self._rng.standard_normal(4096).tolist()
            self._g_i = 0
        self._g_i += 1
        return self._g_buf[self._g_i - 1]  # type: ignore[no-any-return]

    def _uniform(self) -> float:
        if self._u_i >= len(self._u_buf):
            self._u_buf = self._rng.random(1024).tolist()
            self._u_i = 0
        self._u_i += 1
        return self._u_buf[self._u_i - 1]  # type: ignore[no-any-return]

    def _occluded(self, body: str, now: float, dt: float) -> bool:
        if now < self._dropout_until[body]:
            return True
        # a Poisson process: the chance of a dropout starting within this frame
        if dt > 0.0 and self._uniform() < 1.0 - math.exp(-self.dropout_rate_hz * dt):
            lo, hi = self.dropout_s
            self._dropout_until[body] = now + lo + (hi - lo) * self._uniform()
            return True
        return False

    def frame_messages(self, now: float) -> list[tuple[str, bytes, int, bool]]:
        """The MQTT messages (topic, payload, qos, retain) of one frame at Unix time `now`.

        Args:
            now: Unix time, s.
        """
        msgs: list[tuple[str, bytes, int, bool]] = []
        self.frames += 1
        for body, pose in self.sample(now).items():
            if pose is None:
                self.dropped += 1
                seen = self._last_seen[body]
                if self._state[body] == codec.TRACKING and seen is not None and now - seen > self.lost_after_s:
                    self._state[body] = codec.LOST
                    self.lost_events += 1
                    msgs.append((codec.status_topic(self.vehicle, body), codec.LOST.encode(), 1, True))
                continue
            self._last_seen[body] = now
            if self._state[body] != codec.TRACKING:
                self._state[body] = codec.TRACKING
                msgs.append((codec.status_topic(self.vehicle, body), codec.TRACKING.encode(), 1, True))
            msgs.append((codec.pose_topic(self.vehicle, body), codec.encode_pose(now, *pose), 0, False))
        return msgs

    # ------------------------------------------------------------------ running

    async def start(self) -> None:
        """Start publishing (returns at once; connects and reconnects in the background)."""
        if self._task is None or self._task.done():
            self._task = asyncio.get_running_loop().create_task(self._run(), name="sim.mocap")

    async def stop(self) -> None:
        """Stop publishing; the bodies are left "lost" and the system "offline" (retained)."""
        if self._task is not None:
            self._task.cancel()
            await asyncio.wait([self._task], timeout=2.0)
            self._task = None

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()

        async def on_connect(client: aiomqtt.Client) -> None:
            self._client = client
            await client.publish(codec.bridge_status_topic(self.vehicle), codec.ONLINE, 1, True)
            self.connected.set()

        async def serve(client: aiomqtt.Client) -> None:
            try:
                await self._stream(client, loop)
            finally:
                with contextlib.suppress(Exception):
                    await asyncio.wait_for(self._goodbye(client), 0.5)

        def on_disconnect(exc: BaseException | None) -> None:
            self._client = None
            self.connected.clear()

        # any Exception retries too: a model that raises must not end the OptiTrack silently
        await run_session(
            self.mqtt_urls, serve, identifier=f"sim-mocap-{self.vehicle}-{id(self):x}",
            will=offline_will(codec.bridge_status_topic(self.vehicle), codec.OFFLINE),
            on_connect=on_connect, on_disconnect=on_disconnect,
            backoff_min_s=0.5, backoff_max_s=10.0, retry_on=(Exception,),
            name="sim mocap", logger=log, log_level=logging.WARNING)

    async def _stream(self, client: aiomqtt.Client, loop: asyncio.AbstractEventLoop) -> None:
        period = 1.0 / self.rate_hz
        next_t = loop.time()
        me = asyncio.current_task()
        while True:
            for topic, payload, qos, retain in self.frame_messages(self.clock()):
                await client.publish(topic, payload, qos, retain)
                self.published += 1
            if me is not None and me.cancelling():
                # Python 3.11's wait_for (inside aiomqtt's publish) can swallow a cancellation
                raise asyncio.CancelledError()
            next_t += period
            delay = next_t - loop.time()
            if delay < -0.1:  # far behind (busy machine): skip frames, as a camera would
                next_t = loop.time()
                delay = 0.0
            await asyncio.sleep(max(delay, 0.0))

    async def _goodbye(self, client: aiomqtt.Client) -> None:
        for body in self.bodies:
            self._state[body] = codec.LOST
            await client.publish(codec.status_topic(self.vehicle, body), codec.LOST, 1, True)
        await client.publish(codec.bridge_status_topic(self.vehicle), codec.OFFLINE, 1, True)


def _vec3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _quat(v: Any) -> tuple[float, float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]), float(v[3]))
