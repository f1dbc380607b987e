"""The fleet service: one MQTT subscription to `gs/+/#` feeding a `Fleet`.

It reads the mirror every ground station publishes and sends nothing: an observer loads the
broker, never an operator's ground station. With several broker URLs (a cluster) it moves to
the next one when the one it is on fails.
"""

from __future__ import annotations

import logging
import os
import time

import aiomqtt

from groundstation.core.links import LinkMonitor
from groundstation.devices.mqtt import run_session
from groundstation.devices.urls import MqttUrl, parse_mqtt_url, parse_mqtt_urls
from groundstation.fleet.view import TOPIC_FILTER, Fleet

log = logging.getLogger(__name__)

BACKOFF_S = (0.2, 5.0)  # first retry, cap


def broker_urls(spec: str) -> list[str]:
    """`mqtt://a:1883,mqtt://b:1883` -> the URLs in order; ValueError naming a bad one."""
    parsed = parse_mqtt_urls(spec)
    if any(u.embedded for u in parsed):
        raise ValueError("the fleet view reads a running broker: give mqtt://HOST:PORT, not embedded")
    return [u.strip() for u in spec.split(",") if u.strip()]


class FleetService:
    """Subscribes to the mirror on the first reachable broker of `urls` and keeps `fleet`.

    Args:
        urls: broker URLs, tried in order (failover to the next on loss).
        fleet: the state it feeds.
    """

    def __init__(self, urls: list[str], fleet: Fleet) -> None:
        self.urls = urls
        self.fleet = fleet
        self.monitor = LinkMonitor("mqtt", timeout_s=3.0, severity="warning", expected=True)
        self.current: str | None = None  # the broker it is subscribed on
        self.trying: MqttUrl | None = None
        self.failovers = 0

    async def run(self) -> None:
        def on_try(u: MqttUrl) -> None:
            self.current = None
            self.trying = u

        async def on_connect(client: aiomqtt.Client) -> None:
            await client.subscribe(TOPIC_FILTER, qos=0)
            self.current = str(self.trying) if self.trying else None  # no password in it
            self.monitor.detail = f"subscribed on {self.trying}"
            self.monitor.set_down(None)

        async def serve(client: aiomqtt.Client) -> None:
            async for message in client.messages:
                self.monitor.rx(time.monotonic())
                payload = message.payload
                self.fleet.on_message(str(message.topic),
                                      payload if isinstance(payload, bytes | bytearray | str) else b"")

        def on_disconnect(exc: BaseException | None) -> None:
            if self.current is not None and len(self.urls) > 1:
                self.failovers += 1
            self.current = None
            self.monitor.set_down(f"broker {self.trying}: {exc or 'disconnected'}")

        await run_session([parse_mqtt_url(u) for u in self.urls], serve,
                          identifier=f"gs-fleet-{os.getpid()}-{id(self) & 0xFFFF:x}",
                          on_try=on_try, on_connect=on_connect, on_disconnect=on_disconnect,
                          backoff_min_s=BACKOFF_S[0], backoff_max_s=BACKOFF_S[1], name="fleet", logger=log)
