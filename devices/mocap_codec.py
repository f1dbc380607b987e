"""`mocap/{vehicle}/{body}/pose` JSON: `{"t": s, "p": [x, y, z], "q": [w, x, y, z]}`, ENU."""

from __future__ import annotations

import json
import math
from typing import Any

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


def encode_pose(t: float, p: Vec3, q: Quat) -> bytes:
    return json.dumps({"t": round(t, 6), "p": [round(v, 6) for v in p],
                       "q": [round(v, 7) for v in q]}, separators=(",", ":")).encode()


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
    try:
        obj = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise ValueError(f"not valid JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise ValueError("payload must be a JSON object")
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
