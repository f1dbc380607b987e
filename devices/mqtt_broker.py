"""The embedded MQTT broker as a process: `python -m groundstation.devices.mqtt_broker --fd N`.

Started by `devices.mqtt.EmbeddedBroker(process=True)` (what `groundstation run` and `demo` do
for `--mqtt embedded`) through the helper kit (`devices/process.py`): its host and port come in
the channel's init, and it answers READY with `{"port": bound}` once it listens, or
`{"error": reason}` and exits 2. It stops on SIGTERM, when the channel closes (its parent
stopped it or died), and when its parent dies.
"""

from __future__ import annotations

import asyncio
import signal
import socket
import sys
from typing import Any

from groundstation.devices.mqtt import serve_broker
from groundstation.devices.process import helper_failed, helper_main, helper_ready


async def run(chan: socket.socket, init: dict[str, Any]) -> int:
    stopped = asyncio.Event()
    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGTERM, stopped.set)  # a clean stop: the listener closed

    def readable() -> None:
        try:
            if chan.recv(1) == b"":
                stopped.set()  # the parent closed its end, or died
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            stopped.set()

    loop.add_reader(chan.fileno(), readable)

    def ready(bound: int) -> None:
        helper_ready(chan, {"port": bound})

    try:
        await serve_broker(str(init.get("host", "127.0.0.1")), int(init.get("port", 1883)), ready, stopped)
    except Exception as exc:
        helper_failed(chan, str(exc))
        return 2
    finally:
        loop.remove_reader(chan.fileno())
    return 0


if __name__ == "__main__":
    sys.exit(helper_main("mqtt-broker", run, prog="python -m groundstation.devices.mqtt_broker",
                         description="the embedded MQTT broker (started by the ground station)"))
