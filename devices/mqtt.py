"""MQTT URLs and clients (aiomqtt), shared by every MQTT user in devices/, sim/ and the core.

URLs: `mqtt://HOST:PORT`, `mqtts://HOST:PORT` (TLS), optional `user:password@`; `embedded`
or `embedded://HOST:PORT` means the in-process broker (see `EmbeddedBroker`), which clients
reach at its `HOST:PORT` (default 127.0.0.1:1883).
"""

from __future__ import annotations

import ssl
from dataclasses import dataclass
from typing import Any
from urllib.parse import unquote

import aiomqtt

DEFAULT_EMBEDDED = ("127.0.0.1", 1883)


@dataclass(frozen=True)
class MqttUrl:
    host: str
    port: int
    tls: bool = False
    username: str | None = None
    password: str | None = None
    embedded: bool = False

    def __str__(self) -> str:
        if self.embedded:
            return f"embedded://{self.host}:{self.port}"
        auth = f"{self.username}:***@" if self.username else ""
        return f"{'mqtts' if self.tls else 'mqtt'}://{auth}{self.host}:{self.port}"

    @property
    def client_url(self) -> str:
        """The URL a client uses to reach this broker (embedded -> mqtt://)."""
        auth = ""
        if self.username:
            auth = self.username + (f":{self.password}" if self.password else "") + "@"
        return f"{'mqtts' if self.tls else 'mqtt'}://{auth}{self.host}:{self.port}"


def parse_mqtt_url(url: str) -> MqttUrl:
    """Parse an MQTT URL; ValueError with the accepted forms if it is not one."""
    u = url.strip()
    if u == "embedded":
        return MqttUrl(*DEFAULT_EMBEDDED, embedded=True)
    embedded = u.startswith("embedded://")
    if embedded:
        rest, tls = u[len("embedded://"):], False
    elif u.startswith("mqtts://"):
        rest, tls = u[len("mqtts://"):], True
    elif u.startswith("mqtt://"):
        rest, tls = u[len("mqtt://"):], False
    else:
        raise ValueError(
            f"{url!r} is not an MQTT URL: use embedded, mqtt://HOST:PORT, mqtts://HOST:PORT "
            "or mqtt://user:password@HOST:PORT"
        )
    rest = rest.split("/", 1)[0]
    user = password = None
    if "@" in rest:
        auth, rest = rest.rsplit("@", 1)
        user, _, pw = auth.partition(":")
        user, password = unquote(user), (unquote(pw) if pw else None)
    host, sep, port_s = rest.rpartition(":")
    if not sep:
        host, port_s = rest, ("8883" if tls else "1883")
    try:
        port = int(port_s)
    except ValueError:
        raise ValueError(f"{url!r}: port {port_s!r} is not a number") from None
    if not host:
        raise ValueError(f"{url!r}: no host")
    return MqttUrl(host.strip("[]"), port, tls, user, password, embedded)


def make_client(url: str | MqttUrl, *, identifier: str | None = None,
                will: aiomqtt.Will | None = None, **kwargs: Any) -> aiomqtt.Client:
    """An aiomqtt.Client for `url` (TLS with the system CAs for mqtts://)."""
    u = parse_mqtt_url(url) if isinstance(url, str) else url
    tls_context = ssl.create_default_context() if u.tls else None
    return aiomqtt.Client(
        u.host, u.port, identifier=identifier, username=u.username, password=u.password,
        will=will, tls_context=tls_context, **kwargs,
    )
