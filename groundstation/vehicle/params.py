"""The autopilot's parameters: a cache fed by PARAM_VALUE, with list fetch, read and confirmed set.

API (all non-blocking; the cache is fed from the vehicle service's receive path and sends
through its send path):

    params = vehicle_service.params            # a ParamCache, gs.services["vehicle"].params
    value = await params.read("WPNAV_ACCEL", timeout_s=2.0)   # float; ParamError if unknown/no answer
    value = params.get("BATT_LOW_VOLT")        # cached float or None (never waits)
    p = params.entry("BATT_LOW_VOLT")          # cached Param (value, type, index, received) or None
    await params.fetch_all(timeout_s=60.0)     # PARAM_REQUEST_LIST, gaps re-read by index
    params.progress()                          # {"complete", "fetching", "received", "total", ...}
    params.available()                         # a vehicle to ask?
    confirmed = await params.set("WPNAV_ACCEL", 150.0, timeout_s=3.0)  # the echoed float
    unsubscribe = params.watch(callback)       # callback(Param) on every PARAM_VALUE, cached

`ParamError.kind` says what went wrong: "unknown" (no such parameter), "invalid" (a value of
the wrong type or outside the parameter's range), "timeout" (no PARAM_VALUE echo),
"unavailable" (no vehicle), "refused" (the autopilot echoed another value than the one set).

Values are floats as MAVLink carries them (ArduPilot sends integers as their float value, not
byte-packed). A set is type-checked against the parameter's MAV_PARAM_TYPE (an INT8 parameter
takes integers in -128..127, a REAL32 any finite float32) and against `PARAM_RANGES`, a small
table of the ranges ArduCopter's parameter metadata gives for the parameters this project cares
about (no registry package ships ArduPilot's apm.pdef.xml). A set is confirmed when the
autopilot echoes PARAM_VALUE with the value set (compared as float32), retried like commands.
"""

from __future__ import annotations

import asyncio
import logging
import math
import re
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from groundstation.devices.mavlink.link import mavlink

__all__ = ["Param", "ParamCache", "ParamError", "PARAM_RANGES", "INT_RANGES", "valid_name",
           "param_type_name"]

log = logging.getLogger(__name__)

# MAV_PARAM_TYPE -> the integer range it holds; REAL32/REAL64 are the float types
INT_RANGES: dict[int, tuple[int, int]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 255),
    mavlink.MAV_PARAM_TYPE_INT8: (-128, 127),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mavlink.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mavlink.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}

# (min, max) of ArduCopter's parameter metadata (its @Range) for the parameters this project
# sets or watches; the others are checked against their MAVLink type only.
PARAM_RANGES: dict[str, tuple[float, float]] = {
    "WPNAV_ACCEL": (50.0, 500.0),  # cm/s/s
    "WPNAV_SPEED": (20.0, 2000.0),  # cm/s
    "WPNAV_SPEED_UP": (10.0, 1000.0),  # cm/s
    "WPNAV_SPEED_DN": (10.0, 500.0),  # cm/s
    "WPNAV_RADIUS": (5.0, 1000.0),  # cm
    "PSC_JERK_XY": (1.0, 20.0),  # m/s/s/s
    "BATT_CAPACITY": (0.0, 1e6),  # mAh (no upper @Range: a bound against typos)
    "BATT_LOW_VOLT": (0.0, 120.0),  # V
    "BATT_CRT_VOLT": (0.0, 120.0),  # V
    "BATT_LOW_MAH": (0.0, 1e6),  # mAh
    "BATT_CRT_MAH": (0.0, 1e6),  # mAh
    "BATT_ARM_VOLT": (0.0, 120.0),  # V
    "BATT_FS_LOW_ACT": (0.0, 7.0),  # enum: 0 none, 1 land, 2 RTL, ...
    "BATT_FS_CRT_ACT": (0.0, 7.0),
    "BATT_LOW_TIMER": (0.0, 120.0),  # s
    "RTL_ALT": (30.0, 300000.0),  # cm
    "LAND_SPEED": (30.0, 200.0),  # cm/s
    "PILOT_SPEED_UP": (50.0, 500.0),  # cm/s
}

_NAME = re.compile(r"^[A-Za-z0-9_]{1,16}$")
INDEX_UNKNOWN = 65535  # PARAM_VALUE's param_index when it answers a set or a read by name


def valid_name(name: str) -> bool:
    """A MAVLink parameter id: 1..16 characters of letters, digits and `_`."""
    return bool(_NAME.match(name))


