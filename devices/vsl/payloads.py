"""VSL over MQTT (docs/interfaces.md "VSL over MQTT"): the payloads of the three topics, both ways.

- `vsl/{vehicle}/cmd`: `{"mode": "flexible"|"rigid"}` or `{"sigma": 0..1}`, optional `"id"`
  (text, <= 128 chars) and optional `"t"` (when it was sent: UNIX seconds; the node ignores a
  command too old or from the future, `decode_command_sent`). `encode_command` writes it (the ground station), `decode_command`
  reads it (the node); both apply `target_sigma`, the one home of the "exactly one of mode and
  sigma" rule, which the HTTP body check calls too.
- `vsl/{vehicle}/state`: `t`, `sigma_target`, `sigma`, `encoder`, `motor_target`, `load_n`,
  `moving`, `fault`, `last_cmd_id`, plus the node's extras. `encode_state` (the node) and
  `decode_state` (the ground station).
- `vsl/{vehicle}/status`: `online` / `offline` (retained; `offline` is the node's last will).

Every decoder raises `ValueError` (a `CommandError` for a command) saying what is wrong, never
anything else, so a caller counts a rejection and carries on.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

from groundstation.devices.jsonobj import load_object

MODES: dict[str, float] = {"flexible": 0.0, "rigid": 1.0}
MAX_ID_CHARS = 128
MAX_COMMAND_BYTES = 4096
# What a broker's client may send is bounded before it is parsed or shown (every dashboard frame
# carries the state's `fault` and `last_cmd_id`): a state is ~300 bytes, a fault a sentence.
MAX_STATE_BYTES = 8192
MAX_FAULT_CHARS = 240
ONLINE = b"online"
OFFLINE = b"offline"


class CommandError(ValueError):
    """A `vsl/{vehicle}/cmd` payload (or a request for one) that is refused; the text says why."""


# ---------------------------------------------------------------- command


class Command(NamedTuple):
    """A decoded command: the target and its id (compares equal to `(sigma, id)`)."""

    sigma: float
    id: str | None


def target_sigma(mode: object = None, sigma: object = None) -> float:
    """The target sigma of exactly one of `mode` and `sigma`; CommandError saying what is wrong.

    Args:
        mode: "flexible" (0) or "rigid" (1), or None.
        sigma: a finite number in [0, 1] (not a bool), or None.
    """
    if (mode is None) == (sigma is None):
        raise CommandError("give exactly one of 'mode' (flexible/rigid) and 'sigma' (0..1)")
    if mode is not None:
        if not isinstance(mode, str) or mode not in MODES:
            raise CommandError(f"unknown mode {mode!r}; use 'flexible' or 'rigid'")
        return MODES[mode]
    if isinstance(sigma, bool) or not isinstance(sigma, int | float):
        raise CommandError("'sigma' must be a number in [0, 1]")
    if not math.isfinite(sigma) or not 0.0 <= sigma <= 1.0:
        raise CommandError(f"'sigma' {sigma!r} is outside [0, 1]")
    return float(sigma)


def encode_command(*, mode: str | None = None, sigma: float | None = None,
                   cmd_id: str | None = None, t: float | None = None) -> bytes:
    """The `vsl/{vehicle}/cmd` payload; CommandError when it would be refused by the node.

    Args:
        mode: "flexible" or "rigid" (exactly one of mode and sigma).
        sigma: 0..1.
        cmd_id: echoed by the node as `last_cmd_id`.
        t: when it is sent (UNIX seconds, `time.time()`), so the node can refuse an old one.
    """
    target = target_sigma(mode, sigma)
    if cmd_id is not None and (not isinstance(cmd_id, str) or len(cmd_id) > MAX_ID_CHARS):
        raise CommandError(f"'id' must be a string of at most {MAX_ID_CHARS} characters")
    body: dict[str, object] = {"mode": mode} if mode is not None else {"sigma": target}
    if cmd_id is not None:
        body["id"] = cmd_id
    if t is not None:
        body["t"] = round(float(t), 3)
    return json.dumps(body).encode()


def decode_command(payload: bytes | str) -> Command:
    """The target and id of a `vsl/{vehicle}/cmd` payload; CommandError saying what is wrong."""
    return decode_command_sent(payload)[0]


def decode_command_sent(payload: bytes | str) -> tuple[Command, float | None]:
    """The command and when it was sent (`t`, UNIX seconds; None for a sender that gives none)."""
    try:
        obj = load_object(payload, MAX_COMMAND_BYTES, what="command")
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    cmd_id = obj.get("id")
    if cmd_id is not None and (not isinstance(cmd_id, str) or len(cmd_id) > MAX_ID_CHARS):
        raise CommandError(f"'id' must be a string of at most {MAX_ID_CHARS} characters")
    t = obj.get("t")
    if t is not None and (isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t)):
        raise CommandError("'t' must be a finite number (UNIX seconds)")
    sent = float(t) if t is not None else None
    unknown = set(obj) - {"mode", "sigma", "id", "t"}
    if unknown:
        raise CommandError(f"unknown key(s) {', '.join(sorted(unknown))}; use 'mode' or 'sigma'")
    if ("mode" in obj) == ("sigma" in obj):  # a JSON null counts as given
        raise CommandError("give exactly one of 'mode' (flexible/rigid) and 'sigma' (0..1)")
    if "mode" in obj:
        if obj["mode"] is None:
            raise CommandError("unknown mode None; use 'flexible' or 'rigid'")
        return Command(target_sigma(mode=obj["mode"]), cmd_id), sent
    if obj["sigma"] is None:
        raise CommandError("'sigma' must be a number in [0, 1]")
    return Command(target_sigma(sigma=obj["sigma"]), cmd_id), sent


# ---------------------------------------------------------------- state


@dataclass(frozen=True, slots=True)
class VslState:
    """`vsl/{vehicle}/state` as the onboard node publishes it (the bus's `vsl/state`)."""

    t: float
    sigma_target: float
    sigma: float
    encoder: int
    motor_target: int
    load_n: float
    moving: bool
    fault: str | None
    last_cmd_id: str | None


def state_object(st: VslState, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The state payload as a JSON object: the contract's fields first, then `extra`."""
    obj: dict[str, Any] = {
        "t": st.t, "sigma_target": st.sigma_target, "sigma": st.sigma, "encoder": st.encoder,
        "motor_target": st.motor_target, "load_n": st.load_n, "moving": st.moving,
        "fault": st.fault, "last_cmd_id": st.last_cmd_id,
    }
    if extra:
        obj.update(extra)
    return obj


def encode_state(st: VslState, extra: Mapping[str, Any] | None = None) -> bytes:
    """The `vsl/{vehicle}/state` payload (compact JSON; `extra` e.g. `serial`, `pwm`, `flags`)."""
    return json.dumps(state_object(st, extra), separators=(",", ":")).encode()


def decode_state(payload: bytes | str) -> tuple[VslState, dict[str, Any]]:
    """A `vsl/{vehicle}/state` payload as VslState (and the raw object); ValueError if invalid.

    A payload over `MAX_STATE_BYTES` or a `last_cmd_id` over `MAX_ID_CHARS` is refused; a
    `fault` over `MAX_FAULT_CHARS` is cut to that length, ending in "..." (`fault_truncated`).
    """
    obj = load_object(payload, MAX_STATE_BYTES, what="state")

    def num(name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
        v = obj.get(name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"'{name}' must be a finite number")
        if not lo <= v <= hi:
            raise ValueError(f"'{name}' {v} is outside [{lo}, {hi}]")
        return float(v)

    def integer(name: str) -> int:
        v = obj.get(name)
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"'{name}' must be an integer")
        return v

    def text(name: str) -> str | None:
        v = obj.get(name)
        if v is not None and not isinstance(v, str):
            raise ValueError(f"'{name}' must be text or null")
        return v

    cmd_id = text("last_cmd_id")
    if cmd_id is not None and len(cmd_id) > MAX_ID_CHARS:
        raise ValueError(f"'last_cmd_id' is longer than {MAX_ID_CHARS} characters")
    fault = text("fault")
    if fault is not None and fault_truncated(fault):
        fault = fault[:MAX_FAULT_CHARS - 3] + "..."

    moving = obj.get("moving")
    if not isinstance(moving, bool):
        raise ValueError("'moving' must be true or false")
    st = VslState(
        t=num("t"), sigma_target=num("sigma_target", 0.0, 1.0), sigma=num("sigma", 0.0, 1.0),
        encoder=integer("encoder"), motor_target=integer("motor_target"), load_n=num("load_n"),
        moving=moving, fault=fault, last_cmd_id=cmd_id,
    )
    return st, obj


def fault_truncated(fault: object) -> bool:
    """A state's `fault` text that `decode_state` cuts short (a caller counts those)."""
    return isinstance(fault, str) and len(fault) > MAX_FAULT_CHARS


# ---------------------------------------------------------------- status


def encode_status(online: bool) -> bytes:
    """The retained `vsl/{vehicle}/status` payload (`offline` is also the node's last will)."""
    return ONLINE if online else OFFLINE


def decode_status(payload: bytes | str) -> tuple[bool, str]:
    """(online, the text) of a status payload (a JSON string is accepted); ValueError otherwise."""
    text = payload.decode("utf-8", "replace") if isinstance(payload, bytes) else payload
    text = text.strip().strip('"')
    if text not in ("online", "offline"):
        raise ValueError(f"unknown status {text!r}")
    return text == "online", text


__all__ = [
    "MODES", "OFFLINE", "ONLINE", "Command", "CommandError", "VslState", "decode_command",
    "decode_command_sent", "decode_state", "fault_truncated", "MAX_STATE_BYTES", "MAX_FAULT_CHARS", "decode_status", "encode_command", "encode_state", "encode_status",
    "state_object", "target_sigma",
]
