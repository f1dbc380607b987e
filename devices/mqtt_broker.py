"""The embedded MQTT broker as a process: `python -m groundstation.devices.mqtt_broker --host H --port P`.

Started by `devices.mqtt.EmbeddedBroker(process=True)` (what `groundstation run` and `demo` do
for `--mqtt embedded`). It prints one line on stdout once it listens, `PORT <bound port>`, or
`ERROR <reason>` and exits 2; it stops on SIGTERM or SIGINT, and when its parent dies.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys

from groundstation.devices.mqtt import serve_broker
from groundstation.devices.process import die_with_parent


async def amain(host: str, port: int) -> int:
    stopped = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stopped.set)

    def ready(bound: int) -> None:
        print(f"PORT {bound}", flush=True)

    try:
        await serve_broker(host, port, ready, stopped)
    except Exception as exc:
        print(f"ERROR {exc}", flush=True)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    die_with_parent()
    p = argparse.ArgumentParser(prog="python -m groundstation.devices.mqtt_broker",
                                description="the embedded MQTT broker (started by the ground station)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=1883, help="0: any free port (printed)")
    a = p.parse_args(argv)
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(amain(a.host, a.port))
    return 0


if __name__ == "__main__":
    sys.exit(main())
