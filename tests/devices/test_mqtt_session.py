"""devices.mqtt.run_session, the one reconnect loop, against a real broker stopped and restarted."""

from __future__ import annotations

import asyncio
import time
import uuid

import aiomqtt

from groundstation.devices.mqtt import BrokerError, make_client, run_session
from tests.brokers import BrokerHandle
from tests.devices.vsl.test_vsl_node import wait_for


async def start_again(broker: BrokerHandle, timeout_s: float = 15.0) -> None:
    """Restart a stopped broker on its port; the old listener may take a moment to close."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            broker.start()
            return
        except BrokerError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.1)


async def test_session_reconnects_resubscribes_and_says_goodbye(mqtt_broker: BrokerHandle) -> None:
    base = f"t{uuid.uuid4().hex[:6]}"
    connects: list[aiomqtt.Client] = []
    errors: list[BaseException | None] = []
    got: list[bytes] = []

    async def on_connect(c: aiomqtt.Client) -> None:
        connects.append(c)
        await c.subscribe(f"{base}/in", qos=1)
        await c.publish(f"{base}/status", b"online", qos=1, retain=True)

    async def serve(c: aiomqtt.Client) -> None:
        async for msg in c.messages:
            assert msg.topic.matches(f"{base}/+")
            got.append(bytes(msg.payload))  # type: ignore[arg-type]

    async def goodbye(c: aiomqtt.Client) -> None:
        await c.publish(f"{base}/status", b"bye", qos=1, retain=True)

    task = asyncio.create_task(run_session(
        mqtt_broker.url, serve, identifier=f"{base}-s",
        will=aiomqtt.Will(f"{base}/status", b"offline", qos=1, retain=True),
        on_connect=on_connect, on_disconnect=errors.append, goodbye=goodbye, goodbye_timeout_s=30,
        backoff_min_s=0.05, backoff_max_s=0.2, keepalive=5, timeout=3.0))
    try:
        await wait_for(lambda: connects, timeout_s=15, what="first connection")
        async with make_client(mqtt_broker.url, identifier=f"{base}-p") as p:
            await p.publish(f"{base}/in", b"one", qos=1)
        await wait_for(lambda: got == [b"one"], timeout_s=15, what="first message")

        mqtt_broker.stop()
        await wait_for(lambda: errors and isinstance(errors[-1], aiomqtt.MqttError), timeout_s=15,
                       what="the loss reported")
        await start_again(mqtt_broker)
        await wait_for(lambda: len(connects) >= 2, timeout_s=30, what="reconnected")
        # subscribed again by on_connect: a message after the restart arrives
        async with make_client(mqtt_broker.url, identifier=f"{base}-p2") as p:
            await p.publish(f"{base}/in", b"two", qos=1)
        await wait_for(lambda: got[-1:] == [b"two"], timeout_s=15, what="message after reconnect")
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    assert task.cancelled()
    assert errors[-1] is None  # a cancellation is a clean end
    async with make_client(mqtt_broker.url, identifier=f"{base}-o") as o:
        await o.subscribe(f"{base}/status", qos=1)
        async for msg in o.messages:
            assert msg.payload == b"bye"  # the goodbye ran before the connection closed
            break


async def test_session_returns_when_serve_returns(mqtt_broker: BrokerHandle) -> None:
    seen: list[BaseException | None] = []

    async def serve(c: aiomqtt.Client) -> None:
        await c.publish("x/done", b"1", qos=1)

    await asyncio.wait_for(run_session(mqtt_broker.url, serve, on_disconnect=seen.append), 30)
    assert seen == [None]
