"""The mission client: drive a ground station from a Python script, over its HTTP/WS API, in
MAVSDK-Python's shape (docs/missions.md has the line-by-line table).

MAVSDK's way::

    import asyncio
    from groundstation.client import System

    async def main() -> None:
        drone = System()
        await drone.connect("http://127.0.0.1:8000")
        async for state in drone.core.connection_state():
            if state.is_connected:
                break
        async for health in drone.telemetry.health():
            if health.is_global_position_ok and health.is_home_position_ok:
                break
        await drone.action.arm()
        await drone.action.takeoff()               # returns once the climb began
        await drone.action.wait_until_airborne()   # ... and this once at the altitude
        async for position in drone.telemetry.position():
            print(position.latitude_deg, position.relative_altitude_m)
            break
        await drone.action.land()
        await drone.action.wait_until_landed()
        await drone.close()

    asyncio.run(main())

Ours, with the same plugins on it (`gs.telemetry`, `gs.action`, `gs.param`, `gs.core`) beside the
lab's own domains (`gs.vsl`, `gs.vehicle` in ENU metres, `gs.teleop`, `gs.record`,
`gs.scheduler`, `gs.sim`)::

    from groundstation.client import connect

    async with connect("http://127.0.0.1:8000") as gs:
        await gs.vsl.set("rigid")                 # returns once the MEASURED sigma is ~1
        await gs.vehicle.goto(0.0, 1.0, 1.5)      # ENU m, returns once there

Every failure is a `GroundStationError` (groundstation/client/errors.py): `Refused` (409),
`Timeout` (504 or a wait; also a `TimeoutError`), `Unavailable` (503, or a service not
installed), `NotFound` (404: an unknown resource or a mistyped path), `LinkLost`, `AuthError`
(401/403) and `InvalidRequest` (422 or a local check; also a `ValueError`).
"""

from __future__ import annotations

from collections.abc import AsyncGenerator
from contextlib import asynccontextmanager
from typing import Any

from groundstation.client.action import Action
from groundstation.client.core import (
    TAKEOFF_ANSWER_MARGIN_S,
    Client,
    Core,
    LinkStatus,
    State,
    VslSample,
)
from groundstation.client.errors import (
    AuthError,
    GroundStationError,
    InvalidRequest,
    LinkLost,
    NotFound,
    Refused,
    Timeout,
    Unavailable,
)
from groundstation.client.param import AllParams, FloatParam, IntParam, Param
from groundstation.client.telemetry import (
    AttitudeSample,
    Battery,
    ConnectionState,
    EulerAngle,
    FixType,
    FlightMode,
    GpsInfo,
    Health,
    Position,
    PositionSample,
    StatusText,
    StatusTextType,
    Telemetry,
    TipSample,
)

__all__ = [
    "connect", "System", "Client", "GroundStationError", "Refused", "Timeout", "LinkLost",
    "Unavailable", "NotFound", "AuthError", "InvalidRequest", "AttitudeSample", "PositionSample",
    "TipSample", "VslSample", "LinkStatus", "Telemetry", "Action", "Param", "Core", "Position",
    "EulerAngle", "Battery", "Health", "GpsInfo", "FixType", "FlightMode", "StatusText",
    "StatusTextType", "ConnectionState", "AllParams", "IntParam", "FloatParam", "State",
    "TAKEOFF_ANSWER_MARGIN_S",
]

DEFAULT_URL = "http://127.0.0.1:8000"


class System(Client):
    """MAVSDK's `System`: make it, then `await drone.connect("http://HOST:8000")`.

    The address is the ground station's HTTP API (this client never speaks MAVLink itself: the
    station does, and every command goes through its gates). `drone.telemetry`, `.action`,
    `.param` and `.core` are MAVSDK's plugins; our domains are on it too (`drone.vsl`, ...).

    Args:
        token: the API bearer token (default: $GROUNDSTATION_TOKEN, else none).
        timeout_s: the HTTP timeout of each call.
    """

    def __init__(self, token: str | None = None, timeout_s: float = 10.0, **_mavsdk: Any) -> None:
        # MAVSDK's own arguments (mavsdk_server_address, port) have no meaning here
        super().__init__(DEFAULT_URL, token, timeout_s)
        self._timeout_s = timeout_s

    async def connect(self, system_address: str = DEFAULT_URL) -> None:
        """Point at the ground station at `system_address` and check it answers.

        Raises:
            InvalidRequest: a MAVLink address (`udpin://...`, `serial://...`): give the ground
                station's `http://` URL (it holds the MAVLink link).
            LinkLost: nothing answers there.
        """
        url = str(system_address).strip()
        if not url.startswith(("http://", "https://")):
            raise InvalidRequest(f"System.connect({system_address!r}): this client talks to a ground "
                                 "station's HTTP API; give its URL, e.g. 'http://127.0.0.1:8000' "
                                 "(the station holds the MAVLink link: groundstation run --mavlink ...)")
        await self.aclose()
        Client.__init__(self, url, self.token, self._timeout_s)
        self.teleop.learn(await self.state())

    async def close(self) -> None:
        """Close the connection (MAVSDK's System has no such call; here it frees the sockets)."""
        await self.aclose()

    async def __aenter__(self) -> System:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()


@asynccontextmanager
async def connect(url: str = DEFAULT_URL, token: str | None = None,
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
