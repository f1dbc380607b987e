"""`gs.action`: MAVSDK-Python's action plugin, over the ground station's vehicle routes.

Each call returns on the autopilot's acknowledgement, as MAVSDK's do, and raises a
`GroundStationError` (`Refused` with the autopilot's `reasons`, `Timeout`, `Unavailable`, ...)
when it says no. Waiting for what follows is explicit: `wait_until_airborne()` after `takeoff()`,
`wait_until_landed()` after `land()`.

- `arm()`, `disarm()`: COMPONENT_ARM_DISARM, acknowledged and seen in the heartbeat.
- `takeoff()`: the take-off as an operation (`POST /api/vehicle/takeoff?operation=true`: GUIDED,
  NAV_TAKEOFF to `get_takeoff_altitude()`; unlike MAVSDK, it also arms a disarmed aircraft, which
  ArduPilot needs in GUIDED). It returns once the autopilot accepted it and the climb began; the
  operation runs on to the altitude, and `wait_until_airborne()` waits for it.
- `land()`, `return_to_launch()`, `hold()`: the LAND, RTL and BRAKE/LOITER/POSHOLD modes,
  acknowledged and seen in the heartbeat.
- `kill()`: forced disarm, IN THE AIR TOO (the motors stop).
- `goto_location(lat, lon, amsl_alt, yaw_deg)`: a GUIDED target, converted to the autopilot's
  local frame through its own GLOBAL_POSITION_INT and local position at the moment of the call.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from groundstation.client.errors import InvalidRequest, Timeout, Unavailable
from groundstation.client.telemetry import IN_AIR_ALT_M, in_air_of

if TYPE_CHECKING:
    from groundstation.client.core import Client, State

__all__ = ["Action", "EARTH_RADIUS_M", "DEFAULT_TAKEOFF_ALT_M"]

EARTH_RADIUS_M = 6378137.0  # WGS84 equatorial radius: the local flat-earth step of goto_location
DEFAULT_TAKEOFF_ALT_M = 2.5  # MAVSDK's default take-off altitude
CLIMB_STARTED_M = 0.15  # this much higher than at the call: the autopilot took the take-off


def _num(name: str, v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InvalidRequest(f"{name}: {v!r} is not a number") from None
    if not math.isfinite(f):
        raise InvalidRequest(f"{name}: {v!r} is not a finite number")
    return f


def _alt(st: State) -> float | None:
    v = st.get("vehicle") or {}
    g = v.get("global_position")
    if isinstance(g, dict) and isinstance(g.get("relative_alt_m"), int | float):
        return float(g["relative_alt_m"])
    p = v.get("position")
    return float(p[2]) if isinstance(p, list) and len(p) == 3 and p[2] is not None else None


class Action:
    """MAVSDK's action plugin; see the module docstring."""

    def __init__(self, client: Client) -> None:
        self._c = client
        self._takeoff_alt_m = DEFAULT_TAKEOFF_ALT_M
        self._takeoff_op: dict[str, Any] | None = None

    async def arm(self) -> None:
        await self._c._post("/api/vehicle/arm")

    async def disarm(self) -> None:
        await self._c._post("/api/vehicle/disarm")

    async def kill(self) -> None:
        """Forced disarm: the motors stop even in flight (the aircraft falls)."""
        await self._c._post("/api/vehicle/kill", {"confirm": True})

    async def set_takeoff_altitude(self, altitude: float) -> None:
        alt = _num("altitude", altitude)
        if not 0.3 <= alt <= 120.0:
            raise InvalidRequest(f"set_takeoff_altitude: {alt:g} m is outside [0.3, 120] m")
        self._takeoff_alt_m = alt

    async def get_takeoff_altitude(self) -> float:
        return self._takeoff_alt_m

    async def takeoff(self, timeout: float = 60.0) -> None:  # noqa: ASYNC109 (the climb's limit on the station)
        """Take off to `get_takeoff_altitude()`; returns once the climb began (see the module)."""
        limit = _num("timeout", timeout)
        st = await self._c.state()
        alt0 = _alt(st)
        op = await self._c._post("/api/vehicle/takeoff?operation=true",
                                 {"alt_m": self._takeoff_alt_m, "timeout_s": limit})
        if "location" not in op:  # a ground station without operations answered at the altitude
            self._takeoff_op = None
            return
        self._takeoff_op = op

        def began(s: State) -> bool:
            a = _alt(s)
            return bool(s["vehicle"]["armed"]) and a is not None and (
                alt0 is None or a >= alt0 + CLIMB_STARTED_M)

        await self._c.until_operation_or(op, began, limit + 30.0, "the climb to begin")

    async def wait_until_airborne(self, timeout: float = 90.0, altitude_m: float | None = None) -> None:  # noqa: ASYNC109
        """Until the take-off reached its altitude (its operation ended well), or, without one,
        until `in_air` (armed, above `IN_AIR_ALT_M`) and, with `altitude_m`, that high."""
        op, self._takeoff_op = self._takeoff_op, None
        if op is not None:
            await self._c.operation(op, timeout)
            return
        need = IN_AIR_ALT_M if altitude_m is None else altitude_m

        def up(s: State) -> bool:
            a = _alt(s)
            return in_air_of(s) and a is not None and a >= need - 0.05

        await self._c.wait_for(up, timeout, "airborne", links=("mavlink",))

    async def land(self) -> None:
        await self._c._post("/api/vehicle/land", {})

    async def wait_until_landed(self, timeout: float = 120.0) -> None:  # noqa: ASYNC109
        """Until the autopilot disarmed after touchdown (ArduPilot does once landed)."""
        await self._c.wait_for(lambda s: s["vehicle"]["armed"] is False, timeout, "landed and disarmed",
                               links=("mavlink",))

    async def return_to_launch(self) -> None:
        await self._c._post("/api/vehicle/rtl", {})

    async def hold(self) -> None:
        """Stop and hold position: BRAKE, else LOITER, else POSHOLD (the first one accepted)."""
        await self._c._post("/api/vehicle/hold", {})

    async def goto_location(self, latitude_deg: float, longitude_deg: float,
                            absolute_altitude_m: float, yaw_deg: float) -> None:
        """Fly (GUIDED, armed) to a WGS84 point at an AMSL altitude, heading `yaw_deg` (NED, from
        north; NaN keeps the heading). Returns once the target is sent."""
        lat, lon, amsl = (_num("latitude_deg", latitude_deg), _num("longitude_deg", longitude_deg),
                          _num("absolute_altitude_m", absolute_altitude_m))
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise InvalidRequest(f"goto_location: {lat}, {lon} is not a latitude/longitude")
        st = await self._c.state()
        v = st.get("vehicle") or {}
        g, p = v.get("global_position"), v.get("position")
        if not (isinstance(g, dict) and isinstance(p, list) and len(p) == 3 and None not in p):
            raise Unavailable("goto_location: the autopilot's global and local positions are not "
                              "known yet (GLOBAL_POSITION_INT, LOCAL_POSITION_NED)")
        north = math.radians(lat - float(g["lat_deg"])) * EARTH_RADIUS_M
        east = math.radians(lon - float(g["lon_deg"])) * EARTH_RADIUS_M * math.cos(math.radians(lat))
        up = amsl - float(g["alt_m"])
        body: dict[str, Any] = {"x": float(p[0]) + east, "y": float(p[1]) + north, "z": float(p[2]) + up}
        yaw = float(yaw_deg)
        if math.isfinite(yaw):
            enu = math.pi / 2 - math.radians(yaw)
            body["yaw"] = math.atan2(math.sin(enu), math.cos(enu))
        await self._c._post("/api/vehicle/goto", body)

    async def wait_until_at(self, latitude_deg: float, longitude_deg: float, absolute_altitude_m: float,
                            tolerance_m: float = 0.5, timeout: float = 60.0) -> None:  # noqa: ASYNC109
        """Until GLOBAL_POSITION_INT is within `tolerance_m` (3D) of the point."""
        lat, lon, amsl = float(latitude_deg), float(longitude_deg), float(absolute_altitude_m)
        t0 = time.monotonic()

        def there(s: State) -> bool:
            g = s["vehicle"]["global_position"]
            n = math.radians(lat - g["lat_deg"]) * EARTH_RADIUS_M
            e = math.radians(lon - g["lon_deg"]) * EARTH_RADIUS_M * math.cos(math.radians(lat))
            return math.sqrt(n * n + e * e + (amsl - g["alt_m"]) ** 2) <= tolerance_m

        try:
            await self._c.wait_for(there, timeout, f"{lat:.7f}, {lon:.7f}, {amsl:.1f} m +- {tolerance_m:g} m",
                                   links=("mavlink",))
        except Timeout as exc:
            raise Timeout(f"{exc} (after {time.monotonic() - t0:.0f} s)", detail=exc.detail) from None
