"""The address grammars of every endpoint: `HOST:PORT`, MAVLink connection strings, MQTT URLs.

One home, so the configuration, the transports and the MQTT clients accept (and refuse, with the
same words) the same strings:

- `split_hostport("127.0.0.1:8000")` -> `("127.0.0.1", 8000)`; `[::1]:8000` for IPv6.
- `parse_mavlink_url`: pymavlink connection strings (`udpin:HOST:PORT`, `udpout:`, `udp:`,
  `udpbcast:`, `tcp:`, `tcpin:`, a serial device `/dev/ttyX[,BAUD]` or a pyserial URL), and
  MAVSDK's URLs beside them (`udpin://HOST:PORT`, `udpout://`, `udp://`, `tcpin://`, `tcpout://`,
  `tcp://`, `serial:///dev/ttyX[:BAUD]`); docs/interfaces.md has the table.
- `parse_mqtt_url`: `mqtt://HOST:PORT`, `mqtts://HOST:PORT` (TLS), optional `user:password@`;
  `embedded` or `embedded://HOST:PORT` for the ground station's own broker (default 127.0.0.1:1883).

Every parser raises `ValueError` naming the value (prefixed with `name` when given) and the fix.
Standard library only: the configuration imports this at start-up.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from urllib.parse import unquote

DEFAULT_EMBEDDED = ("127.0.0.1", 1883)

# pyserial's URL handlers (serial_for_url): a TCP-to-serial bridge, a loopback for tests, ...
SERIAL_URL_SCHEMES = ("socket://", "loop://", "rfc2217://", "spy://", "hwgrep://", "alt://")


def _named(name: str, text: str) -> str:
    return f"{name}: {text}" if name else text


# ---------------------------------------------------------------- HOST:PORT


def split_hostport(value: str, name: str = "", default_port: int | None = None) -> tuple[str, int]:
    """`HOST:PORT` -> (host, port); ValueError naming `name` and the fix.

    Args:
        value: `127.0.0.1:8000`, `[::1]:8000`, `host.lab:1883`.
        name: the setting's name, put in front of the message.
        default_port: the port when `value` has none (otherwise a port is required).
    """
    text = str(value)
    bad = ValueError(_named(name, f"{text!r} is not HOST:PORT; write it like 127.0.0.1:8000"))
    if text.startswith("[") and "]" in text:  # [IPv6] or [IPv6]:PORT
        host, _, rest = text[1:].partition("]")
        if rest.startswith(":"):
            port = rest[1:]
        elif not rest and default_port is not None:
            port = str(default_port)
        else:
            raise bad
    else:
        host, sep, port = text.rpartition(":")
        if not sep:
            if default_port is None:
                raise bad
            host, port = text, str(default_port)
        host = host.strip("[]")
    if not host:
        raise bad
    try:
        p = int(port)
    except ValueError:
        raise ValueError(_named(name, f"port {port!r} in {text!r} is not a number")) from None
    if not 0 <= p <= 65535:
        raise ValueError(_named(name, f"port {p} in {text!r} is outside 0..65535"))
    return host, p


def is_loopback(host: str) -> bool:
    """True for `localhost` and loopback addresses (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def peer_address(value: str, name: str = "") -> tuple[str, int]:
    """Where a local peer sends to reach a socket bound to `value` (0.0.0.0 -> 127.0.0.1)."""
    host, port = split_hostport(value, name)
    return ("127.0.0.1" if host in ("0.0.0.0", "::") else host), port


# ---------------------------------------------------------------- MAVLink


@dataclass(frozen=True)
class Endpoint:
    """A parsed MAVLink connection string."""

    kind: str  # "udpin", "udpout", "tcp", "tcpin", "serial"
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 115200
    broadcast: bool = False  # udpbcast: udpout to a broadcast address


_MAVLINK_PREFIXES = (("udpin:", "udpin"), ("udpout:", "udpout"), ("udp:", "udp"), ("udpbcast:", "udpout"),
                     ("tcpin:", "tcpin"), ("tcp:", "tcp"))


# MAVSDK's connection URLs (mavsdk.mavlink.io, "Connecting to Systems") -> our kinds. Its `udp://`
# and `tcp://` are the older names of `udpin://` and `tcpout://`.
_MAVSDK_SCHEMES = {"udpin://": "udpin", "udpout://": "udpout", "udp://": "udpin", "tcpin://": "tcpin",
                   "tcpout://": "tcp", "tcp://": "tcp", "serial://": "serial"}
MAVSDK_SERIAL_BAUD = 57600  # MAVSDK's default baud rate for `serial://` without one


def _mavsdk_url(u: str, url: str, name: str) -> Endpoint | None:
    """A MAVSDK-style URL as an Endpoint; None if `u` is not one."""
    for scheme, kind in _MAVSDK_SCHEMES.items():
        if not u.startswith(scheme):
            continue
        rest = u[len(scheme):]
        if kind == "serial":  # serial:///dev/ttyUSB0:57600, serial://COM3:57600
            device, sep, baud = rest.rpartition(":")
            if not sep or not baud.isdigit():
                device, baud = rest, str(MAVSDK_SERIAL_BAUD)
            if not device or device.endswith(":"):
                raise ValueError(_named(name, f"{url!r}: expected serial:///dev/ttyUSB0:57600"))
            return Endpoint("serial", device=device, baud=int(baud))
        example = f"{scheme}{'0.0.0.0' if kind in ('udpin', 'tcpin') else '127.0.0.1'}:14550"
        host, sep, port = rest.rpartition(":")
        if not sep or not port:
            raise ValueError(_named(name, f"{url!r}: expected {scheme}HOST:PORT, e.g. {example}"))
        if not host:  # MAVSDK's `udpin://:14540`: every interface
            if kind not in ("udpin", "tcpin"):
                raise ValueError(_named(name, f"{url!r}: a host to send to is needed, e.g. {example}"))
            rest = "0.0.0.0" + rest
        try:
            h, p = split_hostport(rest)
        except ValueError as exc:
            raise ValueError(_named(name, f"{url!r}: {exc}")) from None
        return Endpoint(kind, h, p)
    return None


def is_device_path(url: str) -> bool:
    """An absolute path that is not a regular file is a serial device, as pymavlink has it (a
    udev link like /run/autopilot, or one that is unplugged right now); a regular file is a log."""
    path = url.partition(",")[0]
    return path.startswith("/") and not os.path.isfile(path)


def parse_mavlink_url(url: str, name: str = "", output: bool = False) -> Endpoint:
    """Parse a pymavlink connection string.

    Args:
        url: `udpin:0.0.0.0:14550`, `udpout:127.0.0.1:14550`, `udp:...`, `tcp:HOST:PORT`,
            `tcpin:HOST:PORT`, `/dev/ttyUSB0,57600`, `COM3,57600`, any other absolute path that
            is not a regular file, or a pyserial URL (`socket://HOST:PORT,BAUD`, `loop://`);
            or MAVSDK's form: `udpin://0.0.0.0:14550`, `udpout://HOST:PORT`, `tcpout://HOST:PORT`,
            `tcpin://0.0.0.0:5760`, `serial:///dev/ttyUSB0:57600` (and the older `udp://`, `tcp://`).
        name: the setting's name, put in front of the message.
        output: the string names an output (`--mavlink-out`, MAVProxy's `--out`): there `udp:`
            sends (udpout); on an input (`--mavlink`, `--master`) it listens (udpin).

    Raises:
        ValueError: naming what is wrong and how a correct one looks.
    """
    u = str(url).strip()
    ep = _mavsdk_url(u, url, name)
    if ep is not None:
        return ep
    for prefix, kind in _MAVLINK_PREFIXES:
        if u.startswith(prefix):
            rest = u[len(prefix):]
            if ":" not in rest or not rest.rpartition(":")[0]:
                raise ValueError(_named(name, f"{url!r}: expected {prefix}HOST:PORT, "
                                              f"e.g. {prefix}127.0.0.1:14550"))
            try:
                host, port = split_hostport(rest)
            except ValueError as exc:
                raise ValueError(_named(name, f"{url!r}: {exc}")) from None
            if kind == "udp":
                kind = "udpout" if output else "udpin"
            return Endpoint(kind, host, port, broadcast=prefix == "udpbcast:")
    if u.startswith("/dev/") or u.upper().startswith("COM") or u.startswith(SERIAL_URL_SCHEMES) \
            or is_device_path(u):
        device, _, baud = u.partition(",")
        try:
            b = int(baud) if baud else 115200
        except ValueError:
            raise ValueError(_named(name, f"{url!r}: baud {baud!r} is not a number")) from None
        return Endpoint("serial", device=device, baud=b)
    raise ValueError(_named(name,
        f"{url!r} is not a MAVLink connection string; use udpin:0.0.0.0:14550, udpout:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device like /dev/ttyUSB0,57600 "
        "(or MAVSDK's udpin://0.0.0.0:14550, udpout://HOST:PORT, tcpout://HOST:PORT, "
        "serial:///dev/ttyUSB0:57600; a .tlog file is a log, not a link)"))


# ---------------------------------------------------------------- MQTT


@dataclass(frozen=True)
class MqttUrl:
    """A parsed MQTT URL; `str()` hides the password."""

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


def parse_mqtt_url(url: str, name: str = "") -> MqttUrl:
    """Parse an MQTT URL; ValueError with the accepted forms if it is not one."""
    u = str(url).strip()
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
        raise ValueError(_named(name,
            f"{url!r} is not an MQTT URL: use embedded, mqtt://HOST:PORT, mqtts://HOST:PORT "
            "or mqtt://user:password@HOST:PORT"))
    rest = rest.split("/", 1)[0]
    user = password = None
    if "@" in rest:
        auth, rest = rest.rsplit("@", 1)
        user, _, pw = auth.partition(":")
        user, password = unquote(user), (unquote(pw) if pw else None)
    if not rest:
        raise ValueError(_named(name, f"{url!r}: no host"))
    host, port = split_hostport(rest, name, default_port=8883 if tls else 1883)
    return MqttUrl(host, port, tls, user, password, embedded)


def parse_mqtt_urls(spec: str, name: str = "") -> list[MqttUrl]:
    """One MQTT URL or several, comma-separated (the nodes of a cluster, tried in order).

    ValueError naming the bad one; `embedded` only stands alone (it is a broker we start).
    """
    parts = [s.strip() for s in str(spec).split(",") if s.strip()]
    if not parts:
        raise ValueError(_named(name, "no MQTT URL given"))
    out = [parse_mqtt_url(s, name) for s in parts]
    if len(out) > 1 and any(u.embedded for u in out):
        raise ValueError(_named(name, f"{spec!r}: `embedded` starts a broker here and cannot be one "
                                      "of several; list the cluster's mqtt://HOST:PORT nodes"))
    return out


def mqtt_client_urls(spec: str, name: str = "") -> str:
    """`spec` as the URLs a client connects to (embedded -> mqtt://), comma-separated."""
    return ",".join(u.client_url for u in parse_mqtt_urls(spec, name))


__all__ = ["DEFAULT_EMBEDDED", "SERIAL_URL_SCHEMES", "Endpoint", "MqttUrl", "is_loopback",
           "mqtt_client_urls", "parse_mavlink_url", "parse_mqtt_url", "parse_mqtt_urls", "peer_address", "split_hostport"]
