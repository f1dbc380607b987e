"""Scenario control of the simulator from the ground station: impacts, fans, parcels, payload.

For test scripts, demos and the paper's experiments as missions (examples/). It answers the bus
request `cmd/sim` (`SimCommand`) by publishing on `sim/{vehicle}/control` and waiting for the
simulator's ack on `sim/{vehicle}/ack` (sim/control.py has the protocol). It is refused
("unavailable", HTTP 503) unless the simulator's retained `sim/{vehicle}/status` says "online":
a real aircraft has no such topic, so scenario control can never reach one.

Routes: `GET /api/sim`, `POST /api/sim/impact|fan|parcel|payload` (groundstation/api/sim.py).
It keeps its own small MQTT client (subscribing to the two `sim/` topics), so it depends on no
other service; the broker is the ground station's (`--mqtt`; `embedded` is 127.0.0.1:1883).
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import time
import uuid
from typing import Any

import aiomqtt

from groundstation.core.messages import CommandResult, SimCommand
from groundstation.devices.mqtt import run_session
from groundstation.devices.urls import parse_mqtt_url, parse_mqtt_urls

MAX_ACK_BYTES = 4096

log = logging.getLogger(__name__)

REFUSED_REAL = "no simulator on this vehicle: scenario control is refused on a real aircraft"


class SimControlLink:
    """The ground station's end of `sim/{vehicle}/...`.

    Args:
        mqtt_url: the broker (`embedded`, `embedded://HOST:PORT`, `mqtt://HOST:PORT`).
        vehicle: vehicle id.
        ack_timeout_s: how long to wait for the simulator's ack.
    """

    def __init__(self, mqtt_url: str, vehicle: str, ack_timeout_s: float = 2.0) -> None:
        self.urls = parse_mqtt_urls(mqtt_url)
        self.vehicle = vehicle
        self.ack_timeout_s = ack_timeout_s
        self.t_control = f"sim/{vehicle}/control"
        self.t_ack = f"sim/{vehicle}/ack"
        self.t_status = f"sim/{vehicle}/status"
        self.status: str | None = None  # the simulator's last word: "online" / "offline"
        self.status_t: float | None = None
        self.connected = asyncio.Event()
        self.status_changed = asyncio.Event()  # set at every status message (tests, scripts)
        self.sent = 0
        self.last: dict[str, Any] | None = None  # the last ack
        self._client: aiomqtt.Client | None = None
        self._pending: dict[str, asyncio.Future[dict[str, Any]]] = {}

    @property
    def online(self) -> bool:
        return self.connected.is_set() and self.status == "online"

    async def run(self) -> None:
        """Connect, follow the simulator's status and acks; reconnect while the broker is gone."""

        async def on_connect(client: aiomqtt.Client) -> None:
            self._client = client
            await client.subscribe([(self.t_status, 1), (self.t_ack, 1)])
            self.connected.set()

        async def serve(client: aiomqtt.Client) -> None:
            async for msg in client.messages:
                self._on_message(msg.topic, msg.payload)

        def on_disconnect(exc: BaseException | None) -> None:
            self._client = None
            self.connected.clear()
            self.status = None  # unknown until heard again

        await run_session(
            [parse_mqtt_url(u.client_url) for u in self.urls], serve,
            identifier=f"gs-simcontrol-{self.vehicle}-{os.getpid()}-{uuid.uuid4().hex[:4]}",
            on_connect=on_connect, on_disconnect=on_disconnect,
            backoff_min_s=1.0, backoff_max_s=1.0,  # a quiet retry: most vehicles have no simulator
            name="sim control", logger=log, log_level=logging.DEBUG)

    def _on_message(self, topic: aiomqtt.Topic, payload: Any) -> None:
        raw = payload if isinstance(payload, bytes | bytearray) else str(payload).encode()
        if topic.matches(self.t_status):
            self.status = raw.decode("utf-8", "replace").strip()[:32]
            self.status_t = time.time()
            self.status_changed.set()
            return
        if len(raw) > MAX_ACK_BYTES:
            return  # an ack is a line of JSON; a bigger one is nobody's ack (and shown in /api/state)
        try:
            ack = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            return
        if not isinstance(ack, dict):
            return
        self.last = ack
        fut = self._pending.pop(str(ack.get("id")), None)
        if fut is not None and not fut.done():
            fut.set_result(ack)

    async def send(self, cmd: SimCommand) -> CommandResult:
        """Publish one scenario command and wait for the simulator's ack."""
        client = self._client
        if client is None or not self.online:
            return CommandResult(False, "unavailable", REFUSED_REAL)
        ident = f"sim-{uuid.uuid4().hex[:10]}"
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[ident] = fut
        body = {**cmd.args, "cmd": cmd.cmd, "id": ident}
        try:
            await asyncio.wait_for(client.publish(self.t_control, json.dumps(body), qos=1), 1.0)
            self.sent += 1
            ack = await asyncio.wait_for(fut, self.ack_timeout_s)
        except (TimeoutError, aiomqtt.MqttError) as exc:
            return CommandResult(False, "timeout",
                                 f"the simulator did not acknowledge {cmd.cmd} within "
                                 f"{self.ack_timeout_s:g} s ({type(exc).__name__})", id=ident)
        finally:
            self._pending.pop(ident, None)
        if ack.get("ok") is True:
            return CommandResult(True, "accepted", str(ack.get("detail", "")), id=ident)
        return CommandResult(False, "invalid", f"the simulator refused {cmd.cmd}: {ack.get('detail')}",
                             id=ident)

    def state(self) -> dict[str, Any]:
        return {"online": self.online, "status": self.status, "broker_connected": self.connected.is_set(),
                "sent": self.sent, "last_ack": self.last}
