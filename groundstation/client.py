"""The mission client: drive a ground station from a Python script, over its HTTP/WS API.

The same API the dashboard uses (docs/missions.md has the full reference)::

    import asyncio
    from groundstation.client import connect

    async def main() -> None:
        async with connect("http://127.0.0.1:8000") as gs:
            print((await gs.state())["vehicle"]["mode"])
            await gs.vsl.set("rigid")                 # returns once the MEASURED sigma is ~1
            await gs.vehicle.goto(0.0, 1.0, 1.5)      # ENU m, returns once there
            await gs.record.marker("rigid at the pick-up point")

    asyncio.run(main())

Every failure raises a `GroundStationError` subclass that says which call and why:
`Refused` (409: the vehicle or a safety gate said no), `Timeout` (504, or a wait that did not
complete), `Unavailable` (503: the service or the link behind it is not there), `LinkLost`
(the ground station, or the link a wait depends on, went away), `AuthError` (401: token) and
`InvalidRequest` (422: a bad value, nothing was sent to the vehicle).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import time
from collections.abc import AsyncGenerator, Callable, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass
from typing import Any

import httpx

__all__ = [
    "connect", "Client", "GroundStationError", "Refused", "Timeout", "LinkLost", "Unavailable",
    "AuthError", "InvalidRequest", "AttitudeSample", "PositionSample", "TipSample", "VslSample",
    "LinkStatus",
]

State = dict[str, Any]
Predicate = Callable[[State], bool]


# ---------------------------------------------------------------- errors


# the take-off's answer comes after the climb, plus mode, arming and takeoff acks (the route's
# own TAKEOFF_MARGIN_S is 30 s)
TAKEOFF_ANSWER_MARGIN_S = 35.0


class GroundStationError(Exception):
    """Anything that went wrong talking to the ground station.

    Attributes:
        call: the request, e.g. "POST /api/vehicle/goto" (None for local waits).
        status_code: the HTTP status, if there was an answer.
        detail: the ground station's reason, as it said it.
    """

    def __init__(self, message: str, *, call: str | None = None, status_code: int | None = None,
                 detail: Any = None) -> None:
        super().__init__(message)
        self.call = call
        self.status_code = status_code
        self.detail = detail


class Refused(GroundStationError):
    """The command was refused (409): the autopilot, a pre-arm check or a safety gate said no."""


class Timeout(GroundStationError):
    """No answer in time (504), or what a wait was waiting for did not happen in time."""


class Unavailable(GroundStationError):
    """The service or the link behind a command is not there (503)."""


class LinkLost(GroundStationError):
    """The ground station is unreachable, or a link a wait depends on went down."""


class AuthError(GroundStationError):
    """The ground station wants a valid bearer token (401)."""


class InvalidRequest(GroundStationError):
    """A value was not acceptable (422); nothing was sent to the vehicle."""


_BY_STATUS: dict[int, type[GroundStationError]] = {
    401: AuthError, 403: AuthError, 409: Refused, 422: InvalidRequest, 503: Unavailable, 504: Timeout,
}


def _detail_text(detail: Any) -> str:
    if isinstance(detail, list):  # FastAPI's validation errors
        parts = []
        for d in detail:
            if isinstance(d, dict):
                loc = ".".join(str(x) for x in d.get("loc", []) if x != "body")
                parts.append(f"{loc}: {d.get('msg', d)}" if loc else str(d.get("msg", d)))
            else:
                parts.append(str(d))
        return "; ".join(parts)
    return str(detail)


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidRequest(f"{name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InvalidRequest(f"{name}: {value!r} is not a finite number")
    return v


def _vec(name: str, value: Sequence[float], n: tuple[int, ...] = (2, 3)) -> list[float]:
    try:
        items = list(value)
    except TypeError:
        raise InvalidRequest(f"{name}: expected a list of {' or '.join(map(str, n))} numbers") from None
    if len(items) not in n:
        raise InvalidRequest(f"{name}: expected {' or '.join(map(str, n))} numbers, got {len(items)}")
    return [_finite(f"{name}[{i}]", v) for i, v in enumerate(items)]


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, dict):
            return None
        d = d.get(p)
    return d


# ---------------------------------------------------------------- typed stream items


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """One attitude sample: FLU rad (docs/frames.md), `t` the ground station's Unix time."""

    t: float
    roll: float | None
    pitch: float | None
    yaw: float | None


