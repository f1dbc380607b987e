"""The fleet service: one MQTT subscription to `gs/+/#` feeding a `Fleet`.

It reads the mirror every ground station publishes and sends nothing: an observer loads the
broker, never an operator's ground station. With several broker URLs (a cluster) it moves to
the next one when the one it is on fails.
"""

from __future__ import annotations

import asyncio
import logging
import time

import aiomqtt

from devices.mqtt import make_client, parse_mqtt_url
from groundstation.core.links import LinkMonitor
from groundstation.fleet.view import TOPIC_FILTER, Fleet

log = logging.getLogger(__name__)

BACKOFF_S = (0.2, 5.0)  # first retry, cap


def broker_urls(spec: str) -> list[str]:
    """`mqtt://a:1883,mqtt://b:1883` -> the URLs in order; ValueError naming a bad one."""
    urls = [u.strip() for u in spec.split(",") if u.strip()]
    if not urls:
        raise ValueError("no broker URL given")
    for u in urls:
        if u == "embedded" or u.startswith("embedded://"):
            raise ValueError("the fleet view reads a running broker: give mqtt://HOST:PORT, not embedded")
        parse_mqtt_url(u)
    return urls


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
        self.current: str | None = None
        self.failovers = 0

    async def run(self) -> None:
        delay = BACKOFF_S[0]
        index = 0
        while True:
            url = self.urls[index % len(self.urls)]
            try:
                async with make_client(url, identifier=f"gs-fleet-{id(self):x}") as client:
                    await client.subscribe(TOPIC_FILTER, qos=0)
                    self.current = url
                    self.monitor.detail = f"subscribed on {parse_mqtt_url(url)}"
                    self.monitor.forced_down = None
                    delay = BACKOFF_S[0]
                    async for message in client.messages:
                        self.monitor.rx(time.monotonic())
                        payload = message.payload
                        if isinstance(payload, bytes | bytearray | str):
                            self.fleet.on_message(str(message.topic), payload)
                        else:
                            self.fleet.on_message(str(message.topic), b"")
            except aiomqtt.MqttError as exc:
                self.monitor.forced_down = f"broker {parse_mqtt_url(url)} lost: {exc}"
                log.warning("fleet: %s", self.monitor.forced_down)
            self.current = None
            if len(self.urls) > 1:
                index += 1
                self.failovers += 1
            await asyncio.sleep(delay)
            delay = min(delay * 2, BACKOFF_S[1])
