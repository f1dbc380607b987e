"""The fleet as the broker shows it: every vehicle's latest `gs/{vehicle}/...` mirror.

Pure state, no I/O: `Fleet.on_message(topic, payload)` takes one mirror message (as the
ground stations publish them, docs/mqtt.md) and `Fleet.snapshot()` is `GET /api/fleet`. A
payload that is not the JSON the mirror promises is counted in `rejected` and changes nothing.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from groundstation.devices.jsonobj import load_object

TOPIC_FILTER = "gs/+/#"
_TOPIC = re.compile(r"^gs/([A-Za-z0-9_.-]{1,64})/(status|vehicle|vsl|teleop|links|alarms)$")
HISTORY_S = 60.0  # what the per-vehicle plot shows
LAG_SAMPLES = 2000  # the lag percentiles in /api/fleet are over this many mirror messages
STALE_S = 3.0  # no mirror message for this long: shown as silent (the mirror sends 5 Hz)
HISTORY_POINTS = 600  # at the mirror's 5 Hz: two minutes, whatever the clock does


# What a broker's client can make the fleet view hold (it is shown in every fleet frame).
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_VEHICLES = 64


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) else None


@dataclass
class VehicleEntry:
    """What the fleet view keeps of one vehicle."""

    status: str = "unknown"  # online / offline (the ground station's retained status and will)
    vehicle: dict[str, Any] = field(default_factory=dict)
    vsl: dict[str, Any] = field(default_factory=dict)
    teleop: dict[str, Any] = field(default_factory=dict)
    links: dict[str, Any] = field(default_factory=dict)
    alarms: list[dict[str, Any]] = field(default_factory=list)
    last_rx: float = 0.0  # monotonic
    history: deque[tuple[float, float | None, float | None]] = field(
        default_factory=lambda: deque(maxlen=HISTORY_POINTS))  # (t monotonic, sigma, altitude m)


class Fleet:
    """The latest mirror of every vehicle seen on the broker.

    Args:
        clock: monotonic seconds (injected so tests can step it).
        wall: wall-clock seconds, for the lag from a mirror's own `t` (its ground station's clock).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 wall: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self.wall = wall
        self.lags_s: deque[float] = deque(maxlen=LAG_SAMPLES)  # mirror snapshot -> here
        self.vehicles: dict[str, VehicleEntry] = {}
        self.rx = 0
        self.rejected: dict[str, int] = {}

    def _reject(self, reason: str) -> bool:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        return False

    def on_message(self, topic: str, payload: bytes | bytearray | str) -> bool:
        """Take one `gs/{vehicle}/{part}` message; False (and counted) when it is not one."""
        m = _TOPIC.match(topic)
        if m is None:
            return self._reject("topic")
        vid, part = m.group(1), m.group(2)
        if len(payload) > MAX_PAYLOAD_BYTES:
            return self._reject("too_long")  # a mirror section is a few KiB: never a client's flood
        if vid not in self.vehicles and len(self.vehicles) >= MAX_VEHICLES:
            return self._reject("too_many_vehicles")
        raw = payload.decode("utf-8", "replace") if isinstance(payload, bytes | bytearray) else payload
        if part == "status":
            text = raw.strip()
            if text not in ("online", "offline"):
                return self._reject("status")
            value: Any = text
        elif part == "alarms":
            try:
                value = json.loads(raw)
            except (ValueError, RecursionError):
                return self._reject("json")
            if not isinstance(value, list) or not all(isinstance(a, dict) for a in value):
                return self._reject("alarms")
        else:
            try:
                value = load_object(raw)
            except ValueError:
                return self._reject("json")
        entry = self.vehicles.setdefault(vid, VehicleEntry())
        now = self.clock()
        entry.last_rx = now
        self.rx += 1
        setattr(entry, part, value)
        sent = _num(value.get("t")) if isinstance(value, dict) else None
        if sent is not None:
            self.lags_s.append(self.wall() - sent)
        if part != "status":
            # a ground station publishes its mirror only while it runs: a fresh message means
            # online even where the broker has not got its retained `online` (a RabbitMQ cluster
            # keeps retained messages per node, docs/fleet.md)
            entry.status = "online"
        if part == "vsl" or part == "vehicle":
            pos = entry.vehicle.get("position")
            alt = _num(pos[2]) if isinstance(pos, list) and len(pos) == 3 else None
            entry.history.append((now, _num(entry.vsl.get("sigma")), alt))
        return True

    def snapshot(self) -> dict[str, Any]:
        """`GET /api/fleet`: one entry per vehicle seen, keyed by vehicle id."""
        now = self.clock()
        out: dict[str, Any] = {}
        for vid, e in sorted(self.vehicles.items()):
            v, s, t = e.vehicle, e.vsl, e.teleop
            links = {name: bool(h.get("up")) for name, h in e.links.items()
                     if isinstance(h, dict)}
            out[vid] = {
                "status": e.status,
                "online": e.status == "online" and now - e.last_rx < STALE_S,
                "age_s": round(now - e.last_rx, 3),
                "links": links,
                "mode": v.get("mode"),
                "armed": bool(v.get("armed", False)),
                "connected": bool(v.get("connected", False)),
                "battery": v.get("battery"),
                "position": v.get("position"),
                "sigma": _num(s.get("sigma")),
                "sigma_target": _num(s.get("sigma_target")),
                "moving": bool(s.get("moving", False)),
                "progress": s.get("progress"),
                "teleop": {"state": t.get("state"), "reason": t.get("reason", "")},
                "alarms": [a for a in e.alarms if a.get("active", True)],
                "history": [[round(ht - now, 2), hs, ha] for ht, hs, ha in e.history
                            if now - ht <= HISTORY_S],
            }
        return {"vehicles": out, "rx": self.rx, "rejected": dict(self.rejected), "lag_ms": self._lag()}

    def _lag(self) -> dict[str, float | int | None]:
        """Percentiles of the last mirror messages' lag (their `t` to here), ms."""
        xs = sorted(self.lags_s)
        if not xs:
            return {"n": 0, "p50": None, "p99": None, "max": None}

        def q(f: float) -> float:
            return round(1e3 * xs[min(len(xs) - 1, int(f * (len(xs) - 1) + 0.5))], 3)

        return {"n": len(xs), "p50": q(0.5), "p99": q(0.99), "max": round(1e3 * xs[-1], 3)}
