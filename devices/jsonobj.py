"""Decoding a JSON object from an untrusted payload (MQTT, HTTP bodies of devices)."""

from __future__ import annotations

import json
from typing import Any


def load_object(payload: bytes | str, max_bytes: int | None = None, what: str = "payload") -> dict[str, Any]:
    """The JSON object in `payload`; ValueError saying what is wrong (size, syntax, not an object).

    Args:
        payload: the raw bytes or text.
        max_bytes: refuse longer payloads before parsing them (a flood costs nothing then).
        what: how the message names the payload ("command", "payload").
    """
    if max_bytes is not None and len(payload) > max_bytes:
        raise ValueError(f"{what} of {len(payload)} bytes is longer than {max_bytes}")
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"{what} is not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{what} must be a JSON object")
    return obj