@dataclass(frozen=True, slots=True)
class PositionSample:
    """The UAV position the ground station believes (mocap, else the autopilot's), ENU m."""

    t: float
    x: float | None
    y: float | None
    z: float | None


@dataclass(frozen=True, slots=True)
class TipSample:
    """The VSL tip: position ENU m and deflection alpha = [alpha_x, alpha_y] rad."""

    t: float
    position: tuple[float | None, float | None, float | None]
    alpha: tuple[float | None, float | None]


@dataclass(frozen=True, slots=True)
class VslSample:
    """The VSL as its node reports it: target and measured sigma (0 flexible, 1 rigid), load."""

    t: float
    sigma_target: float | None
    sigma: float | None
    load_n: float | None


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """One link's health (`links.<name>` of `/api/state`)."""

    name: str
    up: bool
    age_s: float | None
    rate_hz: float
    rx: int
    rejected: int
    detail: str

    @classmethod
    def of(cls, name: str, d: dict[str, Any]) -> LinkStatus:
        return cls(name, bool(d.get("up")), d.get("age_s"), float(d.get("rate_hz") or 0.0),
                   int(d.get("rx") or 0), int(d.get("rejected") or 0), str(d.get("detail") or ""))


def _f(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


# ---------------------------------------------------------------- the client


class Client:
    """A connection to one ground station. Make it with `connect()`.

    Args:
        url: the ground station's base URL, e.g. "http://127.0.0.1:8000".
        token: the API bearer token (default: $GROUNDSTATION_TOKEN, else none).
        timeout_s: the HTTP timeout of each call (a command's own wait is separate).
        poll_s: period of the state polling behind `wait_for`.
        link_grace_s: how long a link must stay down before a wait gives up with `LinkLost`.
    """

    def __init__(self, url: str = "http://127.0.0.1:8000", token: str | None = None,
                 timeout_s: float = 10.0, poll_s: float = 0.05, link_grace_s: float = 1.0) -> None:
        self.url = url.rstrip("/")
        self.token = token if token is not None else (os.environ.get("GROUNDSTATION_TOKEN") or None)
        self.poll_s = poll_s
        self.link_grace_s = link_grace_s
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        self._http = httpx.AsyncClient(base_url=self.url, headers=headers, timeout=timeout_s)
        self.started = time.monotonic()
        self.on_phase: Callable[[str, float], None] | None = self._print_phase
        self.phases: list[tuple[float, str]] = []
        self.vsl = VslApi(self)
        self.vehicle = VehicleApi(self)
        self.telemetry = TelemetryApi(self)
        self.teleop = TeleopApi(self)
        self.record = RecordApi(self)
        self.sim = SimApi(self)
        self.scheduler = SchedulerApi(self)

    async def aclose(self) -> None:
        await self._http.aclose()

    # ------------------------------------------------------------ HTTP

    async def request(self, method: str, path: str, body: dict[str, Any] | None = None,
                      timeout_s: float | None = None) -> dict[str, Any]:
        """One API call; returns the JSON body or raises the matching `GroundStationError`.

        Args:
            method: "GET" or "POST".
            path: "/api/...".
            body: the JSON body of a POST.
            timeout_s: this call's HTTP timeout (default: the client's), for a command that
                answers only when it is done (a take-off).
        """
        call = f"{method} {path}"
        extra: dict[str, Any] = {} if timeout_s is None else {"timeout": timeout_s}
        try:
            r = await self._http.request(method, path, json=body if method != "GET" else None, **extra)
        except httpx.TimeoutException as exc:
            raise Timeout(f"{call}: the ground station did not answer in time ({exc!r})",
                          call=call) from None
        except httpx.TransportError as exc:
            raise LinkLost(f"{call}: ground station unreachable at {self.url}: {exc}", call=call) from None
        return self._answer(call, path, r)

    def _answer(self, call: str, path: str, r: httpx.Response) -> dict[str, Any]:
        """The JSON body of a 2xx/3xx answer, else the matching `GroundStationError`."""
        try:
            data = r.json()
        except (json.JSONDecodeError, ValueError):
            data = {"detail": r.text[:200]}
        if r.status_code < 400:
            return data if isinstance(data, dict) else {"value": data}
        detail = data.get("detail", data) if isinstance(data, dict) else data
        cls = _BY_STATUS.get(r.status_code, GroundStationError)
        if r.status_code == 404:
            cls, detail = Unavailable, f"this ground station has no {path} (service not installed)"
        raise cls(f"{call}: {r.status_code} {_detail_text(detail)}", call=call,
                  status_code=r.status_code, detail=detail)

    async def post(self, path: str, body: dict[str, Any] | None = None,
                   timeout_s: float | None = None) -> dict[str, Any]:
        return await self.request("POST", path, body if body is not None else {}, timeout_s)

    async def state(self) -> State:
        """`GET /api/state`: one snapshot (docs/interfaces.md lists its fields)."""
        return await self.request("GET", "/api/state")

    def _ws_url(self) -> str:
        return "ws" + self.url[len("http"):] + "/ws"

    async def frames(self) -> AsyncGenerator[dict[str, Any], None]:
        """The raw `WS /ws` telemetry frames: `{"type": "frame", "seq", "t", "state": {...},
        "series": {...}}` (the `hello` envelope is skipped). See docs/dashboard.md.

        Raises:
            Unavailable: this ground station has no `/ws` (or refused the connection).
            LinkLost: the stream was closed under us.
        """
        import websockets
        from websockets.exceptions import ConnectionClosed, InvalidHandshake

        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        try:
            ws = await websockets.connect(self._ws_url(), additional_headers=headers, open_timeout=5,
                                          max_size=2**24)
        except (InvalidHandshake, OSError, TimeoutError) as exc:
            raise Unavailable(f"WS /ws: no telemetry stream at {self.url} ({exc})", call="WS /ws") from None
        try:
            while True:
                try:
                    raw = await ws.recv()
                except ConnectionClosed as exc:
                    if exc.rcvd is not None and exc.rcvd.code == 4401:
                        raise AuthError("WS /ws: the ground station wants a valid bearer token",
                                        call="WS /ws", status_code=401) from None
                    raise LinkLost(f"WS /ws: the ground station closed the stream ({exc})",
                                   call="WS /ws") from None
                try:
                    frame = json.loads(raw)
                except (json.JSONDecodeError, TypeError):
                    continue
                if isinstance(frame, dict) and frame.get("type") == "frame" and isinstance(frame.get("state"), dict):
                    yield frame
        finally:
            await ws.close()

    async def _polled(self, rate_hz: float) -> AsyncGenerator[dict[str, Any], None]:
        """`/api/state` polled, shaped like a WS frame (`series` None: only the latest values)."""
        while True:
            st = await self.state()
            yield {"type": "frame", "t": st.get("t"), "state": st, "series": None}
            await asyncio.sleep(1.0 / rate_hz)

    async def _frames_or_polled(self, rate_hz: float) -> AsyncGenerator[dict[str, Any], None]:
        """WS frames, or `/api/state` polled at `rate_hz` where the WebSocket is not there."""
        try:
            gen = self.frames()
            first = await anext(gen)
        except (Unavailable, LinkLost, AuthError, StopAsyncIteration):
            # no WebSocket, or one this client may not read: `/api/state` is open to read
            async for f in self._polled(rate_hz):
                yield f
            return
        try:
            yield first
            async for f in gen:
                yield f
        finally:
            await gen.aclose()

    async def stream(self, rate_hz: float = 20.0) -> AsyncGenerator[State, None]:
        """Live `/api/state` snapshots: from `WS /ws` frames, or `/api/state` polled at `rate_hz`
        when the ground station has no WebSocket.

        Args:
            rate_hz: the polling rate when the ground station has no WebSocket.

        Example::

            async for snap in gs.stream():
                if snap["vsl"]["sigma"] > 0.9:
                    break
        """
        gen = self._frames_or_polled(rate_hz)
        try:
            async for f in gen:
                yield f["state"]
        finally:
            await gen.aclose()

    async def wait_for(self, predicate: Predicate, timeout: float = 10.0, what: str = "condition",  # noqa: ASYNC109 (the documented API name)
                       links: Sequence[str] = ()) -> State:
        """Wait until `predicate(state)` is true on the live stream; returns that state.

        The snapshots come from `WS /ws` (every frame, 25 a second by default); without a
        WebSocket, `/api/state` is polled every `poll_s`.

        Args:
            predicate: a function of the snapshot dict.
            timeout: seconds before `Timeout`.
            what: words for the error message.
            links: link names (`links.<name>.up`) whose loss (down for `link_grace_s`) ends the
                wait with `LinkLost`.

        Example::

            await gs.wait_for(lambda s: s["vehicle"]["position"][2] > 1.0, timeout=20,
                              what="climb above 1 m", links=["mavlink"])
        """
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        last: State = {}
        down_since: dict[str, float] = {}
        gen = self._frames_or_polled(1.0 / max(self.poll_s, 1e-3))
        try:
            while True:
                try:
                    async with asyncio.timeout_at(deadline):
                        last = (await anext(gen))["state"]
                except TimeoutError:
                    raise Timeout(f"waiting for {what}: not reached within {timeout:g} s", detail=last) from None
                now = time.monotonic()
                for name in links:
                    link = _get(last, "links", name) or {}
                    if not link or link.get("up") or link.get("detail") == "not configured":
                        down_since.pop(name, None)
                        continue
                    # A link must stay down for `link_grace_s`: one late message on a busy
                    # machine is not a lost link.
                    first = down_since.setdefault(name, now)
                    if now - first >= self.link_grace_s:
                        age = link.get("age_s")
                        why = link.get("detail") or (f"no data for {age:.1f} s" if age else "no data")
                        raise LinkLost(f"waiting for {what}: the {name} link is down ({why})", detail=link)
                try:
                    if predicate(last):
                        return last
                except (KeyError, TypeError, IndexError):
                    pass  # a field not there yet: keep waiting
                if loop.time() >= deadline:
                    raise Timeout(f"waiting for {what}: not reached within {timeout:g} s", detail=last)
        finally:
            await gen.aclose()

    async def links(self, rate_hz: float = 20.0) -> AsyncGenerator[dict[str, LinkStatus], None]:
        """Every link's health, once per frame: `{"mavlink": LinkStatus(...), ...}`.

        Example::

            async for links in gs.links():
                if not links["vsl"].up:
                    print("VSL node silent:", links["vsl"].detail)
        """
        async for st in self.stream(rate_hz):
            yield {name: LinkStatus.of(name, v) for name, v in (st.get("links") or {}).items()
                   if isinstance(v, dict)}

    async def sleep(self, seconds: float) -> None:
        """Wait, on the mission's clock (wall time against the flying simulator)."""
        await asyncio.sleep(seconds)

    # ------------------------------------------------------------ phases

    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @staticmethod
    def _print_phase(name: str, elapsed_s: float) -> None:
        print(f"[{time.strftime('%H:%M:%S')} +{elapsed_s:7.1f} s] phase: {name}", flush=True)

    async def phase(self, name: str, marker: bool = True) -> None:
        """Announce a mission phase: printed with a timestamp, and a recorder marker.

        Args:
            name: e.g. "approach pick-up".
            marker: also `POST /api/record/marker` (skipped quietly without a recorder).
        """
        t = self.elapsed_s()
        self.phases.append((t, name))
        if self.on_phase is not None:
            self.on_phase(name, t)
        if marker:
            try:
                await self.record.marker(f"phase: {name}")
            except (Unavailable, InvalidRequest):
                pass


class _Api:
    def __init__(self, client: Client) -> None:
        self._c = client


async def _samples(c: Client, key: str, from_state: Callable[[State], list[Any] | None],
                   rate_hz: float) -> AsyncGenerator[list[Any], None]:
    """Every sample of one fast series of the WS frames (`series[key]`, oldest first); polled,
    the latest value of each snapshot (`from_state`) instead."""
    gen = c._frames_or_polled(rate_hz)
    try:
        async for f in gen:
            series = f.get("series")
            if isinstance(series, dict):
                for row in series.get(key) or ():
                    if isinstance(row, list) and row:
                        yield row
            else:
                row = from_state(f["state"])
                if row is not None:
                    yield row
    finally:
        await gen.aclose()


class TelemetryApi(_Api):
    """Typed live streams, in the MAVSDK style: `async for att in gs.telemetry.attitude(): ...`.

    Each comes from `WS /ws` (every sample the ground station received since the previous frame,
    in order), or, without a WebSocket, from `/api/state` polled at `rate_hz` (the latest value).
    """

    async def attitude(self, rate_hz: float = 20.0) -> AsyncGenerator[AttitudeSample, None]:
        """Roll, pitch, yaw (FLU rad) as the autopilot sends them."""
        def now(st: State) -> list[Any] | None:
            a = _get(st, "vehicle", "attitude")
            return [st.get("t"), a.get("roll"), a.get("pitch"), a.get("yaw")] if isinstance(a, dict) else None

        async for r in _samples(self._c, "att", now, rate_hz):
            yield AttitudeSample(float(r[0]), *(_f(v) for v in (r[1:4] + [None] * 3)[:3]))

    async def position(self, rate_hz: float = 20.0) -> AsyncGenerator[PositionSample, None]:
        """The UAV position, ENU m (motion capture when it is there, else the autopilot's)."""
        def now(st: State) -> list[Any] | None:
            p = _get(st, "vehicle", "position")
            return [st.get("t"), *p] if isinstance(p, list) and len(p) == 3 else None

        async for r in _samples(self._c, "uav", now, rate_hz):
            yield PositionSample(float(r[0]), *(_f(v) for v in (r[1:4] + [None] * 3)[:3]))

    async def tip(self, rate_hz: float = 20.0) -> AsyncGenerator[TipSample, None]:
        """The VSL tip position (ENU m) and deflection alpha (rad)."""
        def now(st: State) -> list[Any] | None:
            tip = _get(st, "vsl", "tip") or {}
            p, a = tip.get("position"), tip.get("alpha")
            if not (isinstance(p, list) and isinstance(a, list)):
                return None
            return [st.get("t"), *p, *a]

        async for r in _samples(self._c, "tip", now, rate_hz):
            v = [_f(x) for x in (r[1:6] + [None] * 5)[:5]]
            yield TipSample(float(r[0]), (v[0], v[1], v[2]), (v[3], v[4]))

    async def armed(self, rate_hz: float = 20.0) -> AsyncGenerator[bool, None]:
        """The armed flag: its value now, then each change."""
        last: bool | None = None
        async for st in self._c.stream(rate_hz):
            v = bool(_get(st, "vehicle", "armed"))
            if v != last:
                last = v
                yield v

    async def flight_mode(self, rate_hz: float = 20.0) -> AsyncGenerator[str | None, None]:
        """The autopilot's mode name ("LOITER", "GUIDED", ...): now, then each change."""
        last: Any = object()
        async for st in self._c.stream(rate_hz):
            v = _get(st, "vehicle", "mode")
            if v != last:
                last = v
                yield v


class VslApi(_Api):
    """The Variable Stiffness Link."""

    async def set(self, target: str | float, wait: bool = True, timeout: float = 20.0,  # noqa: ASYNC109 (the documented API name)
                  tolerance: float = 0.05) -> dict[str, Any]:
        """Command the stiffness; with `wait`, return once the MEASURED sigma is there.

        Args:
            target: "rigid" (sigma 1), "flexible" (sigma 0) or a sigma in [0, 1].
            wait: wait for `vsl.sigma` within `tolerance` of the target (a full transition
                takes ~7.8 s).
            timeout: seconds for that wait.
            tolerance: on sigma.

        Returns:
            {"id": command id, "sigma": measured sigma, "elapsed_s": time it took}.

        Example::

            await gs.vsl.set("rigid")
            await gs.vsl.set(0.4, timeout=10)
        """
        if isinstance(target, str):
            if target not in ("rigid", "flexible"):
                raise InvalidRequest(f"vsl.set: {target!r} is not 'rigid', 'flexible' or a sigma")
            body: dict[str, Any] = {"mode": target}
            goal = 1.0 if target == "rigid" else 0.0
        else:
            goal = _finite("sigma", target)
            if not 0.0 <= goal <= 1.0:
                raise InvalidRequest(f"vsl.set: sigma {goal} is outside [0, 1]")
            body = {"sigma": goal}
        t0 = time.monotonic()
        res = await self._c.post("/api/vsl/stiffness", body)
        cmd_id = str(res.get("id", ""))
        if not wait:
            return {"id": cmd_id, "sigma": None, "elapsed_s": 0.0}

        def there(s: State) -> bool:
            v = s["vsl"]
            if cmd_id and v.get("fault") and v.get("last_cmd_id") == cmd_id:
                raise Refused(f"vsl.set({target!r}): the VSL node reports a fault: {v['fault']}",
                              detail=v["fault"])
            return v["sigma"] is not None and abs(float(v["sigma"]) - goal) <= tolerance

        s = await self._c.wait_for(there, timeout, f"measured sigma {goal:g} +- {tolerance:g}",
                                   links=("vsl",))
        return {"id": cmd_id, "sigma": s["vsl"]["sigma"], "elapsed_s": time.monotonic() - t0}

    async def states(self, rate_hz: float = 20.0) -> AsyncGenerator[VslSample, None]:
        """Every VSL state the node sent (target and measured sigma, load cell), in order.

        Example::

            async for v in gs.vsl.states():
                print(f"sigma {v.sigma:.2f} -> {v.sigma_target:.0f}, load {v.load_n:.1f} N")
        """
        def now(st: State) -> list[Any] | None:
            v = st.get("vsl")
            return [st.get("t"), v.get("sigma_target"), v.get("sigma"), v.get("load_n")] if isinstance(v, dict) else None

        async for r in _samples(self._c, "vsl", now, rate_hz):
            yield VslSample(float(r[0]), *(_f(x) for x in (r[1:4] + [None] * 3)[:3]))

    async def sigma(self) -> float | None:
        """The measured sigma now (None before the VSL node is heard)."""
        v = _get(await self._c.state(), "vsl", "sigma")
        return None if v is None else float(v)


class VehicleApi(_Api):
    """The autopilot (ArduPilot Copter)."""

    async def set_mode(self, name: str, wait: bool = True, timeout: float = 5.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Change the flight mode ("LOITER", "GUIDED", "LAND", ...).

        Args:
            name: ArduPilot Copter mode name.
            wait: until the heartbeat reports it.
            timeout: seconds for that wait.
        """
        mode = str(name).upper()
        res = await self._c.post("/api/vehicle/mode", {"mode": mode})
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["mode"] == mode, timeout,
                                   f"mode {mode}", links=("mavlink",))
        return res

    async def arm(self, wait: bool = True, timeout: float = 10.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Arm the motors (refused with the autopilot's reason, e.g. a pre-arm check)."""
        res = await self._c.post("/api/vehicle/arm")
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["armed"] is True, timeout, "armed",
                                   links=("mavlink",))
        return res

    async def disarm(self, wait: bool = True, timeout: float = 10.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Disarm the motors."""
        res = await self._c.post("/api/vehicle/disarm")
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["armed"] is False, timeout, "disarmed",
                                   links=("mavlink",))
        return res

    async def goto(self, x: float, y: float, z: float, wait: bool = True, tolerance: float = 0.2,
                   timeout: float = 60.0, yaw: float | None = None) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Fly to a local position (GUIDED), ENU metres; with `wait`, until within `tolerance`.

        Args:
            x, y, z: the target, ENU m (x east, y north, z up).
            wait: wait until `vehicle.position` is within `tolerance` m of it.
            tolerance: m, 3D distance.
            timeout: seconds for that wait.
            yaw: ENU rad (None keeps the heading).

        Example::

            await gs.vehicle.set_mode("GUIDED")
            await gs.vehicle.goto(2.0, 0.0, 1.5, tolerance=0.1)
        """
        target = [_finite("x", x), _finite("y", y), _finite("z", z)]
        body: dict[str, Any] = dict(zip("xyz", target, strict=True))
        if yaw is not None:
            body["yaw"] = _finite("yaw", yaw)
        res = await self._c.post("/api/vehicle/goto", body)
        if wait:
            def there(s: State) -> bool:
                p = s["vehicle"]["position"]
                return p is not None and math.dist(p, target) <= tolerance

            await self._c.wait_for(there, timeout, f"position {target} +- {tolerance:g} m",
                                   links=("mavlink",))
        return res

    async def takeoff(self, alt_m: float, wait: bool = True, tolerance: float = 0.2,
                      timeout: float = 30.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Take off to `alt_m` above home (`POST /api/vehicle/takeoff`); with `wait`, until the
        vehicle is within `tolerance` m of that height.

        The ground station arms and switches to GUIDED first if needed, and answers once the
        autopilot is near the height (or with its reasons for refusing): the call waits up to
        `timeout` for that answer too.

        Args:
            alt_m: metres above home, > 0.
            wait: wait for the climb.
            tolerance: m, on the height.
            timeout: seconds for the climb (the ground station's wait and this one's).
        """
        alt = _finite("alt_m", alt_m)
        if alt <= 0:
            raise InvalidRequest(f"vehicle.takeoff: alt_m {alt:g} must be above 0")
        limit = _finite("timeout", timeout)
        res = await self._c.post("/api/vehicle/takeoff", {"alt_m": alt, "timeout_s": limit},
                                 timeout_s=limit + TAKEOFF_ANSWER_MARGIN_S)
        if wait:
            def there(s: State) -> bool:
                p = s["vehicle"]["position"]
                return p is not None and abs(float(p[2]) - alt) <= tolerance

            await self._c.wait_for(there, timeout, f"take-off to {alt:g} m +- {tolerance:g} m",
                                   links=("mavlink",))
        return res

    async def land(self, wait: bool = False, timeout: float = 60.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Land where it is (`POST /api/vehicle/land`); with `wait`, until the autopilot
        disarms on touchdown."""
        res = await self._c.post("/api/vehicle/land", {})
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["armed"] is False, timeout,
                                   "landed and disarmed", links=("mavlink",))
        return res

    async def rtl(self) -> dict[str, Any]:
        """Return to launch (`POST /api/vehicle/rtl`)."""
        return await self._c.post("/api/vehicle/rtl", {})

    async def hold(self) -> dict[str, Any]:
        """Hold position where it is (`POST /api/vehicle/hold`)."""
        return await self._c.post("/api/vehicle/hold", {})

    async def kill(self, *, confirm: bool = False) -> dict[str, Any]:
        """Forced disarm, IN THE AIR TOO: the motors stop and the aircraft falls.

        Args:
            confirm: must be `True`; anything else raises `ValueError` and sends nothing.

        Example::

            await gs.vehicle.kill(confirm=True)
        """
        if confirm is not True:
            raise ValueError("vehicle.kill() stops the motors in flight: call it as kill(confirm=True)")
        return await self._c.post("/api/vehicle/kill", {"confirm": True})

    async def position(self) -> list[float] | None:
        """The vehicle's position now, ENU m."""
        p = _get(await self._c.state(), "vehicle", "position")
        return None if p is None else [float(v) for v in p]


class TeleopApi(_Api):
    """The AC1 leader -> LiCAS relay gate.

    `enable`, `disable` and `estop` go to the relay process's own command port when the ground
    station has one (`urls.teleop_commands` in `/api/state`, learned by `connect()`): the
    relay acts without waiting for the API's process. If that port does not answer, the call
    goes through the API as before (`via` in the answer says which: "relay" or absent).
    """

    def __init__(self, client: Client) -> None:
        super().__init__(client)
        self.relay_url: str | None = None

    def learn(self, state: State) -> None:
        """The relay's command URL from a state snapshot, on the host this client reaches."""
        url = _get(state, "urls", "teleop_commands")
        if not isinstance(url, str):
            self.relay_url = None
            return
        try:
            port = httpx.URL(url).port
            self.relay_url = str(httpx.URL(self._c.url).copy_with(port=port, path="/api/teleop/command"))
        except (httpx.InvalidURL, TypeError, ValueError):
            self.relay_url = None

    async def _command(self, op: str, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
        if self.relay_url is not None:
            try:
                r = await self._c._http.post(self.relay_url, json={"op": op, **(body or {})}, timeout=2.0)
            except httpx.HTTPError:
                r = None  # the relay's port is not there (restarting, firewalled): the API
            if r is not None and r.status_code != 503:  # 503: the relay has no token yet
                return self._c._answer(f"POST {path} (the relay's command port)", path, r)
        return await self._c.post(path, body)

    async def enable(self, source: str = "leader") -> dict[str, Any]:
        """Open the gate (the relay aligns, then tracks the leader).

        Args:
            source: "leader" (the AC1 on the leader port) or "virtual" (samples sent with
                `leader()`, e.g. a scripted leader in a mission).
        """
        return await self._command("enable", "/api/teleop/enable", {"source": source})

    async def leader(self, q_left: Sequence[float], q_right: Sequence[float]) -> dict[str, Any]:
        """One virtual leader sample (rad, q1..q4 per arm); needs `enable(source="virtual")`."""
        return await self._c.post("/api/teleop/virtual_leader",
                                  {"q_left": _vec("q_left", q_left, (4,)),
                                   "q_right": _vec("q_right", q_right, (4,))})

    async def disable(self) -> dict[str, Any]:
        """Close the gate: the arms hold."""
        return await self._command("disable", "/api/teleop/disable")

    async def estop(self) -> dict[str, Any]:
        """Emergency stop of the arms."""
        return await self._command("estop", "/api/estop")


class RecordApi(_Api):
    """The MCAP recorder."""

    async def start(self, path: str | None = None) -> dict[str, Any]:
        """Start recording (to `path`, or the ground station's `--record` default)."""
        return await self._c.post("/api/record/start", {"path": path} if path else {})

    async def stop(self) -> dict[str, Any]:
        return await self._c.post("/api/record/stop")

    async def marker(self, text: str) -> dict[str, Any]:
        """A marker in the recording (and on the dashboard's timeline)."""
        return await self._c.post("/api/record/marker", {"text": str(text)})


class SimApi(_Api):
    """Scenario control of the SIMULATOR (refused with `Unavailable` on a real aircraft)."""

    async def online(self) -> bool:
        """True when a simulator answers on this vehicle."""
        try:
            return bool((await self._c.request("GET", "/api/sim")).get("online"))
        except Unavailable:
            return False

    async def impact(self, impulse: Sequence[float]) -> dict[str, Any]:
        """A blow at the VSL tip, N s, ENU: `await gs.sim.impact([3.0, 0.0, 0.0])`."""
        return await self._c.post("/api/sim/impact", {"impulse": _vec("impulse", impulse)})

    async def fan(self, force: Sequence[float], gust_n: float = 0.0, gust_hz: float = 0.5) -> dict[str, Any]:
        """A steady force at the tip, N ENU, plus a gust of `gust_n` at `gust_hz`."""
        return await self._c.post("/api/sim/fan", {"force": _vec("force", force),
                                                   "gust_n": _finite("gust_n", gust_n),
                                                   "gust_hz": _finite("gust_hz", gust_hz)})

    async def fan_off(self) -> dict[str, Any]:
        return await self._c.post("/api/sim/fan", {"off": True})

    async def parcel_attach(self, kg: float = 0.6) -> dict[str, Any]:
        """The tip picks up a parcel of `kg` (adds to the payload)."""
        return await self._c.post("/api/sim/parcel", {"action": "attach", "kg": _finite("kg", kg)})

    async def parcel_release(self) -> dict[str, Any]:
        return await self._c.post("/api/sim/parcel", {"action": "release"})

    async def payload(self, kg: float) -> dict[str, Any]:
        """Set the tip's payload mass (0, 2 for the plate or LiCAS, ...)."""
        return await self._c.post("/api/sim/payload", {"kg": _finite("kg", kg)})


class SchedulerApi(_Api):
    """The autonomous stiffness scheduler."""

    async def enable(self, policy: str | None = None, **thresholds: float) -> dict[str, Any]:
        """Switch automatic stiffness on ("phase", "disturbance" or "combined")."""
        body: dict[str, Any] = {"enabled": True, **thresholds}
        if policy:
            body["policy"] = policy
        return await self._c.post("/api/scheduler", body)

    async def disable(self) -> dict[str, Any]:
        return await self._c.post("/api/scheduler", {"enabled": False})

    async def set_phase(self, phase: str | None) -> dict[str, Any]:
        """Tell the scheduler the mission phase ("pickup", "transit", "release", ...)."""
        return await self._c.post("/api/scheduler/phase", {"phase": phase})

    async def set_targets(self, targets: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Pick-up / release points: [{"kind": "pickup", "x":, "y":, "z":, "radius_m":}, ...]."""
        return await self._c.post("/api/scheduler/phase", {"targets": list(targets)})

    async def status(self) -> dict[str, Any]:
        return await self._c.request("GET", "/api/scheduler")


@asynccontextmanager
async def connect(url: str = "http://127.0.0.1:8000", token: str | None = None,
                  timeout_s: float = 10.0) -> AsyncGenerator[Client, None]:
    """Connect to a ground station; `LinkLost` if nothing answers at `url`.

    Args:
        url: base URL of its HTTP API.
        token: bearer token (needed when it does not listen on loopback).
        timeout_s: HTTP timeout of each call.

    Example::

        async with connect() as gs:
            await gs.teleop.enable()
    """
    client = Client(url, token, timeout_s)
    try:
        client.teleop.learn(await client.state())
        yield client
    finally:
        await client.aclose()