def param_type_name(ptype: int) -> str:
    e = mavlink.enums["MAV_PARAM_TYPE"].get(ptype)
    return e.name.removeprefix("MAV_PARAM_TYPE_") if e is not None else f"TYPE({ptype})"


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _shortest(x: float) -> float:
    """A float32 as the shortest decimal that reads back as it (19.8, not 19.799999237060547)."""
    return float(str(np.float32(x)))


def _decode_id(raw: Any) -> str:
    s = raw if isinstance(raw, str) else bytes(raw).decode("ascii", "replace")
    return s.split("\x00", 1)[0]


class ParamError(Exception):
    """A parameter operation that could not be carried out; `kind` says why (see the module)."""

    def __init__(self, kind: str, detail: str, value: float | None = None) -> None:
        super().__init__(detail)
        self.kind = kind
        self.detail = detail
        self.value = value


@dataclass
class Param:
    """One cached parameter: its value, MAV_PARAM_TYPE, index in the autopilot's table (None
    until a list or an index read has told it), and when it was last received (time.time())."""

    name: str
    value: float
    type: int
    index: int | None
    received: float

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "value": self.value, "type": param_type_name(self.type),
                             "index": self.index, "received": self.received}
        rng = PARAM_RANGES.get(self.name)
        if rng is not None:
            d["range"] = list(rng)
        return d


