"""Scenario control of the simulator over MQTT: impacts, fans, parcels, payload.

For test scripts and demos only, and namespaced so it can never be mistaken for a vehicle
command: nothing here is a MAVLink message or a `vsl/...` topic, and a real aircraft has no
`sim/{vehicle}/status` "online", so the ground station refuses scenario control there.

| topic | dir | payload |
| --- | --- | --- |
| `sim/{vehicle}/control` | in, QoS 1 | a JSON command (below); optional `"id"` echoed in the ack |
| `sim/{vehicle}/ack` | out, QoS 1 | `{"t", "id", "cmd", "ok", "detail"}` |
| `sim/{vehicle}/status` | out, QoS 1, retained | `"online"`; the last will is `"offline"` |

Commands (SI units, ENU):

- `{"cmd": "impact", "impulse": [x, y, z]}`: a blow at the VSL tip, N s (|J| <= 20).
- `{"cmd": "fan", "force": [x, y, z], "gust_n": 0.0, "gust_hz": 0.5}`: a steady force at the tip,
  N (|F| <= 50), plus a gust amplitude; `{"cmd": "fan", "off": true}` (or `"fan_off"`) stops it.
- `{"cmd": "parcel", "action": "attach", "kg": 0.6}` / `{"cmd": "parcel", "action": "release"}`:
  the tip picks up / lets go of a parcel (adds to / removes from `payload_kg`).
- `{"cmd": "payload", "kg": 2.0}`: set the tip's payload mass (0..6 kg).

A bad command changes nothing and is answered with `"ok": false` and the reason.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import Any, Protocol

import aiomqtt

from groundstation.devices.mqtt import offline_will, run_session
from groundstation.devices.simcontrol import MAX_FAN_N, MAX_IMPULSE_NS, MAX_PARCEL_KG, MAX_PAYLOAD_KG

log = logging.getLogger(__name__)


class ScenarioModel(Protocol):
    """What scenario control needs of `sim.dynamics.FullModel`."""

    payload_kg: float

    def apply_tip_impulse(self, impulse: Any) -> None: ...

    def set_fan(self, force: Any, gust_n: float = 0.0, gust_hz: float = 0.5, seed: int = 0) -> None: ...


class CommandError(ValueError):
    """A scenario command that is not valid; its text goes back in the ack."""


def _number(cmd: dict[str, Any], key: str, default: float | None = None, lo: float = -math.inf,
            hi: float = math.inf) -> float:
    v = cmd.get(key, default)
    if v is None:
        raise CommandError(f"{key} is required")
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise CommandError(f"{key} must be a finite number, got {v!r}")
    if not lo <= v <= hi:
        raise CommandError(f"{key} = {v} is outside [{lo:g}, {hi:g}]")
    return float(v)


def _vector(cmd: dict[str, Any], key: str, max_norm: float) -> list[float]:
    v = cmd.get(key)
    if not isinstance(v, list) or len(v) not in (2, 3):
        raise CommandError(f"{key} must be a list of 2 or 3 numbers (ENU), got {v!r}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise CommandError(f"{key}[{i}] must be a finite number, got {x!r}")
        out.append(float(x))
    if math.hypot(*out) > max_norm:
        raise CommandError(f"|{key}| = {math.hypot(*out):.1f} is above the {max_norm:g} limit")
    return out + [0.0] * (3 - len(out))


class SimControl:
    """The simulator's side of scenario control.

    Args:
        model: the `FullModel` (or anything with `apply_tip_impulse`, `set_fan`, `payload_kg`).
        mqtt_url: the broker, `mqtt://HOST:PORT`.
        vehicle: vehicle id in the topics.
    """

    def __init__(self, model: ScenarioModel, mqtt_url: str, vehicle: str = "uav1") -> None:
        self.model = model
        self.mqtt_url = mqtt_url
        self.vehicle = vehicle
        self.topic_control = f"sim/{vehicle}/control"
        self.topic_ack = f"sim/{vehicle}/ack"
        self.topic_status = f"sim/{vehicle}/status"
        self.parcel_kg = 0.0
        self.fan: dict[str, Any] | None = None
        self.applied = 0
        self.rejected = 0
        self.connected = asyncio.Event()
        self._client: aiomqtt.Client | None = None
        self._task: asyncio.Task[None] | None = None

    # ------------------------------------------------------------ commands, without I/O

    def apply(self, cmd: Any) -> str:
        """Apply one decoded command to the model; its effect in words, or CommandError."""
        if not isinstance(cmd, dict):
            raise CommandError("a command is a JSON object like {\"cmd\": \"impact\", ...}")
        kind = cmd.get("cmd")
        if kind == "impact":
            j = _vector(cmd, "impulse", MAX_IMPULSE_NS)
            self.model.apply_tip_impulse(j)
            return f"impact {j} N s at the tip"
        if kind == "fan_off" or (kind == "fan" and cmd.get("off") is True):
            self.model.set_fan([0.0, 0.0, 0.0], 0.0, 0.5)
            self.fan = None
            return "fan off"
        if kind == "fan":
            f = _vector(cmd, "force", MAX_FAN_N)
            gust = _number(cmd, "gust_n", 0.0, 0.0, MAX_FAN_N)
            hz = _number(cmd, "gust_hz", 0.5, 0.01, 20.0)
            seed = int(_number(cmd, "seed", 0, 0, 2**31))
            self.model.set_fan(f, gust_n=gust, gust_hz=hz, seed=seed)
            self.fan = {"force": f, "gust_n": gust, "gust_hz": hz}
            return f"fan {f} N, gust {gust:g} N at {hz:g} Hz"
        if kind == "parcel":
            action = cmd.get("action")
            if action == "attach":
                kg = _number(cmd, "kg", 0.6, 0.0, MAX_PARCEL_KG)
                if self.parcel_kg > 0:
                    raise CommandError(f"a {self.parcel_kg:g} kg parcel is already attached")
                self.parcel_kg = kg
                self.model.payload_kg = float(self.model.payload_kg) + kg
                return f"parcel {kg:g} kg attached (payload {self.model.payload_kg:g} kg)"
            if action == "release":
                if self.parcel_kg <= 0:
                    raise CommandError("no parcel is attached")
                self.model.payload_kg = max(0.0, float(self.model.payload_kg) - self.parcel_kg)
                self.parcel_kg = 0.0
                return f"parcel released (payload {self.model.payload_kg:g} kg)"
            raise CommandError(f"parcel action must be 'attach' or 'release', got {action!r}")
        if kind == "payload":
            kg = _number(cmd, "kg", None, 0.0, MAX_PAYLOAD_KG)
            self.model.payload_kg = kg + self.parcel_kg
            return f"payload {kg:g} kg"
        raise CommandError(f"unknown cmd {kind!r}: use impact, fan, fan_off, parcel or payload")

    def handle(self, payload: bytes) -> dict[str, Any]:
        """Decode, apply and build the ack of one `sim/{vehicle}/control` message."""
        cmd: Any = None
        try:
            cmd = json.loads(payload)
            detail = self.apply(cmd)
            ok = True
            self.applied += 1
        except (CommandError, json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
            ok, detail = False, str(exc) if isinstance(exc, CommandError) else f"not JSON: {exc}"
            self.rejected += 1
        ident = cmd.get("id") if isinstance(cmd, dict) and isinstance(cmd.get("id"), str) else None
        kind = cmd.get("cmd") if isinstance(cmd, dict) and isinstance(cmd.get("cmd"), str) else None
        return {"t": time.time(), "id": ident, "cmd": kind, "ok": ok, "detail": detail}

    # ------------------------------------------------------------ MQTT

    async def start(self) -> None:
        """Connect (in the background, retrying) and wait up to 2 s for the first connection."""
        self._task = asyncio.get_running_loop().create_task(self._run(), name="sim.control")
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.connected.wait(), 2.0)

    async def stop(self) -> None:
        """Say "offline" (retained), disconnect."""
        client = self._client
        if client is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.publish(self.topic_status, "offline", qos=1, retain=True), 1.0)
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def _run(self) -> None:
        async def on_connect(client: aiomqtt.Client) -> None:
            self._client = client
            await client.subscribe(self.topic_control, qos=1)
            await client.publish(self.topic_status, "online", qos=1, retain=True)
            self.connected.set()

        async def serve(client: aiomqtt.Client) -> None:
            async for msg in client.messages:
                ack = self.handle(bytes(msg.payload) if isinstance(msg.payload, bytes | bytearray)
                                  else str(msg.payload).encode())
                log.info("sim control: %s", ack["detail"])
                await client.publish(self.topic_ack, json.dumps(ack), qos=1)

        def on_disconnect(exc: BaseException | None) -> None:
            self._client = None
            self.connected.clear()

        # a broker that is not there yet: back off, quietly
        await run_session(
            self.mqtt_url, serve, identifier=f"sim-control-{self.vehicle}",
            will=offline_will(self.topic_status),
            on_connect=on_connect, on_disconnect=on_disconnect,
            backoff_min_s=0.5, backoff_max_s=8.0, name="sim control", logger=log,
            log_level=logging.WARNING)
