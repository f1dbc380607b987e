"""`mocap/{vehicle}/{body}/pose` JSON: `{"t": s, "p": [x, y, z], "q": [w, x, y, z]}`, ENU."""

from __future__ import annotations

import math
from typing import Any

from groundstation.devices.jsonobj import load_object

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

MAX_PAYLOAD = 1024
_POSE_FORMAT = '{{"t":{!r},"p":[{!r},{!r},{!r}],"q":[{!r},{!r},{!r},{!r}]}}'


def encode_pose(t: float, p: Vec3, q: Quat) -> bytes:
    """The pose payload, compact JSON (micrometres, 1e-7 in q: below any system's noise).

    Formatted by hand (float repr is what `json.dumps` writes): three times faster than
    `json.dumps` with custom separators, and the bridge does it for every body of every frame.

    Args:
        t: Unix time of the sample, s.
        p: ENU position, m.
        q: orientation (w, x, y, z), FLU body -> ENU.

    Raises:
        ValueError: a non-finite value (JSON has no NaN; a lost body is not published).
    """
    vals = (round(float(t), 6), round(float(p[0]), 6), round(float(p[1]), 6), round(float(p[2]), 6),
            round(float(q[0]), 7), round(float(q[1]), 7), round(float(q[2]), 7), round(float(q[3]), 7))
    if not all(math.isfinite(v) for v in vals):
        raise ValueError("a pose with a non-finite value cannot be encoded")
    return _POSE_FORMAT.format(*vals).encode()


def _vec(obj: Any, n: int, name: str) -> tuple[float, ...]:
    if not isinstance(obj, list) or len(obj) != n:
        raise ValueError(f"'{name}' must be a list of {n} numbers")
    out = []
    for v in obj:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"'{name}' holds a non-finite or non-numeric value")
        out.append(float(v))
    return tuple(out)


def decode_pose(payload: bytes | str) -> tuple[float, Vec3, Quat]:
    """(t, p, q) from a pose payload; ValueError saying what is wrong (q is normalised)."""
    obj = load_object(payload, MAX_PAYLOAD)  # a pose is ~100 bytes: do not parse a flood
    t = obj.get("t")
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise ValueError("'t' must be a finite number (Unix time, s)")
    p = _vec(obj.get("p"), 3, "p")
    q = _vec(obj.get("q"), 4, "q")
    norm = math.sqrt(sum(v * v for v in q))
    if norm < 1e-6:
        raise ValueError("'q' is not a rotation (zero norm)")
    qn = tuple(v / norm for v in q)
    return float(t), p, qn  # type: ignore[return-value]


# ------------------------------------------------------------------ topics and tracking status

BODIES = ("uav", "tip")
TRACKING = "tracking"
LOST = "lost"
ONLINE = "online"
OFFLINE = "offline"


def pose_topic(vehicle: str, body: str) -> str:
    """`mocap/{vehicle}/{body}/pose` (QoS 0, not retained)."""
    return f"mocap/{vehicle}/{body}/pose"


def status_topic(vehicle: str, body: str) -> str:
    """`mocap/{vehicle}/{body}/status`: retained `"tracking"` or `"lost"` (QoS 1)."""
    return f"mocap/{vehicle}/{body}/status"


def bridge_status_topic(vehicle: str) -> str:
    """`mocap/{vehicle}/status`: retained `"online"` / `"offline"` (the bridge's last will)."""
    return f"mocap/{vehicle}/status"


def parse_pose_topic(topic: str) -> tuple[str, str]:
    """(vehicle, body) of a `mocap/{vehicle}/{body}/pose` topic; ValueError otherwise."""
    parts = topic.split("/")
    if len(parts) != 4 or parts[0] != "mocap" or parts[3] != "pose" or not parts[1] or not parts[2]:
        raise ValueError(f"{topic!r} is not mocap/{{vehicle}}/{{body}}/pose")
    return parts[1], parts[2]


def decode_status(payload: bytes | str) -> str:
    """`"tracking"` or `"lost"` from a status payload (plain text); ValueError otherwise."""
    text = payload.decode("utf-8", "replace") if isinstance(payload, bytes) else payload
    text = text.strip().strip('"')
    if text not in (TRACKING, LOST):
        raise ValueError(f"mocap status {text[:40]!r} is not {TRACKING!r} or {LOST!r}")
    return text
