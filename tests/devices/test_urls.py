"""devices/urls.py: HOST:PORT, MAVLink connection strings and MQTT URLs, one grammar."""

from __future__ import annotations

import pytest

from groundstation.devices.urls import (
    is_loopback,
    parse_mavlink_url,
    parse_mqtt_url,
    peer_address,
    split_hostport,
)


def test_split_hostport_forms_and_errors() -> None:
    assert split_hostport("127.0.0.1:8000") == ("127.0.0.1", 8000)
    assert split_hostport("[::1]:8000") == ("::1", 8000)
    assert split_hostport("broker.lab", default_port=1883) == ("broker.lab", 1883)
    assert split_hostport("[::1]", default_port=1883) == ("::1", 1883)
    for bad, words in (("localhost", "HOST:PORT"), (":80", "HOST:PORT"), ("h:x", "not a number"),
                       ("h:99999", "0..65535"), ("[::1]x", "HOST:PORT")):
        with pytest.raises(ValueError, match=words) as e:
            split_hostport(bad, "http")
        assert str(e.value).startswith("http: ")


def test_loopback_and_peer() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("10.0.0.1") and not is_loopback("host")
    assert peer_address("0.0.0.0:24003") == ("127.0.0.1", 24003)
    assert peer_address("10.0.0.2:5") == ("10.0.0.2", 5)


def test_parse_url_forms() -> None:
    assert parse_mavlink_url("udpin:0.0.0.0:14550").kind == "udpin"
    assert parse_mavlink_url("udp:0.0.0.0:14550").kind == "udpin"
    ep = parse_mavlink_url("udpout:127.0.0.1:14551")
    assert (ep.kind, ep.host, ep.port) == ("udpout", "127.0.0.1", 14551)
    assert parse_mavlink_url("tcp:10.0.0.2:5760").kind == "tcp"
    assert parse_mavlink_url("tcpin:0.0.0.0:5760").kind == "tcpin"
    ep = parse_mavlink_url("/dev/ttyACM0,57600")
    assert (ep.kind, ep.device, ep.baud) == ("serial", "/dev/ttyACM0", 57600)
    assert parse_mavlink_url("/dev/ttyUSB0").baud == 115200


@pytest.mark.parametrize("bad", ["udpin:14550", "udpout:host:port", "tcp:1.2.3.4:99999",
                                 "http://x", "", "/dev/ttyS0,fast"])
def test_parse_url_rejects_with_a_clear_message(bad: str) -> None:
    with pytest.raises(ValueError) as e:
        parse_mavlink_url(bad)
    assert bad in str(e.value) or "not a MAVLink connection string" in str(e.value)


def test_url_parsing() -> None:
    u = parse_mqtt_url("mqtts://user:p%40ss@broker.lab:8884")
    assert (u.host, u.port, u.tls, u.username, u.password) == ("broker.lab", 8884, True, "user", "p@ss")
    assert "p@ss" not in str(u)
    assert parse_mqtt_url("embedded").client_url == "mqtt://127.0.0.1:1883"
    with pytest.raises(ValueError):
        parse_mqtt_url("http://x")


@pytest.mark.parametrize(("url", "kind", "host", "port"), [
    # MAVSDK's connection URLs (issue 22), beside pymavlink's: the same endpoints
    ("udpin://0.0.0.0:14550", "udpin", "0.0.0.0", 14550),
    ("udpin://:14540", "udpin", "0.0.0.0", 14540),  # no host: every interface
    ("udp://:14540", "udpin", "0.0.0.0", 14540),  # MAVSDK's older name of udpin://
    ("udpout://127.0.0.1:14551", "udpout", "127.0.0.1", 14551),
    ("tcpout://10.0.0.2:5760", "tcp", "10.0.0.2", 5760),
    ("tcp://10.0.0.2:5760", "tcp", "10.0.0.2", 5760),  # MAVSDK's older name of tcpout://
    ("tcpin://0.0.0.0:5760", "tcpin", "0.0.0.0", 5760),
    ("udpin://[::1]:14550", "udpin", "::1", 14550),
])
def test_mavsdk_network_urls(url: str, kind: str, host: str, port: int) -> None:
    ep = parse_mavlink_url(url)
    assert (ep.kind, ep.host, ep.port) == (kind, host, port)
    # the same meaning on an output (MAVSDK's udp:// binds, wherever it is given)
    assert parse_mavlink_url(url, output=True).kind == kind


def test_mavsdk_serial_urls() -> None:
    ep = parse_mavlink_url("serial:///dev/ttyUSB0:57600")
    assert (ep.kind, ep.device, ep.baud) == ("serial", "/dev/ttyUSB0", 57600)
    ep = parse_mavlink_url("serial:///dev/serial/by-id/usb-ArduPilot_fmuv3:921600")
    assert (ep.device, ep.baud) == ("/dev/serial/by-id/usb-ArduPilot_fmuv3", 921600)
    assert parse_mavlink_url("serial:///dev/ttyACM0").baud == 57600  # MAVSDK's default baud
    assert parse_mavlink_url("serial://COM3:115200").device == "COM3"


@pytest.mark.parametrize(("bad", "words"), [
    ("udpout://:14550", "a host to send to"), ("udpin://0.0.0.0", "udpin://HOST:PORT"),
    ("tcpout://h:x", "not a number"), ("serial://", "serial:///dev/ttyUSB0:57600"),
    ("udpin://0.0.0.0:70000", "0..65535"), ("quic://1.2.3.4:5", "MAVSDK's udpin://"),
])
def test_mavsdk_urls_refused_with_the_fix(bad: str, words: str) -> None:
    with pytest.raises(ValueError, match=words) as e:
        parse_mavlink_url(bad, "mavlink")
    assert str(e.value).startswith("mavlink: ")
