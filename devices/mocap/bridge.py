"""A motion-capture system (OptiTrack, Vicon, Qualisys, VRPN) -> MQTT, ENU.

Built on the `motioncapture` package (libmotioncapture). Its `connect()` and
`waitForNextFrame()` block (the latter releases the GIL), so they run in one reader thread that
hands each frame to the event loop with `call_soon_threadsafe`; everything else (frame
conversion, rate limiting, tracking status, MQTT) runs on the loop.

Published (docs/mocap.md):

- `mocap/{vehicle}/{body}/pose`, QoS 0: `{"t", "p", "q"}` ENU / FLU, at most `rate_hz` per body.
- `mocap/{vehicle}/{body}/status`, QoS 1, retained: `"tracking"` or `"lost"`. A body is lost when
  it has had no valid pose (absent from the frame, NaN, zero quaternion, or no frame at all) for
  `lost_after_s`; its last pose is never republished.
- `mocap/{vehicle}/status`, QoS 1, retained: `"online"`, and `"offline"` as the MQTT last will
  (and on a clean stop, after every body has been marked `"lost"`).

The system's frame is converted to ENU once, here (`devices.frames.system_to_enu`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import aiomqtt

from groundstation.devices.backoff import Backoff
from groundstation.devices.frames import UP_AXES, is_finite_pose, system_to_enu
from groundstation.devices.mocap import codec as codec
from groundstation.devices.mqtt import make_client, offline_will, run_session
from groundstation.devices.urls import MqttUrl, parse_mqtt_urls

log = logging.getLogger(__name__)

SYSTEMS = ("optitrack", "vicon", "qualisys", "vrpn", "mock")  # what the motioncapture 1.x wheels build

# Errors that retrying cannot fix: the bridge stops with them instead of retrying forever.
FATAL_ERRORS = {
    "Unknown motion capture type!": "this motioncapture build does not support the system",
    "Invalid argument": "the host must be an IP address (OptiTrack: the Motive PC's address)",
}

# A raw frame as the reader thread hands it over: rigid-body name -> (position, (w, x, y, z)).
RawFrame = dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]]
Connect = Callable[[str, dict[str, str]], Any]


def _default_connect(system: str, cfg: dict[str, str]) -> Any:
    import motioncapture  # optional dependency (extra "mocap"): only the bridge needs it

    return motioncapture.connect(system, cfg)


@dataclass
class _Body:
    role: str  # "uav" or "tip": the topic's {body}
    name: str  # the rigid body's name in the system
    state: str = "unknown"  # "tracking", "lost" or "unknown" (never seen)
    last_valid: float | None = None  # monotonic
    next_due: float = 0.0
    published: int = 0
    invalid: int = 0  # frames where the body was absent or not finite
    lost_events: int = 0


@dataclass
class BridgeStats:
    frames: int = 0
    published: int = 0
    dropped: int = 0  # poses not sent: MQTT down or its queue full
    system_errors: int = 0
    mqtt_connects: int = 0
    last_error: str | None = None
    system_connected: bool = False
    mqtt_connected: bool = False
    per_body: dict[str, dict[str, Any]] = field(default_factory=dict)


class MocapBridge:
    """Streams the named rigid bodies of a motion-capture system to MQTT.

    Args:
        system: a `motioncapture` type: optitrack, vicon, qualisys, vrpn, mock, ...
        host: the system's address (`hostname` option); an IP address for OptiTrack.
        bodies: role ("uav", "tip") -> rigid-body name in the system.
        mqtt_url: broker URL (`mqtt://HOST:PORT`, `mqtts://...`, `embedded` = 127.0.0.1:1883).
        vehicle: the vehicle id in the topics.
        up_axis: the system's up axis, "y" (OptiTrack Motive's default) or "z".
        rate_hz: at most this many poses per second per body (0: every frame).
        lost_after_s: a body without a valid pose for this long is reported lost.
        options: extra `motioncapture.connect` options (`interface_ip`, `port`, ...).
        connect: the `motioncapture.connect` to use (the transport seam for tests).
    """

    def __init__(
        self,
        system: str,
        host: str | None,
        bodies: dict[str, str],
        mqtt_url: str | MqttUrl,
        vehicle: str = "uav1",
        up_axis: str = "y",
        rate_hz: float = 100.0,
        lost_after_s: float = 0.1,
        options: dict[str, str] | None = None,
        connect: Connect | None = None,
    ) -> None:
        if up_axis not in UP_AXES:
            raise ValueError(f"up axis {up_axis!r}: use one of {', '.join(sorted(UP_AXES))}")
        if not bodies:
            raise ValueError("no bodies to stream: give at least --body uav=NAME")
        if not math.isfinite(rate_hz) or rate_hz < 0:
            raise ValueError(f"rate_hz {rate_hz!r} must be >= 0 (0: every frame)")
        for role in bodies:
            if not role or "/" in role or "+" in role or "#" in role:
                raise ValueError(f"body role {role!r} cannot be part of an MQTT topic")
        self.system = system
        self.host = host
        self.vehicle = vehicle
        self.up_axis = up_axis
        self.interval_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.lost_after_s = lost_after_s
        self.mqtt_urls = parse_mqtt_urls(mqtt_url) if isinstance(mqtt_url, str) else [mqtt_url]
        self.mqtt_url = self.mqtt_urls[0]  # the broker in use (a cluster: the node being tried)
        self.options = dict(options or {})
        if host:
            self.options.setdefault("hostname", host)
        self._connect = connect or _default_connect
        self.bodies = [_Body(role, name) for role, name in bodies.items()]
        self.stats = BridgeStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._out: asyncio.Queue[tuple[str, bytes, int, bool]] = asyncio.Queue(maxsize=256)
        self.connected = asyncio.Event()  # MQTT connected and "online" published
        self.fatal: str | None = None
        self._fatal_event = asyncio.Event()

    # ------------------------------------------------------------------ reader thread

    def _reader(self) -> None:
        """Connect to the system and forward frames to the loop until stopped (own thread)."""
        loop = self._loop
        assert loop is not None
        names = [b.name for b in self.bodies]
        backoff = Backoff(0.5, 10.0)
        while not self._stop.is_set():
            try:
                mc = self._connect(self.system, dict(self.options))
                self._post(self._on_system, True, None)
                backoff.reset()
                while not self._stop.is_set():
                    mc.waitForNextFrame()
                    t = time.time()
                    rbs = mc.rigidBodies
                    frame: RawFrame = {}
                    for name in names:
                        rb = rbs.get(name)
                        if rb is None:
                            continue
                        try:
                            pos, rot = rb.position, rb.rotation
                            frame[name] = ((float(pos[0]), float(pos[1]), float(pos[2])),
                                           (float(rot.w), float(rot.x), float(rot.y), float(rot.z)))
                        except (AttributeError, IndexError, TypeError, ValueError):
                            continue  # a malformed body is a body not seen, not a broken system
                    if not self._post(self._on_frame, t, frame):
                        return
            except Exception as exc:  # the library raises RuntimeError for every failure
                hint = FATAL_ERRORS.get(str(exc))
                if hint is not None:
                    self._post(self._on_fatal, f"{self.system} {self.host or ''}: {exc} ({hint})")
                    return
                if not self._post(self._on_system, False, f"{type(exc).__name__}: {exc}"):
                    return
                self._stop.wait(backoff.next())

    def _post(self, fn: Callable[..., None], *args: Any) -> bool:
        """Hand a call to the loop; False once the loop is gone (shutdown)."""
        assert self._loop is not None
        try:
            self._loop.call_soon_threadsafe(fn, *args)
            return True
        except RuntimeError:
            return False

    # ------------------------------------------------------------------ on the loop

    def _on_system(self, up: bool, error: str | None) -> None:
        self.stats.system_connected = up
        if up:
            log.info("mocap bridge: connected to %s at %s", self.system, self.host or "(no host)")
        else:
            self.stats.system_errors += 1
            self.stats.last_error = error
            log.warning("mocap bridge: %s: %s (retrying)", self.system, error)
            self._check_lost(time.monotonic())

    def _on_fatal(self, error: str) -> None:
        self.stats.last_error = error
        self.fatal = error
        self._fatal_event.set()

    def _on_frame(self, t: float, frame: RawFrame) -> None:
        now = time.monotonic()
        self.stats.frames += 1
        for b in self.bodies:
            raw = frame.get(b.name)
            if raw is None or not is_finite_pose(*raw):
                b.invalid += 1
                continue
            try:
                p, q = system_to_enu(raw[0], raw[1], self.up_axis)
            except ValueError:
                b.invalid += 1
                continue
            b.last_valid = now
            if b.state != codec.TRACKING:
                self._set_state(b, codec.TRACKING)
            if self.interval_s and now < b.next_due:
                continue
            # keep the average at rate_hz through jitter, but no burst after a gap
            due = b.next_due + self.interval_s
            b.next_due = due if now - due < self.interval_s else now + self.interval_s
            self._send(codec.pose_topic(self.vehicle, b.role), codec.encode_pose(t, p, q), 0, False,
                       pose=True)
            b.published += 1
        self._check_lost(now)

    def _check_lost(self, now: float) -> None:
        for b in self.bodies:
            if b.state == codec.LOST:
                continue
            if b.last_valid is None:
                # never seen: report "lost" once the system has had time to show it
                if b.state == "unknown" and self.stats.frames > 0:
                    self._set_state(b, codec.LOST)
                continue
            if now - b.last_valid > self.lost_after_s:
                self._set_state(b, codec.LOST)

    def _set_state(self, b: _Body, state: str) -> None:
        if state == codec.LOST and b.state == codec.TRACKING:
            b.lost_events += 1
            log.warning("mocap bridge: %s (%s) lost", b.role, b.name)
        elif state == codec.TRACKING and b.state == codec.LOST:
            log.info("mocap bridge: %s (%s) tracking again", b.role, b.name)
        b.state = state
        self._send(codec.status_topic(self.vehicle, b.role), state.encode(), 1, True)

    def _send(self, topic: str, payload: bytes, qos: int, retain: bool, pose: bool = False) -> None:
        if pose and not self.stats.mqtt_connected:
            self.stats.dropped += 1  # a late pose is worse than none: do not queue it
            return
        if not self.stats.mqtt_connected:
            return  # statuses are republished on (re)connect
        try:
            self._out.put_nowait((topic, payload, qos, retain))
        except asyncio.QueueFull:
            self.stats.dropped += 1

    # ------------------------------------------------------------------ MQTT

    async def _watchdog(self) -> None:
        while True:
            await asyncio.sleep(min(0.05, self.lost_after_s / 2))
            self._check_lost(time.monotonic())

    async def _mqtt(self) -> None:
        async def on_connect(client: aiomqtt.Client) -> None:
            self.stats.mqtt_connects += 1
            await client.publish(codec.bridge_status_topic(self.vehicle), codec.ONLINE, 1, True)
            for b in self.bodies:
                if b.state != "unknown":
                    await client.publish(codec.status_topic(self.vehicle, b.role), b.state, 1, True)
            while not self._out.empty():  # anything queued before a drop is stale
                self._out.get_nowait()
            self.stats.mqtt_connected = True
            self.connected.set()
            log.info("mocap bridge: MQTT connected to %s", self.mqtt_url)

        async def serve(client: aiomqtt.Client) -> None:
            me = asyncio.current_task()
            while True:
                topic, payload, qos, retain = await self._out.get()
                await client.publish(topic, payload, qos, retain)
                self.stats.published += 1
                if me is not None and me.cancelling():
                    # Python 3.11's wait_for (inside aiomqtt's publish) can swallow a
                    # cancellation that races with the publish's completion
                    raise asyncio.CancelledError()

        def on_disconnect(exc: BaseException | None) -> None:
            if exc is not None:
                self.stats.last_error = f"MQTT: {exc}"
            self.stats.mqtt_connected = False
            self.connected.clear()

        await run_session(
            self.mqtt_urls, serve, identifier=f"mocap-bridge-{self.vehicle}-{os.getpid()}",
            on_try=lambda u: setattr(self, "mqtt_url", u),
            will=offline_will(codec.bridge_status_topic(self.vehicle), codec.OFFLINE),
            on_connect=on_connect, on_disconnect=on_disconnect,
            backoff_min_s=0.5, backoff_max_s=10.0, name="mocap bridge", logger=log,
            log_level=logging.WARNING)

    async def _goodbye(self) -> None:
        """On a clean stop: every body lost, the bridge offline (retained), best effort."""
        client = make_client(self.mqtt_url, identifier=f"mocap-bridge-{self.vehicle}-{os.getpid()}-bye")
        async with client:
            for b in self.bodies:
                await client.publish(codec.status_topic(self.vehicle, b.role), codec.LOST, 1, True)
            await client.publish(codec.bridge_status_topic(self.vehicle), codec.OFFLINE, 1, True)

    async def run(self) -> None:
        """Stream until cancelled; reconnects to the system and to the broker with backoff.

        Raises:
            RuntimeError: an error retrying cannot fix (an unsupported system, a bad address).
        """
        self._loop = asyncio.get_running_loop()
        self._stop.clear()
        # daemon: a blocked waitForNextFrame (system gone silent) must not hold the process
        self._thread = threading.Thread(target=self._reader, name="mocap-reader", daemon=True)
        self._thread.start()
        tasks = [asyncio.create_task(self._mqtt(), name="mocap-bridge.mqtt"),
                 asyncio.create_task(self._watchdog(), name="mocap-bridge.watchdog")]
        fatal = asyncio.create_task(self._fatal_event.wait(), name="mocap-bridge.fatal")
        try:
            await asyncio.wait([*tasks, fatal], return_when=asyncio.FIRST_COMPLETED)
            for task in tasks:
                exc = task.exception() if task.done() else None
                if exc is not None:
                    raise exc
            if self.fatal is not None:
                raise RuntimeError(self.fatal)
        finally:
            self._stop.set()
            fatal.cancel()
            for task in tasks:
                task.cancel()
            await asyncio.wait([*tasks, fatal], timeout=2.0)  # bounded: see _mqtt
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._goodbye(), 2.0)
            self.stats.per_body = self.body_stats()

    def body_stats(self) -> dict[str, dict[str, Any]]:
        """Per body: state, published poses, invalid frames, lost events."""
        return {b.role: {"name": b.name, "state": b.state, "published": b.published,
                         "invalid": b.invalid, "lost_events": b.lost_events} for b in self.bodies}
