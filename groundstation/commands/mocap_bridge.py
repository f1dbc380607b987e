"""Stream a motion-capture system's rigid bodies to MQTT, in ENU, for the ground station.

    groundstation mocap-bridge --system optitrack --host 192.168.1.20 \\
        --body uav=VSL_UAV --body tip=VSL_TIP --mqtt mqtt://127.0.0.1:1883

publishes `mocap/{vehicle}/{uav,tip}/pose` (QoS 0) and a retained `mocap/{vehicle}/{body}/status`
("tracking" / "lost"). OptiTrack streams Y-up by default (`--up-axis y`); Vicon and Qualisys are
Z-up (`--up-axis z`). Flags win over the `[mocap_bridge]` table of `--config FILE`. See
docs/mocap.md for setting up Motive.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
import tomllib
from pathlib import Path
from typing import Any

from groundstation.core.config import ConfigError

HELP = "motion-capture system (OptiTrack, Vicon, Qualisys, VRPN) -> MQTT poses"

DEFAULTS: dict[str, Any] = {
    "system": "optitrack",
    "host": None,
    "mqtt": "mqtt://127.0.0.1:1883",
    "vehicle": "uav1",
    "up_axis": None,  # per system: y for OptiTrack, z for the others
    "rate_hz": 100.0,
    "bodies": {"uav": "uav", "tip": "tip"},
    "options": {},
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    from groundstation.devices.mocap.bridge import SYSTEMS

    p.add_argument("--config", metavar="FILE", help="TOML file with a [mocap_bridge] table; flags win")
    p.add_argument("--system", choices=SYSTEMS, default=None,
                   help="motion-capture system (default optitrack)")
    p.add_argument("--host", default=None, metavar="HOST",
                   help="the system's address (OptiTrack: the Motive PC's IP address)")
    p.add_argument("--body", action="append", default=[], metavar="ROLE=NAME",
                   help="stream rigid body NAME as ROLE (uav, tip); repeatable "
                        "(default uav=uav, tip=tip)")
    p.add_argument("--mqtt", default=None, metavar="URL",
                   help="MQTT broker: mqtt://HOST:PORT (default mqtt://127.0.0.1:1883), mqtts://...")
    p.add_argument("--vehicle", default=None, metavar="ID", help="vehicle id in the topics (default uav1)")
    p.add_argument("--up-axis", choices=("y", "z"), default=None,
                   help="the system's up axis: y (OptiTrack Motive's default) or z (Vicon, Qualisys)")
    p.add_argument("--rate-hz", type=float, default=None, metavar="N",
                   help="at most N poses per second per body (default 100; 0 = every frame)")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                   help="extra motioncapture option, e.g. interface_ip=192.168.1.5; repeatable")


def _pairs(items: list[str], flag: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ConfigError(f"{flag} {item!r}: write it as KEY=VALUE, e.g. {flag} uav=VSL_UAV")
        out[key.strip()] = value.strip()
    return out


def settings(args: argparse.Namespace) -> dict[str, Any]:
    """Defaults < `[mocap_bridge]` of --config < flags, checked.

    Args:
        args: the parsed command line.
    """
    s: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v) for k, v in DEFAULTS.items()}
    if args.config:
        path = Path(args.config)
        try:
            table = tomllib.loads(path.read_text(encoding="utf-8")).get("mocap_bridge", {})
        except OSError as exc:
            raise ConfigError(f"--config: cannot read {str(path)!r}: {exc.strerror}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {path}: not valid TOML: {exc}") from None
        unknown = sorted(set(table) - set(DEFAULTS))
        if unknown:
            raise ConfigError(f"[mocap_bridge]: unknown key(s) {', '.join(unknown)}; "
                              f"known keys: {', '.join(sorted(DEFAULTS))}")
        for key in ("bodies", "options"):
            if key in table and not isinstance(table[key], dict):
                raise ConfigError(f"[mocap_bridge].{key}: expected a table like {{uav = \"NAME\"}}")
        s.update({k: ({str(a): str(b) for a, b in v.items()} if isinstance(v, dict) else v)
                  for k, v in table.items()})
    for key in ("system", "host", "mqtt", "vehicle", "up_axis", "rate_hz"):
        value = getattr(args, key, None)
        if value is not None:
            s[key] = value
    if args.body:
        s["bodies"] = _pairs(args.body, "--body")
    if args.option:
        s["options"].update(_pairs(args.option, "--option"))
    if s["up_axis"] is None:
        s["up_axis"] = "y" if s["system"] == "optitrack" else "z"
    if s["system"] != "mock" and not s["host"]:
        raise ConfigError(f"--host: give the address of the {s['system']} system, e.g. --host 192.168.1.20")
    try:
        s["rate_hz"] = float(s["rate_hz"])
    except (TypeError, ValueError):
        raise ConfigError(f"rate_hz: {s['rate_hz']!r} is not a number") from None
    if not all(c.isalnum() or c in "-_" for c in str(s["vehicle"])) or not s["vehicle"]:
        raise ConfigError(f"--vehicle {s['vehicle']!r}: use letters, digits, '-' or '_'")
    from groundstation.devices.urls import parse_mqtt_urls

    try:
        parse_mqtt_urls(str(s["mqtt"]))
    except ValueError as exc:
        raise ConfigError(f"--mqtt: {exc}") from None
    return s


def main(args: argparse.Namespace) -> int:
    s = settings(args)
    try:
        import motioncapture  # noqa: F401
    except ImportError:
        print("groundstation mocap-bridge: the motioncapture package is missing: "
              "pip install 'groundstation[mocap]'", file=sys.stderr)
        return 2
    from groundstation.devices.mocap.bridge import MocapBridge

    try:
        bridge = MocapBridge(s["system"], s["host"], s["bodies"], s["mqtt"], vehicle=s["vehicle"],
                             up_axis=s["up_axis"], rate_hz=s["rate_hz"], options=s["options"])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    print(f"mocap-bridge: {s['system']} {s['host'] or ''} -> {s['mqtt']} "
          f"mocap/{s['vehicle']}/{{{','.join(s['bodies'])}}}/pose, up axis {s['up_axis']}", flush=True)
    try:
        asyncio.run(_run(bridge))
    except RuntimeError as exc:
        print(f"groundstation mocap-bridge: {exc}", file=sys.stderr)
        return 2
    return 0


async def _run(bridge: Any) -> None:
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, task.cancel if task else (lambda: None))
    with contextlib.suppress(asyncio.CancelledError):
        await bridge.run()
