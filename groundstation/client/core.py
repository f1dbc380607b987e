"""The client's core: one connection to a ground station's HTTP/WS API (`Client`), and our own
domains over it (`vsl`, `vehicle`, `teleop`, `record`, `scheduler`, `sim`). MAVSDK's plugins
(`telemetry`, `action`, `param`, `core`) are in their own modules; `groundstation.client`
exports all of it (docs/missions.md).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import time
from collections.abc import AsyncGenerator, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import httpx

from groundstation.client.errors import (
    AuthError,
    GroundStationError,
    InvalidRequest,
    LinkLost,
    NotFound,
    Refused,
    Timeout,
    Unavailable,
    error_for,
)
from groundstation.client.telemetry import (
    AttitudeSample,
    ConnectionState,
    PositionSample,
    Telemetry,
    TipSample,
    _get,
)

__all__ = [
    "Client", "GroundStationError", "Refused", "Timeout", "LinkLost", "Unavailable",
    "NotFound", "AuthError", "InvalidRequest", "AttitudeSample", "PositionSample", "TipSample",
    "VslSample", "LinkStatus", "Core",
]

# the take-off's operation ends after the climb, plus mode, arming and takeoff acks (the
# station's own margin is 30 s)
TAKEOFF_ANSWER_MARGIN_S = 35.0
OPERATION_POLL_S = 0.25  # GET /api/operations/{id} this often without a WebSocket
OPERATION_CHECK_S = 5.0  # and this often with one (its event is the signal; this the safety net)

State = dict[str, Any]
Predicate = Callable[[State], bool]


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


# ---------------------------------------------------------------- typed stream items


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


class _Decimator:
    """Keeps about `rate_hz` of a stream's items a second, on the items' own time stamps.

    Each kept item moves the next due time on by one period (not to now + a period), so a
    10 Hz request over 25 Hz frames keeps 10 a second on average, not every third frame
    (8.3 Hz); a gap longer than a period does not bunch the items after it. An item with no
    usable time stamp is kept (nothing to thin it by)."""

    def __init__(self, rate_hz: float) -> None:
        rate = float(rate_hz)
        self.period = 1.0 / rate if math.isfinite(rate) and rate > 0 else 0.0
        self.due: float | None = None

    def __call__(self, t: Any) -> bool:
        if self.period <= 0.0:
            return True
        try:
            now = float(t)
        except (TypeError, ValueError):
            return True
        if not math.isfinite(now):
            return True
        if self.due is None or now < self.due - 1.0:  # the first, or the station's clock went back
            self.due = now + self.period
            return True
        if now + 1e-9 < self.due:
            return False
        self.due = self.due + self.period if now < self.due + self.period else now + self.period
        return True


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
        from groundstation.client.action import Action
        from groundstation.client.param import Param

        self.vsl = VslApi(self)
        self.vehicle = VehicleApi(self)
        self.telemetry = Telemetry(self)  # MAVSDK's plugins over the same connection
        self.action = Action(self)
        self.param = Param(self)
        self.core = Core(self)
        self.teleop = TeleopApi(self)
        self.record = RecordApi(self)
        self.sim = SimApi(self)
        self.scheduler = SchedulerApi(self)

    async def aclose(self) -> None:
        await self._http.aclose()

    # ------------------------------------------------------------ HTTP

    async def request(self, method: str, path: str, body: dict[str, Any] | None = None,
                      timeout_s: float | None = None, *, own: bool = False) -> dict[str, Any]:
        """One API call; returns the JSON body or raises the matching `GroundStationError`.

        Args:
            method: "GET", "POST", "PUT".
            path: "/api/..." (a query string may follow).
            body: the JSON body of a POST or PUT.
            timeout_s: this call's HTTP timeout (default: the client's).
            own: the path is one of the client's own calls: a "no route" 404 under it means
                the service is not installed (`Unavailable`); for any other path it is a
                mistyped one (`NotFound`).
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
        return self._answer(call, path, r, own=own)

    def _answer(self, call: str, path: str, r: httpx.Response, own: bool = True) -> dict[str, Any]:
        """The JSON body of a 2xx/3xx answer, else the matching `GroundStationError`."""
        try:
            data = r.json()
        except (json.JSONDecodeError, ValueError):
            data = {"detail": r.text[:200]}
        if r.status_code < 400:
            return data if isinstance(data, dict) else {"value": data}
        raise error_for(call, path, r.status_code, data, known_path=own)

    async def post(self, path: str, body: dict[str, Any] | None = None,
                   timeout_s: float | None = None) -> dict[str, Any]:
        """`POST path` with a JSON body (default `{}`); errors as `request`'s."""
        return await self.request("POST", path, body if body is not None else {}, timeout_s)

    async def _post(self, path: str, body: dict[str, Any] | None = None,
                    timeout_s: float | None = None) -> dict[str, Any]:
        return await self.request("POST", path, body if body is not None else {}, timeout_s, own=True)

    async def _get(self, path: str, timeout_s: float | None = None) -> dict[str, Any]:
        return await self.request("GET", path, None, timeout_s, own=True)

    # ------------------------------------------------------------ operations

    async def operation(self, op: dict[str, Any] | str, timeout: float = 120.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Wait for an operation (a 202's body, or its id) to end; returns its `result`.

        The end comes as the `WS /ws` `{"type": "operation"}` message (with a `GET
        /api/operations/{id}` every few seconds as a safety net), or, without a WebSocket, by
        polling that GET. A failed operation raises what its problem maps to (`Refused`,
        `Timeout`, `Unavailable`, ...), exactly as the synchronous call would have.
        """
        return await self.until_operation_or(op, None, timeout, "")  # type: ignore[return-value]

    async def until_operation_or(self, op: dict[str, Any] | str, predicate: Predicate | None,
                                 timeout: float, what: str) -> dict[str, Any] | State:  # noqa: ASYNC109
        """The operation's `result` once it ended well, or the first state with `predicate`
        (None: only the operation), whichever comes first; a failed operation raises."""
        op_id = op if isinstance(op, str) else str(op["id"])
        location = f"/api/operations/{op_id}"
        kind = op.get("kind", "operation") if isinstance(op, dict) else "operation"
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout

        def ended(cur: dict[str, Any]) -> dict[str, Any] | None:
            if cur.get("id") != op_id or cur.get("state") == "running":
                return None
            if cur.get("state") == "succeeded":
                return cur.get("result") or {}
            prob = cur.get("problem") or {}
            raise error_for(f"operation {kind} ({location})", location, int(prob.get("status") or 500),
                            prob, known_path=True)

        def check(st: State | None) -> State | None:
            if predicate is None or st is None:
                return None
            try:
                return st if predicate(st) else None
            except (KeyError, TypeError, IndexError):
                return None

        gen = self._ws_messages()
        try:
            first = await anext(gen)
        except (Unavailable, LinkLost, AuthError, StopAsyncIteration):
            first = None
        try:
            last_get = -1e9
            while True:
                now = loop.time()
                if now - last_get >= (OPERATION_CHECK_S if first is not None else OPERATION_POLL_S):
                    last_get = now
                    res = ended(await self._get(location))
                    if res is not None:
                        return res
                    if first is None:
                        got = check(await self.state() if predicate is not None else None)
                        if got is not None:
                            return got
                left = deadline - loop.time()
                if left <= 0:
                    raise Timeout(f"waiting for the {kind} operation {op_id}"
                                  + (f" or {what}" if what else "") + f": not within {timeout:g} s",
                                  call=f"GET {location}")
                if first is None:
                    await asyncio.sleep(min(left, OPERATION_POLL_S))
                    continue
                try:
                    async with asyncio.timeout(min(left, OPERATION_CHECK_S)):
                        msg = await anext(gen)
                except TimeoutError:
                    continue
                except (LinkLost, StopAsyncIteration):
                    first = None  # the stream went away: poll
                    continue
                if msg.get("type") == "operation" and isinstance(msg.get("operation"), dict):
                    res = ended(msg["operation"])
                    if res is not None:
                        return res
                elif msg.get("type") == "frame":
                    got = check(msg.get("state"))
                    if got is not None:
                        return got
        finally:
            await gen.aclose()

    async def state(self) -> State:
        """`GET /api/state`: one snapshot (docs/interfaces.md lists its fields)."""
        return await self.request("GET", "/api/state")

    def _ws_url(self) -> str:
        return "ws" + self.url[len("http"):] + "/ws"

    async def _ws_messages(self) -> AsyncGenerator[dict[str, Any], None]:
        """Every `WS /ws` message (frames, operation ends), the `hello` first.

        Raises:
            Unavailable: this ground station has no `/ws` (or refused the connection).
            AuthError: it wants a (valid) token.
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
                    msg = json.loads(raw)
                except (json.JSONDecodeError, TypeError):
                    continue
                if isinstance(msg, dict):
                    yield msg
        finally:
            await ws.close()

    async def frames(self) -> AsyncGenerator[dict[str, Any], None]:
        """The raw `WS /ws` telemetry frames: `{"type": "frame", "seq", "t", "state": {...},
        "series": {...}}` (the `hello` and operation messages are skipped). See docs/dashboard.md.

        Raises:
            Unavailable: this ground station has no `/ws` (or refused the connection).
            LinkLost: the stream was closed under us.
        """
        gen = self._ws_messages()
        try:
            async for msg in gen:
                if msg.get("type") == "frame" and isinstance(msg.get("state"), dict):
                    yield msg
        finally:
            await gen.aclose()

    async def _polled(self, rate_hz: float) -> AsyncGenerator[dict[str, Any], None]:
        """`/api/state` polled, shaped like a WS frame (`series` None: only the latest values)."""
        while True:
            st = await self.state()
            yield {"type": "frame", "t": st.get("t"), "state": st, "series": None}
            await asyncio.sleep(1.0 / rate_hz)

    async def _frames_or_polled(self, rate_hz: float,
                                decimate: bool = True) -> AsyncGenerator[dict[str, Any], None]:
        """WS frames, or `/api/state` polled at `rate_hz` where the WebSocket is not there.

        With `decimate` (the streams), the WS frames are thinned to `rate_hz` on their own
        station time `t` (the `/ws` protocol has one rate for every client): a 2 Hz stream yields
        about 2 frames a second, not the station's 25. `rate_hz` at or above the frame rate
        yields every frame. `wait_for` and the operation waits read every frame (`decimate`
        False)."""
        try:
            gen = self.frames()
            first = await anext(gen)
        except (Unavailable, LinkLost, AuthError, StopAsyncIteration):
            # no WebSocket, or one this client may not read: `/api/state` is open to read
            async for f in self._polled(rate_hz):
                yield f
            return
        keep = _Decimator(rate_hz if decimate else math.inf)
        try:
            if keep(first.get("t")):
                yield first
            async for f in gen:
                if keep(f.get("t")):
                    yield f
        finally:
            await gen.aclose()

    async def stream(self, rate_hz: float = 20.0) -> AsyncGenerator[State, None]:
        """Live `/api/state` snapshots: from `WS /ws` frames, or `/api/state` polled at `rate_hz`
        when the ground station has no WebSocket.

        Args:
            rate_hz: about this many snapshots a second: the WS frames thinned to it (on the
                frames' own time; at or above the station's frame rate, every frame), or the
                polling rate when the ground station has no WebSocket.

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
        gen = self._frames_or_polled(1.0 / max(self.poll_s, 1e-3), decimate=False)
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

    async def _samples(self, key: str, from_state: Callable[[State], list[Any] | None],
                       rate_hz: float) -> AsyncGenerator[list[Any], None]:
        """Every sample of one fast series of the WS frames (`series[key]`, oldest first); polled,
        the latest value of each snapshot (`from_state`) instead."""
        gen = self._frames_or_polled(rate_hz, decimate=False)
        keep = _Decimator(rate_hz)
        try:
            async for f in gen:
                series = f.get("series")
                if isinstance(series, dict):
                    # every sample of every frame, thinned to `rate_hz` on the samples' own time
                    for row in series.get(key) or ():
                        if isinstance(row, list) and row and keep(row[0]):
                            yield row
                else:
                    row = from_state(f["state"])
                    if row is not None:
                        yield row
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
        res = await self._c._post("/api/vsl/stiffness", body)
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

        async for r in self._c._samples("vsl", now, rate_hz):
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
        res = await self._c._post("/api/vehicle/mode", {"mode": mode})
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["mode"] == mode, timeout,
                                   f"mode {mode}", links=("mavlink",))
        return res

    async def arm(self, wait: bool = True, timeout: float = 10.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Arm the motors (refused with the autopilot's reason, e.g. a pre-arm check)."""
        res = await self._c._post("/api/vehicle/arm")
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["armed"] is True, timeout, "armed",
                                   links=("mavlink",))
        return res

    async def disarm(self, wait: bool = True, timeout: float = 10.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Disarm the motors."""
        res = await self._c._post("/api/vehicle/disarm")
        if wait:
            await self._c.wait_for(lambda s: s["vehicle"]["armed"] is False, timeout, "disarmed",
                                   links=("mavlink",))
        return res

    async def goto(self, x: float, y: float, z: float, wait: bool = True, tolerance: float = 0.2,
                   timeout: float = 60.0, yaw: float | None = None) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Fly to a local position (GUIDED), ENU metres; with `wait`, until within `tolerance`.

        With `wait` it is an operation on the station (`POST /api/vehicle/goto?operation=true`,
        202, then its end on `WS /ws`): no request stays open for the flight.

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
        if not wait:
            return await self._c._post("/api/vehicle/goto", body)
        tol, limit = _finite("tolerance", tolerance), _finite("timeout", timeout)
        if not 0 < tol <= 50 or not 0 < limit <= 600:
            raise InvalidRequest(f"vehicle.goto: tolerance {tol:g} m must be in (0, 50], timeout "
                                 f"{limit:g} s in (0, 600]")
        op = await self._c._post(f"/api/vehicle/goto?operation=true&tolerance_m={tol:g}&timeout_s={limit:g}",
                                 body)
        if "location" in op:
            return await self._c.operation(op, limit + 10.0)

        def there(s: State) -> bool:  # a ground station without operations: wait here
            p = s["vehicle"]["position"]
            return p is not None and math.dist(p, target) <= tolerance

        await self._c.wait_for(there, timeout, f"position {target} +- {tolerance:g} m", links=("mavlink",))
        return op

    async def takeoff(self, alt_m: float, wait: bool = True, tolerance: float = 0.2,
                      timeout: float = 30.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Take off to `alt_m` above home; with `wait`, until the vehicle is within `tolerance`
        m of that height.

        An operation on the station (`POST /api/vehicle/takeoff?operation=true`: GUIDED, arm if
        needed, NAV_TAKEOFF, the climb): 202 at once, its end on `WS /ws`. Without `wait` this
        returns the running operation (`await gs.operation(op)` waits for it); a refusal to arm
        comes as `Refused` with the autopilot's `reasons` either way once the operation ends.

        Args:
            alt_m: metres above home, > 0.
            wait: wait for the climb.
            tolerance: m, on the height.
            timeout: seconds for the climb (the station's limit and this wait's).
        """
        alt = _finite("alt_m", alt_m)
        if alt <= 0:
            raise InvalidRequest(f"vehicle.takeoff: alt_m {alt:g} must be above 0")
        limit = _finite("timeout", timeout)
        res = await self._c._post("/api/vehicle/takeoff?operation=true", {"alt_m": alt, "timeout_s": limit})
        if "location" in res:
            if not wait:
                return res
            res = await self._c.operation(res, limit + TAKEOFF_ANSWER_MARGIN_S)
        if wait:
            def there(s: State) -> bool:
                p = s["vehicle"]["position"]
                return p is not None and abs(float(p[2]) - alt) <= tolerance

            await self._c.wait_for(there, timeout, f"take-off to {alt:g} m +- {tolerance:g} m",
                                   links=("mavlink",))
        return res

    async def land(self, wait: bool = False, timeout: float = 60.0) -> dict[str, Any]:  # noqa: ASYNC109 (the documented API name)
        """Land where it is (`POST /api/vehicle/land`, answered once in LAND); with `wait`, an
        operation that ends when the autopilot disarms on touchdown."""
        if not wait:
            return await self._c._post("/api/vehicle/land", {})
        limit = _finite("timeout", timeout)
        op = await self._c._post(f"/api/vehicle/land?operation=true&timeout_s={min(max(limit, 1.0), 600.0):g}", {})
        if "location" in op:
            return await self._c.operation(op, limit + 10.0)
        await self._c.wait_for(lambda s: s["vehicle"]["armed"] is False, timeout,
                               "landed and disarmed", links=("mavlink",))
        return op

    async def rtl(self) -> dict[str, Any]:
        """Return to launch (`POST /api/vehicle/rtl`)."""
        return await self._c._post("/api/vehicle/rtl", {})

    async def return_to_launch(self) -> dict[str, Any]:
        """`rtl()` under MAVSDK's name."""
        return await self.rtl()

    async def hold(self) -> dict[str, Any]:
        """Hold position where it is (`POST /api/vehicle/hold`)."""
        return await self._c._post("/api/vehicle/hold", {})

    async def kill(self, *, confirm: bool = False) -> dict[str, Any]:
        """Forced disarm, IN THE AIR TOO: the motors stop and the aircraft falls.

        Args:
            confirm: must be `True`; anything else raises `InvalidRequest` (a `ValueError` too)
                and sends nothing.

        Example::

            await gs.vehicle.kill(confirm=True)
        """
        if confirm is not True:
            raise InvalidRequest("vehicle.kill() stops the motors in flight: call it as kill(confirm=True)",
                                 call="POST /api/vehicle/kill")
        return await self._c._post("/api/vehicle/kill", {"confirm": True})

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
                return self._c._answer(f"POST {path} (the relay's command port)", path, r, own=True)
        return await self._c._post(path, body)

    async def enable(self, source: str = "leader") -> dict[str, Any]:
        """Open the gate (the relay aligns, then tracks the leader).

        Args:
            source: "leader" (the AC1 on the leader port) or "virtual" (samples sent with
                `leader()`, e.g. a scripted leader in a mission).
        """
        return await self._command("enable", "/api/teleop/enable", {"source": source})

    async def leader(self, q_left: Sequence[float], q_right: Sequence[float]) -> dict[str, Any]:
        """One virtual leader sample (rad, q1..q4 per arm); needs `enable(source="virtual")`."""
        return await self._c._post("/api/teleop/virtual_leader",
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
        return await self._c._post("/api/record/start", {"path": path} if path else {})

    async def stop(self) -> dict[str, Any]:
        return await self._c._post("/api/record/stop")

    async def marker(self, text: str) -> dict[str, Any]:
        """A marker in the recording (and on the dashboard's timeline)."""
        return await self._c._post("/api/record/marker", {"text": str(text)})


class SimApi(_Api):
    """Scenario control of the SIMULATOR (refused with `Unavailable` on a real aircraft)."""

    async def online(self) -> bool:
        """True when a simulator answers on this vehicle."""
        try:
            return bool((await self._c._get("/api/sim")).get("online"))
        except Unavailable:
            return False

    async def impact(self, impulse: Sequence[float]) -> dict[str, Any]:
        """A blow at the VSL tip, N s, ENU: `await gs.sim.impact([3.0, 0.0, 0.0])`."""
        return await self._c._post("/api/sim/impact", {"impulse": _vec("impulse", impulse)})

    async def fan(self, force: Sequence[float], gust_n: float = 0.0, gust_hz: float = 0.5) -> dict[str, Any]:
        """A steady force at the tip, N ENU, plus a gust of `gust_n` at `gust_hz`."""
        return await self._c._post("/api/sim/fan", {"force": _vec("force", force),
                                                   "gust_n": _finite("gust_n", gust_n),
                                                   "gust_hz": _finite("gust_hz", gust_hz)})

    async def fan_off(self) -> dict[str, Any]:
        return await self._c._post("/api/sim/fan", {"off": True})

    async def parcel_attach(self, kg: float = 0.6) -> dict[str, Any]:
        """The tip picks up a parcel of `kg` (adds to the payload)."""
        return await self._c._post("/api/sim/parcel", {"action": "attach", "kg": _finite("kg", kg)})

    async def parcel_release(self) -> dict[str, Any]:
        return await self._c._post("/api/sim/parcel", {"action": "release"})

    async def payload(self, kg: float) -> dict[str, Any]:
        """Set the tip's payload mass (0, 2 for the plate or LiCAS, ...)."""
        return await self._c._post("/api/sim/payload", {"kg": _finite("kg", kg)})


class SchedulerApi(_Api):
    """The autonomous stiffness scheduler."""

    async def enable(self, policy: str | None = None, **thresholds: float) -> dict[str, Any]:
        """Switch automatic stiffness on ("phase", "disturbance" or "combined")."""
        body: dict[str, Any] = {"enabled": True, **thresholds}
        if policy:
            body["policy"] = policy
        return await self._c._post("/api/scheduler", body)

    async def disable(self) -> dict[str, Any]:
        return await self._c._post("/api/scheduler", {"enabled": False})

    async def set_phase(self, phase: str | None) -> dict[str, Any]:
        """Tell the scheduler the mission phase ("pickup", "transit", "release", ...)."""
        return await self._c._post("/api/scheduler/phase", {"phase": phase})

    async def set_targets(self, targets: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Pick-up / release points: [{"kind": "pickup", "x":, "y":, "z":, "radius_m":}, ...]."""
        return await self._c._post("/api/scheduler/phase", {"targets": list(targets)})

    async def status(self) -> dict[str, Any]:
        return await self._c._get("/api/scheduler")


class Core(_Api):
    """MAVSDK's core plugin: whether the autopilot is connected (its heartbeat heard)."""

    async def connection_state(self, rate_hz: float = 20.0) -> AsyncGenerator[ConnectionState, None]:
        """`ConnectionState(is_connected)`: now, then each change."""
        last: bool | None = None
        async for st in self._c.stream(rate_hz):
            v = bool(_get(st, "vehicle", "connected"))
            if v != last:
                last = v
                yield ConnectionState(v)
