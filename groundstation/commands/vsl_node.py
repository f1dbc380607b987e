"""Run the onboard VSL node: the VSL Arduino (serial) <-> MQTT, on the aircraft's computer.

  groundstation vsl-node --serial /dev/ttyACM0 --mqtt mqtt://192.168.1.10:1883 --vehicle uav1

Topics (docs/interfaces.md): `vsl/{vehicle}/cmd` in, `vsl/{vehicle}/state` (retained, 25 Hz) and
`vsl/{vehicle}/status` ("online"/"offline", retained, the last will) out. The calibration
(encoder counts of flexible and rigid, maximum safe twist, load-cell offset and scale) comes
from the `[vsl_node]` table of `--config FILE`; see docs/vsl-serial-protocol.md. The serial
URL may also be `socket://HOST:PORT` (a simulated Arduino) or any pyserial URL. Stop it with
Ctrl-C: it publishes "offline" first.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
from typing import TYPE_CHECKING

from groundstation.commands.common import add_config_flag

if TYPE_CHECKING:
    from groundstation.devices.vsl.node import VslNode

HELP = "run the onboard VSL node (VSL Arduino serial <-> MQTT)"

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_config_flag(p)
    p.add_argument("--serial", metavar="URL", default=None,
                   help="pyserial URL of the VSL Arduino: /dev/ttyACM0, socket://HOST:PORT, ... "
                        "(or [vsl_node] serial in the config file)")
    p.add_argument("--mqtt", metavar="URL", default=None,
                   help="MQTT broker: mqtt://HOST:PORT, mqtts://HOST:PORT, mqtt://user:password@HOST:PORT")
    p.add_argument("--vehicle", metavar="ID", default=None, help="vehicle id in the topics (default uav1)")
    p.add_argument("--baudrate", type=int, default=None, help="serial speed (default 115200)")


def main(args: argparse.Namespace) -> int:
    from groundstation.core import config as cfg
    from groundstation.devices.vsl.node import VslNode, VslNodeSettings

    overrides = {"vehicle": args.vehicle, "mqtt": args.mqtt}
    config = cfg.load(getattr(args, "config", None), overrides)
    table = dict(config.sections.get("vsl_node", {}))
    serial_url = args.serial or table.pop("serial", None)
    table.pop("serial", None)
    if not serial_url:
        raise cfg.ConfigError("serial: no serial URL; give --serial /dev/ttyACM0 (or socket://HOST:PORT)")
    if args.baudrate is not None:
        table["baudrate"] = args.baudrate
    options = cfg.build_dataclass(VslNodeSettings, table, where="[vsl_node]")
    from groundstation.devices.urls import mqtt_client_urls, parse_mqtt_urls

    # "embedded" (the default) means the ground station's embedded broker: connect to it
    mqtt_url = mqtt_client_urls(config.mqtt)
    node = VslNode(str(serial_url), mqtt_url, config.vehicle, options)
    log.info("VSL node for %s: serial %s <-> MQTT %s", config.vehicle, serial_url, ', '.join(str(u) for u in parse_mqtt_urls(mqtt_url)))
    return asyncio.run(_run(node))


async def _run(node: VslNode) -> int:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    task = loop.create_task(node.run(), name="vsl-node")
    stopper = loop.create_task(stop.wait())
    await asyncio.wait({task, stopper}, return_when=asyncio.FIRST_COMPLETED)
    stopper.cancel()
    if task.done():
        exc = task.exception()
        log.error("VSL node stopped: %s", exc)
        return 1
    task.cancel()  # run() publishes "offline" on cancellation
    await asyncio.gather(task, return_exceptions=True)
    return 0
