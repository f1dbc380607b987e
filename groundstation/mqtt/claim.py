"""Who commands a vehicle id on a shared broker: one ground station per `--vehicle`.

Two ground stations started with the same `--vehicle` on one broker (the default is `uav1` for
both) would command each other's VSL link. Each ground station therefore announces itself once a
second on `gs/{vehicle}/claim` (QoS 0, not retained, so a dead one leaves no ghost behind):

    {"instance": "3f2a9c1b7d04", "since": 1766550000.12, "host": "lab-pc", "pid": 4242,
     "dashboard": "http://127.0.0.1:8000/"}

`instance` is random per process; `since` is when it started (or took the vehicle over). A
claim heard from another instance within `timeout_s` is a conflict: both raise
`mqtt.vehicle_claimed`, and the one that claimed later (the larger `since`, the instance as the
tie-break) refuses VSL commands (409 "refused", the reason names the other) until the other goes
quiet, or until the operator takes the vehicle over here (`POST /api/vsl/take-over`): this one's
`since` then moves before the other's, and the other refuses instead.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
import uuid
from dataclasses import dataclass
from typing import Any

from groundstation.devices.jsonobj import load_object

log = logging.getLogger(__name__)

MAX_CLAIM_BYTES = 1024
MAX_TEXT_CHARS = 128
ALARM = "mqtt.vehicle_claimed"


@dataclass
class OtherClaim:
    instance: str
    since: float
    host: str
    pid: int
    dashboard: str
    seen: float  # monotonic


def _text(obj: dict[str, Any], name: str) -> str:
    v = obj.get(name)
    return v[:MAX_TEXT_CHARS] if isinstance(v, str) else ""


class VehicleClaim:
    """This process's claim on `vehicle` and the others heard (see the module docstring).

    Args:
        vehicle: the vehicle id.
        period_s: how often the claim is announced.
        timeout_s: another claim not heard for this long is gone.
    """

    def __init__(self, vehicle: str, period_s: float = 1.0, timeout_s: float = 3.5) -> None:
        self.vehicle = vehicle
        self.topic = f"gs/{vehicle}/claim"
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.instance = uuid.uuid4().hex[:12]
        self.since = time.time()
        self.host = socket.gethostname()[:MAX_TEXT_CHARS]
        self.pid = os.getpid()
        self.dashboard = ""
        self.others: dict[str, OtherClaim] = {}
        self.rejected = 0
        self.take_overs = 0

    def payload(self) -> bytes:
        return json.dumps({"instance": self.instance, "since": self.since, "host": self.host,
                           "pid": self.pid, "dashboard": self.dashboard}).encode()

    def on_message(self, payload: bytes | str) -> None:
        """Take one claim from the broker (ours echoed back is ignored; a bad one is counted)."""
        try:
            obj = load_object(payload, MAX_CLAIM_BYTES, what="claim")
            inst, since, pid = obj.get("instance"), obj.get("since"), obj.get("pid", 0)
            if not isinstance(inst, str) or not 0 < len(inst) <= 64:
                raise ValueError("'instance' must be a short text")
            if isinstance(since, bool) or not isinstance(since, int | float) or not math.isfinite(since):
                raise ValueError("'since' must be a finite number")
        except ValueError:
            self.rejected += 1
            return
        if inst == self.instance:
            return
        if inst not in self.others and len(self.others) >= 16:
            self.rejected += 1  # a flood of made-up instances: the ones heard first are enough
            return
        if inst not in self.others:
            log.warning("another ground station claims vehicle %r on this broker: %s pid %s",
                        self.vehicle, _text(obj, "host"), pid)
        self.others[inst] = OtherClaim(inst, float(since), _text(obj, "host"),
                                       pid if isinstance(pid, int) and not isinstance(pid, bool) else 0,
                                       _text(obj, "dashboard"), time.monotonic())

    def live(self, now: float | None = None) -> list[OtherClaim]:
        """The other claims heard within `timeout_s` (the stale ones are forgotten)."""
        now = time.monotonic() if now is None else now
        for k in [k for k, o in self.others.items() if now - o.seen > self.timeout_s]:
            del self.others[k]
        return list(self.others.values())

    def holder(self) -> OtherClaim | None:
        """The other ground station that holds the vehicle before us, if one does."""
        mine = (self.since, self.instance)
        earlier = [o for o in self.live() if (o.since, o.instance) < mine]
        return min(earlier, key=lambda o: (o.since, o.instance)) if earlier else None

    def refusal(self) -> str | None:
        """Why this ground station must not command the vehicle now (None: it may)."""
        o = self.holder()
        if o is None:
            return None
        return (f"another ground station holds vehicle id {self.vehicle!r} on this broker "
                f"({_who(o)}); restart this one with another --vehicle, or take the vehicle over "
                "with POST /api/vsl/take-over")

    def take_over(self) -> list[OtherClaim]:
        """Claim the vehicle before every other live claim; returns the ones overtaken."""
        others = self.live()
        if others:
            self.since = min(o.since for o in others) - 1.0
        self.take_overs += 1
        return others

    def alarm_text(self) -> str | None:
        """The `mqtt.vehicle_claimed` text while another live claim exists (None: none)."""
        others = self.live()
        if not others:
            return None
        who = "; ".join(_who(o) for o in others)
        if self.holder() is not None:
            return (f"vehicle id {self.vehicle!r} is also used by another ground station on this broker "
                    f"({who}): this one refuses VSL commands until it is resolved")
        return (f"vehicle id {self.vehicle!r} is also used by another ground station on this broker "
                f"({who}): it refuses VSL commands; this one keeps them")

    def state(self) -> dict[str, Any]:
        return {"instance": self.instance, "since": self.since, "commands": self.refusal() is None,
                "others": [{"instance": o.instance, "since": o.since, "host": o.host, "pid": o.pid,
                            "dashboard": o.dashboard} for o in self.live()],
                "rejected": self.rejected, "take_overs": self.take_overs}


def _who(o: OtherClaim) -> str:
    where = f", {o.dashboard}" if o.dashboard else ""
    return f"{o.host or '?'} pid {o.pid}{where}"


__all__ = ["ALARM", "VehicleClaim", "OtherClaim"]
