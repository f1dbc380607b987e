"""The ground station's one MQTT client (and, for `--mqtt embedded`, the broker itself).

- Subscribes `vsl/{vehicle}/state` -> bus `vsl/state` (VslState), `vsl/{vehicle}/status` ->
  `vsl/status` (VslNodeStatus), `mocap/{vehicle}/+/pose` -> `mocap/uav` / `mocap/tip`
  (MocapPose). Payloads that do not decode are counted as rejections, never published.
- Answers `cmd/mqtt/publish` (MqttPublish): the way other services (the stiffness service)
  publish; "unavailable" at once while the broker is not connected, or when a QoS 1 publish
  is not acknowledged within its `timeout_s`, so nothing is ever queued for later.
- Link monitors `mqtt` (the broker connection) and `vsl` (node online and its state fresh).
- Mirrors what the ground station knows under `gs/{vehicle}/...` (docs/mqtt.md).

Tunables: the `[mqtt]` table (`MqttSettings`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Literal

import aiomqtt
from pydantic import Field

from groundstation.core.config import ConfigError
from groundstation.core.links import LinkMonitor
from groundstation.core.messages import CommandResult, MocapPose, MqttPublish, VslNodeStatus
from groundstation.core.state import snapshot
from groundstation.devices.mocap.codec import decode_pose
from groundstation.devices.mqtt import BrokerError, EmbeddedBroker, offline_will, run_session
from groundstation.devices.tables import Positive
from groundstation.devices.urls import MqttUrl, parse_mqtt_url, parse_mqtt_urls
from groundstation.devices.vsl import payloads
from groundstation.mqtt.claim import ALARM as CLAIM_ALARM
from groundstation.mqtt.claim import VehicleClaim

if TYPE_CHECKING:
    from groundstation.core.station import Station

log = logging.getLogger(__name__)




@dataclass
class MqttSettings:
    """The `[mqtt]` table.

    Args:
        mirror: publish the `gs/{vehicle}/...` mirror.
        mirror_hz: rate of the vehicle/vsl/teleop summaries (links and alarms go at 1 Hz and
            on change).
        vsl_timeout_s: the `vsl` link is down after this long without a live state.
        keepalive_s: MQTT keep-alive; a silent broker is detected within ~1.5x this.
        reconnect_min_s: first reconnect delay, doubled up to reconnect_max_s.
        embedded_broker: for `--mqtt embedded`, where the broker runs: "process" (a child
            process, so its work never holds this process's GIL) or "thread" (in this process).
    """

    mirror: bool = True
    mirror_hz: Annotated[float, Field(gt=0, le=100)] = 5.0
    vsl_timeout_s: Positive = 1.0
    keepalive_s: Annotated[int, Field(ge=1)] = 5
    reconnect_min_s: Positive = 0.2
    reconnect_max_s: Positive = 5.0
    embedded_broker: Literal["process", "thread"] = "process"  # `--mqtt embedded`: its own process


class MqttLink:
    """The MQTT client service of one ground station.

    Args:
        gs: the ground station (its config, bus, links, supervisor).
    """

    def __init__(self, gs: Station) -> None:
        self.gs = gs
        self.vehicle = gs.config.vehicle
        self.settings = gs.config.section("mqtt", MqttSettings)
        self.urls = parse_mqtt_urls(gs.config.mqtt)  # several: a cluster's nodes, failover in order
        url = self.urls[0]
        self.url = url  # the broker in use (or being tried)
        self.broker: EmbeddedBroker | None = (
            EmbeddedBroker(url.host, url.port, process=self.settings.embedded_broker == "process")
            if url.embedded else None)
        self.client: aiomqtt.Client | None = None
        self.mon_mqtt = LinkMonitor("mqtt", timeout_s=1.0 + 1.5 * self.settings.keepalive_s,
                                    expected=True)
        self.mon_vsl = LinkMonitor("vsl", timeout_s=self.settings.vsl_timeout_s)
        self.mon_mqtt.set_down("not connected yet")
        self.node_online: bool | None = None
        self.connects = 0
        self.rejected: dict[str, int] = {}
        self._serial_down = False  # the vsl link is forced down because the node lost its Arduino
        self.t_state = f"vsl/{self.vehicle}/state"
        self.t_status = f"vsl/{self.vehicle}/status"
        self.t_mocap = f"mocap/{self.vehicle}/+/pose"
        self.t_gs = f"gs/{self.vehicle}"
        self.claim = VehicleClaim(self.vehicle)  # one ground station per vehicle id (claim.py)

    # ------------------------------------------------------------ life cycle

    def install(self) -> None:
        gs = self.gs
        if self.broker is not None:
            try:
                self.broker.start()  # 0.1-0.4 s once at start-up, before anything else runs
            except BrokerError as exc:
                raise ConfigError(f"mqtt: {exc}") from None
            self.url = parse_mqtt_url(f"mqtt://{self.broker.host}:{self.broker.port}")
            self.urls = [self.url]
            gs.urls["mqtt"] = self.broker.url
            broker = self.broker

            async def stop_broker() -> None:
                await asyncio.to_thread(broker.stop, 2.0)

            gs.on_stop(stop_broker)
            if broker.process:
                gs.supervisor.start("mqtt.broker", self.watch_broker)
        gs.links.add(self.mon_mqtt)
        gs.links.add(self.mon_vsl)
        gs.bus.handle("cmd/mqtt/publish", self.on_publish)
        gs.supervisor.start("mqtt", self.run)
        gs.supervisor.start("mqtt.mirror", self.mirror)
        gs.supervisor.start("mqtt.claim", self.announce_claim)

    async def watch_broker(self) -> None:
        """The embedded broker's process: if it dies, raise `mqtt.broker_down` and start it
        again on the same port (clients, ours and the VSL node's, reconnect by themselves)."""
        broker = self.broker
        assert broker is not None
        while not self.gs.stopping.is_set():
            await asyncio.sleep(0.5)
            if broker.running or self.gs.stopping.is_set():
                continue
            code = broker.exit_code
            self.gs.alarms.raise_("mqtt.broker_down", "critical", "mqtt",
                                  f"the embedded MQTT broker process exited (code {code}); restarting it")
            log.warning("embedded MQTT broker exited (code %s): restarting it on port %d", code, broker.port)
            await broker.restart()  # a failure fails the task: the supervisor retries with backoff
            self.gs.alarms.clear("mqtt.broker_down")

    async def run(self) -> None:
        """Connect, subscribe, dispatch; reconnect with backoff while the broker is gone."""
        status = f"{self.t_gs}/status"
        ident = f"groundstation-{self.vehicle}-{os.getpid()}-{id(self) & 0xFFFF:x}"

        async def on_connect(c: aiomqtt.Client) -> None:
            self.client = c
            self.connects += 1
            await c.subscribe([(self.t_state, 0), (self.t_status, 1), (self.t_mocap, 0),
                               (self.claim.topic, 0)])
            self.mon_mqtt.set_down(None)
            self.mon_mqtt.rx()
            # the node's retained status arrives again; until then its freshness decides
            self.node_online = None
            self._serial_down = False
            self.mon_vsl.set_down(None)
            log.info("MQTT connected to %s", self.url)
            await c.publish(status, b"online", qos=1, retain=True)

        async def serve(c: aiomqtt.Client) -> None:
            async for msg in c.messages:
                self.on_message(msg)

        async def goodbye(c: aiomqtt.Client) -> None:
            await c.publish(status, b"offline", qos=1, retain=True)

        def on_disconnect(exc: BaseException | None) -> None:
            self.client = None
            if exc is not None:
                self.mon_mqtt.set_down(f"broker {self.url}: {exc}")
            elif self.mon_mqtt.forced_down is None:
                self.mon_mqtt.set_down(f"broker {self.url}: disconnected")
            self.mon_vsl.set_down("MQTT broker not connected")

        def on_try(u: MqttUrl) -> None:
            self.url = u

        await run_session(
            self.urls, serve, identifier=ident, on_try=on_try,
            will=offline_will(status),
            on_connect=on_connect, on_disconnect=on_disconnect, goodbye=goodbye, goodbye_timeout_s=0.3,
            backoff_min_s=self.settings.reconnect_min_s, backoff_max_s=self.settings.reconnect_max_s,
            name="groundstation", logger=log, keepalive=self.settings.keepalive_s, timeout=3.0)

    def state(self) -> dict[str, Any]:
        """`/api/state`'s `mqtt`: what was refused from the broker, by reason (never the URL's password)."""
        return {"connects": self.connects, "rejected": dict(self.rejected), "claim": self.claim.state()}

    # ------------------------------------------------------------ incoming

    def _reject(self, what: str, monitor: LinkMonitor, why: str) -> None:
        monitor.reject()
        self.rejected[what] = self.rejected.get(what, 0) + 1
        log.debug("rejected %s: %s", what, why)

    def on_message(self, msg: aiomqtt.Message) -> None:
        """Dispatch one MQTT message to the bus (bad payloads are counted, never published)."""
        self.mon_mqtt.rx()
        topic = msg.topic
        payload = msg.payload if isinstance(msg.payload, bytes | str) else b""
        if topic.matches(self.t_state):
            try:
                st, raw = payloads.decode_state(payload)
            except ValueError as exc:
                self._reject("vsl/state", self.mon_vsl, str(exc))
                return
            if payloads.fault_truncated(raw.get("fault")):
                self.rejected["vsl/state fault truncated"] = self.rejected.get("vsl/state fault truncated", 0) + 1
            self.gs.bus.publish("vsl/state", st)
            # a retained state is a snapshot of the past, not a sign of life; nor is a state of
            # a node that lost its Arduino
            if not msg.retain and raw.get("serial", True) is not False and self.node_online is not False:
                if self._serial_down:  # the Arduino is back
                    self._serial_down = False
                    self.mon_vsl.set_down(None)
                self.mon_vsl.rx()
                self.mon_vsl.detail = st.fault or ""
            elif raw.get("serial", True) is False:
                why = st.fault or "VSL node: serial link to the Arduino down"
                self.mon_vsl.detail = why
                if not msg.retain and self.mon_vsl.forced_down is None:
                    # the node says so itself: down now, not after vsl_timeout_s of silence
                    self._serial_down = True
                    self.mon_vsl.set_down(why)
        elif topic.matches(self.t_status):
            try:
                online, text = payloads.decode_status(payload)
            except ValueError as exc:
                self._reject("vsl/status", self.mon_vsl, str(exc))
                return
            self.node_online = online
            self.mon_vsl.set_down(None if self.node_online else "VSL node offline")
            self.gs.bus.publish("vsl/status", VslNodeStatus(time.time(), self.node_online, text))
        elif topic.matches(self.claim.topic):
            self.claim.on_message(payload)
            self._claim_alarm()
        elif topic.matches(self.t_mocap):
            body = topic.value.split("/")[2]  # the `+` of mocap/{vehicle}/+/pose
            mon_mocap = self.gs.links.monitors.get("mocap")
            if body not in ("uav", "tip"):
                self._reject("mocap", mon_mocap or self.mon_mqtt, f"unknown body {body!r}")
                return
            try:
                t, p, q = decode_pose(payload)
            except ValueError as exc:
                self._reject("mocap", mon_mocap or self.mon_mqtt, str(exc))
                return
            self.gs.bus.publish(f"mocap/{body}", MocapPose(t, body, p, q))

    # ------------------------------------------------------------ the vehicle id's claim

    def _claim_alarm(self) -> None:
        text = self.claim.alarm_text()
        if text is not None:
            self.gs.alarms.raise_(CLAIM_ALARM, "critical", "mqtt", text)
        elif self.gs.alarms.is_active(CLAIM_ALARM):
            self.gs.alarms.clear(CLAIM_ALARM)

    async def publish_claim(self) -> bool:
        """Announce our claim now (at start, each period, after a take-over); False if offline."""
        client = self.client
        if client is None:
            return False
        self.claim.dashboard = self.gs.urls.get("dashboard", "")
        try:
            await asyncio.wait_for(client.publish(self.claim.topic, self.claim.payload(), qos=0), 1.0)
        except (TimeoutError, aiomqtt.MqttError):
            return False
        return True

    async def announce_claim(self) -> None:
        """Our claim once a period; the alarm follows the others' (clears when they go quiet)."""
        while not self.gs.stopping.is_set():
            await self.publish_claim()
            self._claim_alarm()
            await asyncio.sleep(self.claim.period_s)

    # ------------------------------------------------------------ outgoing

    async def on_publish(self, cmd: MqttPublish) -> CommandResult:
        """Handle `cmd/mqtt/publish`: accepted once the broker has it (PUBACK for QoS 1)."""
        client = self.client
        if client is None or self.mon_mqtt.forced_down is not None:
            return CommandResult(False, "unavailable", f"MQTT broker {self.url} is not connected")
        if not cmd.topic or any(c in cmd.topic for c in "+#") or cmd.qos not in (0, 1, 2):
            return CommandResult(False, "invalid", f"cannot publish to {cmd.topic!r} with QoS {cmd.qos}")
        try:
            await asyncio.wait_for(client.publish(cmd.topic, cmd.payload, qos=cmd.qos, retain=cmd.retain),
                                   cmd.timeout_s)
        except (TimeoutError, aiomqtt.MqttError) as exc:
            return CommandResult(False, "unavailable",
                                 f"MQTT publish to {cmd.topic} failed: {type(exc).__name__} {exc}".strip())
        return CommandResult(True, "accepted", f"published to {cmd.topic}")

    async def mirror(self) -> None:
        """Keep the `mqtt` link's age fresh while connected; publish the `gs/{vehicle}/...` mirror."""
        period = 1.0 / max(0.1, self.settings.mirror_hz)
        every_s = max(1, round(self.settings.mirror_hz))  # ticks between the 1 Hz topics
        tick = 0
        last_alarms = ""
        # the stopping flag, not only the cancellation: Python 3.11's wait_for (inside
        # aiomqtt's publish) can swallow a cancellation
        while not self.gs.stopping.is_set():
            await asyncio.sleep(period)
            client = self.client
            if client is None:
                continue
            self.mon_mqtt.last_rx = time.monotonic()  # connected: the link is alive
            if not self.settings.mirror:
                continue
            tick += 1
            snap = snapshot(self.gs)
            out: list[tuple[str, Any, bool]] = [
                ("vehicle", {"t": snap["t"], **snap["vehicle"]}, False),
                ("vsl", {"t": snap["t"], **snap["vsl"]}, False),
                ("teleop", {"t": snap["t"], **{k: snap["teleop"][k] for k in
                                                ("state", "reason", "leader_source", "align_progress")}},
                 False),
            ]
            alarms = json.dumps(snap["alarms"], sort_keys=True)
            if alarms != last_alarms or tick % every_s == 0:
                last_alarms = alarms
                out.append(("alarms", snap["alarms"], True))
            if tick % every_s == 0:
                out.append(("links", {"t": snap["t"], **snap["links"]}, True))
            try:
                for name, obj, retain in out:
                    await client.publish(f"{self.t_gs}/{name}", json.dumps(obj, default=str),
                                         qos=0, retain=retain)
            except aiomqtt.MqttError:
                continue  # the client task sees the same loss and reconnects


__all__ = ["MqttLink", "MqttSettings"]
