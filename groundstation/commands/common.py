"""Flags shared by the commands, with the names docs/interfaces.md fixes."""

from __future__ import annotations

import argparse
from typing import Any

from groundstation.core import config as cfg

ENDPOINT_HELP = {
    "vehicle": "vehicle id, part of MQTT topics (default uav1)",
    "mavlink": "autopilot connection, pymavlink style: udpin:0.0.0.0:14550 (default), "
               "udp:HOST:PORT (listens, like MAVProxy's --master), udpout:HOST:PORT, tcp:HOST:PORT, "
               "/dev/ttyACM0,115200, or MAVSDK's udpin://HOST:PORT, tcpout://HOST:PORT, "
               "serial:///dev/ttyUSB0:57600; repeatable: more links to the same autopilot (a radio plus LTE), "
               "de-duplicated, commands on the best live one",
    "mavlink_extra": "further links to the same autopilot, as a repeated --mavlink gives them "
                     "(in the file: `mavlink = [\"/dev/ttyUSB0,57600\", \"udpin:0.0.0.0:14560\"]` or this list); "
                     "de-duplicated, commands on the best live one (docs/interfaces.md)",
    "mavlink_out": "extra MAVLink output for another GCS (QGroundControl, MAVProxy): udp:HOST:PORT "
                   "sends there (like MAVProxy's --out), udpin:HOST:PORT listens, tcpin:HOST:PORT, "
                   "or MAVSDK's udpout://HOST:PORT, udpin://HOST:PORT, tcpin://HOST:PORT; repeatable",
    "leader": "UDP HOST:PORT where the LiCAS AC1 leader stream arrives (default 127.0.0.1:25000; off loopback needs [teleop] leader_allow)",
    "licas": "UDP HOST:PORT of the LiCAS control program's reference port (default 127.0.0.1:23000)",
    "licas_feedback": "UDP HOST:PORT where LiCAS feedback arrives (default 0.0.0.0:24003)",
    "licas_keepalive": "UDP HOST:PORT for LiCAS op-codes and keep-alive (default 127.0.0.1:22000)",
    "mqtt": "MQTT broker: embedded (default: our own broker, started with us; embedded://HOST:0 picks a free "
            "port and prints it), mqtt://HOST:PORT, mqtts://HOST:PORT, mqtt://user:password@HOST:PORT",
    "http": "HOST:PORT of the dashboard and API (default 127.0.0.1:8000); not loopback needs a token",
    "viser": "HOST:PORT of the viser 3D view (default 127.0.0.1:8080)",
    "token_file": "file holding the API bearer token (or set GROUNDSTATION_TOKEN)",
    "record": "record the flight to this MCAP file or directory",
}


METAVARS = {
    "vehicle": "ID", "mavlink": "URL", "mqtt": "URL", "leader": "HOST:PORT", "licas": "HOST:PORT",
    "licas_feedback": "HOST:PORT", "licas_keepalive": "HOST:PORT", "http": "HOST:PORT",
    "viser": "HOST:PORT", "token_file": "FILE", "record": "PATH",
}


def add_config_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML config file; flags win over it")


# MAVProxy's names for the same flags, so a MAVProxy command line carries over.
FLAG_ALIASES = {"mavlink": "--master", "mavlink_out": "--out"}


def add_endpoint_flags(p: argparse.ArgumentParser, names: list[str]) -> None:
    """Add `--NAME` flags (default None, so the config file and env can fill them).

    `--mavlink` also answers to `--master` and `--mavlink-out` to `--out` (MAVProxy's names);
    with `--mavlink` come `--mavlink-signing-key FILE` (the `[mavlink].signing_key_file` key) and
    `--sysid N` (alias `--source-system`, MAVProxy's name; the `[mavlink].sysid` key).
    """
    for name in names:
        flags = ["--" + name.replace("_", "-")]
        if name in FLAG_ALIASES:
            flags.append(FLAG_ALIASES[name])
        if name == "mavlink_out":
            p.add_argument(*flags, dest=name, action="append", default=[], metavar="URL",
                           help=ENDPOINT_HELP[name])
        elif name == "mavlink":  # repeatable: several links to one autopilot (config.load splits it)
            p.add_argument(*flags, dest=name, action="append", default=None, metavar="URL",
                           help=ENDPOINT_HELP[name])
        else:
            p.add_argument(*flags, dest=name, default=None, metavar=METAVARS.get(name, name.upper()), help=ENDPOINT_HELP[name])
        if name == "http":
            p.add_argument("--teleop-http", dest="teleop_http", default=None, metavar="HOST:PORT",
                           help="the teleop relay's own command port (e-stop, enable, disable straight "
                                "to the relay, not through the API's process; the dashboard uses it): "
                                "default the --http host and a free port, 'off' for none "
                                "(the [teleop].command_http key)")
            p.add_argument("--tls-cert", dest="tls_cert", default=None, metavar="FILE",
                           help="serve the dashboard and API over HTTPS/WSS with this PEM certificate "
                                "(with --tls-key; the [web].tls_cert key): for use off loopback")
            p.add_argument("--tls-key", dest="tls_key", default=None, metavar="FILE",
                           help="the PEM private key of --tls-cert (the [web].tls_key key)")
        if name == "mavlink":
            p.add_argument("--mavlink-signing-key", dest="mavlink_signing_key", default=None, metavar="FILE",
                           help="MAVLink 2 signing key file (32 bytes, 64 hex digits or a passphrase "
                                "as in MAVProxy's `signing setup`): sign what we send, drop unsigned "
                                "messages from the autopilot link")
            p.add_argument("--sysid", "--source-system", dest="sysid", type=_system_id, default=None, metavar="N",
                           help="our GCS system id, 1..255 (default 254: QGroundControl and MAVProxy use "
                                "255, MAVSDK 245; the [mavlink].sysid key)")


def _system_id(text: str) -> int:
    """`--sysid`: a MAVLink system id (1..255), or argparse's usage error."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number; a system id is 1..255") from None
    if not 1 <= n <= 255:
        raise argparse.ArgumentTypeError(f"{n} is outside 1..255")
    return n


# flags that set a key of a section table: flag dest -> (table, key)
SECTION_FLAGS = {"sysid": ("mavlink", "sysid"), "mavlink_signing_key": ("mavlink", "signing_key_file"), "teleop_http": ("teleop", "command_http"),
                 "tls_cert": ("web", "tls_cert"), "tls_key": ("web", "tls_key")}


def load_config(args: argparse.Namespace, names: list[str], extra: dict[str, Any] | None = None) -> cfg.Config:
    overrides: dict[str, Any] = {n: getattr(args, n, None) for n in names}
    overrides.update(extra or {})
    for dest, (table, key) in SECTION_FLAGS.items():
        value = getattr(args, dest, None)
        if value:
            sections = dict(overrides.get("sections") or {})
            sections[table] = {**sections.get(table, {}), key: value}
            overrides["sections"] = sections
    return cfg.load(getattr(args, "config", None), overrides)
