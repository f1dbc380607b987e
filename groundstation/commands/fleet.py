"""The observers' fleet view: every vehicle on the broker, read-only.

It subscribes to the `gs/{vehicle}/...` mirror that each ground station publishes and serves
a page and `GET /api/fleet` with one entry per vehicle: links, mode and armed state, sigma and
the transition, teleop state, alarms and a small live plot. It sends no command, so it needs
no token to look, even when it listens beyond loopback. Observers load the broker, never an
operator's ground station.

example:
  groundstation fleet --mqtt mqtt://10.0.0.5:1883 --http 0.0.0.0:8100
  groundstation fleet --mqtt mqtt://rmq1:1883,mqtt://rmq2:1883   (fails over to the next)
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal

HELP = "read-only fleet view of every vehicle on the broker"
log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mqtt", required=True, metavar="URL[,URL...]",
                   help="the broker(s) the ground stations mirror to: mqtt://HOST:PORT, several "
                        "comma-separated for a cluster (tried in order, failover to the next)")
    p.add_argument("--http", default="127.0.0.1:8100", metavar="HOST:PORT",
                   help="where the fleet page and /api/fleet listen (default 127.0.0.1:8100)")


def main(args: argparse.Namespace) -> int:
    from groundstation.app import GroundStation
    from groundstation.core.config import Config, ConfigError, build_dataclass
    from groundstation.fleet.service import broker_urls

    try:
        urls = broker_urls(args.mqtt)
    except ValueError as exc:
        raise ConfigError(f"--mqtt: {exc}") from None
    config = build_dataclass(Config, {"mqtt": urls[0], "http": args.http,
                                      "sections": {"fleet": {"brokers": ",".join(urls)}}}, where="")

    async def serve() -> None:
        gs = GroundStation(config, services=["groundstation.fleet"], commands=False)
        await gs.start()
        print(f"fleet view: http://{gs.urls['dashboard'].split('//', 1)[1].rstrip('/')}/fleet "
              f"(API {gs.urls['dashboard']}api/fleet), brokers {', '.join(urls)}", flush=True)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, gs.stopping.set)
        await gs.stopping.wait()
        await gs.stop()

    asyncio.run(serve())
    return 0