class ParamCache:
    """The vehicle's parameters, as far as PARAM_VALUE has told them.

    Args:
        send: sends one pymavlink message to the vehicle (the service's send path).
        mav: the link's encoder (`link.mav`), for `param_*_encode`.
        target: returns the vehicle's (sysid, compid), or None when there is no vehicle.
        attempts: sends per read or set (each waits `timeout_s / attempts`).
    """

    def __init__(self, send: Callable[[Any], None], mav: Any,
                 target: Callable[[], tuple[int, int] | None], attempts: int = 3) -> None:
        self._send = send
        self._mav = mav
        self._target = target
        self.attempts = max(1, attempts)
        self.params: dict[str, Param] = {}
        self.total: int | None = None  # param_count, as the autopilot last said
        self._indices: set[int] = set()
        self._waiters: dict[str, list[asyncio.Future[Param]]] = {}
        self._any_value = asyncio.Event()
        self._watchers: list[Callable[[Param], None]] = []
        self._set_locks: dict[str, asyncio.Lock] = {}
        self._fetch: asyncio.Task[None] | None = None
        self.fetch_error: str | None = None
        self.fetches = 0
        self.rerequested = 0  # indices asked again by PARAM_REQUEST_READ after a list
        self.rejected = 0  # malformed PARAM_VALUEs (non-finite, bad name), counted and dropped
        self.reads_in_flight = 0  # the HTTP routes' reads by name under way (they bound it)
        self._fetch_started: float | None = None  # monotonic

    # ------------------------------------------------------------ receive

    def on_param_value(self, m: Any) -> None:
        """Feed one PARAM_VALUE from the vehicle (the service's receive path calls this)."""
        name = _decode_id(m.param_id)
        value = _shortest(float(m.param_value))
        if not valid_name(name) or not math.isfinite(value):
            self.rejected += 1
            return
        count, index = int(m.param_count), int(m.param_index)
        if 0 < count < INDEX_UNKNOWN:
            if self.total != count:
                if self.total is not None:
                    self._indices = {i for i in self._indices if i < count}
                self.total = count
        idx: int | None = index if index != INDEX_UNKNOWN and (self.total is None or index < self.total) else None
        old = self.params.get(name)
        if idx is None and old is not None:
            idx = old.index
        p = Param(name, value, int(m.param_type), idx, time.time())
        self.params[name] = p
        if idx is not None:
            self._indices.add(idx)
        for fut in self._waiters.pop(name, ()):
            if not fut.done():
                fut.set_result(p)
        self._any_value.set()
        for cb in list(self._watchers):
            try:
                cb(p)
            except Exception:
                log.debug("param watcher failed on %s", name, exc_info=True)

    def watch(self, callback: Callable[[Param], None]) -> Callable[[], None]:
        """Call `callback(Param)` on every PARAM_VALUE; returns the function that stops it."""
        self._watchers.append(callback)

        def stop() -> None:
            if callback in self._watchers:
                self._watchers.remove(callback)
        return stop

    def reset(self) -> None:
        """Forget everything (another vehicle was found)."""
        self.params.clear()
        self._indices.clear()
        self.total = None

    # ------------------------------------------------------------ cached

    def get(self, name: str) -> float | None:
        p = self.params.get(name)
        return p.value if p is not None else None

    def entry(self, name: str) -> Param | None:
        return self.params.get(name)

    @property
    def complete(self) -> bool:
        return self.total is not None and len(self._indices) >= self.total

    @property
    def fetching(self) -> bool:
        return self._fetch is not None and not self._fetch.done()

    def progress(self) -> dict[str, Any]:
        return {"complete": self.complete, "fetching": self.fetching, "received": len(self._indices),
                "total": self.total, "cached": len(self.params), "error": self.fetch_error}

    def since_fetch(self) -> float | None:
        """Seconds since the last list download started (None: never)."""
        return None if self._fetch_started is None else time.monotonic() - self._fetch_started

    def received_count(self) -> int:
        """How many of the list's indices have come (since the last list request)."""
        return len(self._indices)

    def missing(self) -> list[int]:
        if self.total is None:
            return []
        return [i for i in range(self.total) if i not in self._indices]

    # ------------------------------------------------------------ requests

    def available(self) -> bool:
        """True while there is a vehicle to ask (a fresh autopilot heartbeat)."""
        return self._target() is not None

    def _need_target(self) -> tuple[int, int]:
        t = self._target()
        if t is None:
            raise ParamError("unavailable", "no vehicle: no autopilot heartbeat")
        return t

    async def _wait_value(self, name: str, timeout_s: float,
                          accept: Callable[[Param], bool] | None = None) -> Param | None:
        """The next PARAM_VALUE for `name` (that `accept` takes), or None after `timeout_s`."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            left = deadline - loop.time()
            if left <= 0:
                return None
            fut: asyncio.Future[Param] = loop.create_future()
            self._waiters.setdefault(name, []).append(fut)
            try:
                p = await asyncio.wait_for(fut, left)
            except TimeoutError:
                return None
            finally:
                ws = self._waiters.get(name)
                if ws is not None and fut in ws:
                    ws.remove(fut)
                    if not ws:
                        del self._waiters[name]
            if accept is None or accept(p):
                return p

    async def read(self, name: str, timeout_s: float = 3.0) -> float:
        """Ask the autopilot for one parameter by name (PARAM_REQUEST_READ); its float value.

        Raises:
            ParamError: "unknown" (a bad name, or no answer: ArduPilot ignores unknown names),
                "unavailable" (no vehicle).
        """
        return (await self.read_entry(name, timeout_s)).value

    async def read_entry(self, name: str, timeout_s: float = 3.0) -> Param:
        if not valid_name(name):
            raise ParamError("unknown", f"{name!r} is not a parameter name (1-16 letters, digits, _)")
        if self.complete and name not in self.params:  # the whole list is known: no need to ask
            raise ParamError("unknown", f"no parameter {name} in the autopilot's list of {self.total}")
        per = timeout_s / self.attempts
        for _ in range(self.attempts):
            ts, tc = self._need_target()
            waiter = asyncio.ensure_future(self._wait_value(name, per))
            await asyncio.sleep(0)  # the waiter is registered before the answer can arrive
            self._send(self._mav.param_request_read_encode(ts, tc, name.encode(), -1))
            p = await waiter
            if p is not None:
                return p
        if self.complete and name not in self.params:
            raise ParamError("unknown", f"no parameter {name} in the autopilot's list of {self.total}")
        raise ParamError("unknown", f"the autopilot did not answer for {name} in {timeout_s:g} s: "
                         "no such parameter (or the link is down)")

    def check(self, p: Param, value: float) -> float:
        """`value` checked against `p`'s type and known range; the value as it will be sent.

        Raises:
            ParamError: "invalid", saying which rule it breaks.
        """
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ParamError("invalid", f"{p.name}: {value!r} is not a finite number")
        v = float(value)
        ints = INT_RANGES.get(p.type)
        if ints is not None:
            if v != math.floor(v):
                raise ParamError("invalid", f"{p.name} is an integer ({param_type_name(p.type)}); "
                                 f"{value!r} is not")
            if not ints[0] <= v <= ints[1]:
                raise ParamError("invalid", f"{p.name} ({param_type_name(p.type)}) takes "
                                 f"{ints[0]}..{ints[1]}, not {value!r}")
        elif abs(v) > 3.4028234e38:
            raise ParamError("invalid", f"{p.name}: {value!r} does not fit a float32")
        rng = PARAM_RANGES.get(p.name)
        if rng is not None and not rng[0] <= v <= rng[1]:
            raise ParamError("invalid", f"{p.name} takes {rng[0]:g}..{rng[1]:g} "
                             f"(ArduCopter's range), not {value!r}")
        return v

    async def set(self, name: str, value: float, timeout_s: float = 3.0) -> float:
        """Set a parameter (PARAM_SET) and wait for the autopilot's echo; the echoed value.

        The parameter's type comes from the cache, or a read first (which also tells an unknown
        name). Raises ParamError: "unknown", "invalid", "unavailable", "timeout" (no echo),
        "refused" (the autopilot echoed another value: it kept or clamped it).
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        p = self.params.get(name)
        if p is None:
            p = await self.read_entry(name, timeout_s / 2)
        v = self.check(p, value)
        want = _f32(v)
        lock = self._set_locks.setdefault(name, asyncio.Lock())
        async with lock:
            last: Param | None = None
            left_total = max(0.05, deadline - loop.time())
            per = left_total / self.attempts
            for _ in range(self.attempts):
                ts, tc = self._need_target()
                seen: list[Param] = []

                def accept(q: Param, seen: list[Param] = seen) -> bool:
                    seen.append(q)
                    return _f32(q.value) == want
                waiter = asyncio.ensure_future(self._wait_value(name, per, accept))
                await asyncio.sleep(0)
                self._send(self._mav.param_set_encode(ts, tc, name.encode(), v, p.type))
                got = await waiter
                if got is not None:
                    return got.value
                if seen:
                    last = seen[-1]
            if last is not None:
                raise ParamError("refused", f"{name}: the autopilot echoed {last.value:g}, not {v:g}",
                                 value=last.value)
            raise ParamError("timeout", f"{name}: no PARAM_VALUE echo in {timeout_s:g} s "
                             f"({self.attempts} tries)")

    # ------------------------------------------------------------ the whole list

    def start_fetch(self, timeout_s: float = 120.0) -> bool:
        """Start fetching the full list in the background unless one is under way; True if started."""
        if self.fetching:
            return False
        self._fetch = asyncio.get_running_loop().create_task(self.fetch_all(timeout_s), name="params-fetch")
        return True

    async def wait_fetch(self, timeout_s: float) -> bool:
        """Wait (up to `timeout_s`) for the fetch under way; True if the list is complete."""
        task = self._fetch
        if task is not None and not task.done():
            try:
                await asyncio.wait_for(asyncio.shield(task), timeout_s)
            except TimeoutError:
                pass
        return self.complete

    async def fetch_all(self, timeout_s: float = 120.0, quiet_s: float = 1.0, batch: int = 20) -> None:
        """PARAM_REQUEST_LIST, then the gaps by PARAM_REQUEST_READ index until the list is whole.

        `quiet_s` without a PARAM_VALUE ends a burst; then up to `batch` missing indices are asked
        again, and so on until complete or `timeout_s`. Sets `fetch_error` on failure.
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        self.fetches += 1
        self._fetch_started = time.monotonic()
        self.fetch_error = None
        try:
            ts, tc = self._need_target()
        except ParamError as exc:
            self.fetch_error = exc.detail
            return
        self._indices.clear()
        self.total = None
        self._any_value.clear()
        self._send(self._mav.param_request_list_encode(ts, tc))
        list_again_at = loop.time() + max(3 * quiet_s, 2.0)
        while not self.complete:
            left = deadline - loop.time()
            if left <= 0:
                have = len(self._indices)
                self.fetch_error = (f"parameter list incomplete after {timeout_s:g} s: "
                                    f"{have} of {self.total if self.total is not None else '?'}")
                return
            try:
                await asyncio.wait_for(self._any_value.wait(), min(quiet_s, left))
                self._any_value.clear()
                continue  # values still coming: let the burst finish
            except TimeoutError:
                pass
            target = self._target()
            if target is None:
                continue
            ts, tc = target
            if self.total is None:
                if loop.time() >= list_again_at:  # the list request itself was lost
                    self._send(self._mav.param_request_list_encode(ts, tc))
                    list_again_at = loop.time() + max(3 * quiet_s, 2.0)
                continue
            for i in self.missing()[:batch]:
                self.rerequested += 1
                self._send(self._mav.param_request_read_encode(ts, tc, b"", i))
