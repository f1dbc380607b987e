"""`gs.telemetry`: MAVSDK-Python's telemetry plugin, over the ground station's `WS /ws` frames.

The names, fields and units are MAVSDK's, so a script ports line by line (docs/missions.md has
the table): `position()` is WGS84 latitude/longitude with the absolute (AMSL) and relative
(above home) altitude of GLOBAL_POSITION_INT, `attitude_euler()` is degrees FRD/NED with the yaw
clockwise from north. The lab's own frames stay at hand: `position_local()` (ENU m, motion
capture when there) and `attitude_enu()` (FLU rad, yaw counter-clockwise from east).

Each stream yields its value now, then each new one: a sample stream (position, attitude) every
message the autopilot sent (so `set_rate_*`, which asks the autopilot through the station,
changes how often it yields), at most about `rate_hz` a second (thinned on the messages' own
time), a state stream (armed, in_air, flight mode, health, connection) each change. Without a
WebSocket the client polls `/api/state` at `rate_hz` (the latest value of each).
"""

from __future__ import annotations

import math
from collections.abc import AsyncGenerator, Callable
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import TYPE_CHECKING, Any

from groundstation.client.errors import InvalidRequest

if TYPE_CHECKING:
    from groundstation.client.core import Client, State

__all__ = [
    "Telemetry", "Position", "EulerAngle", "Battery", "Health", "GpsInfo", "FixType", "StatusText",
    "StatusTextType", "FlightMode", "ConnectionState", "AttitudeSample", "PositionSample",
    "TipSample", "IN_AIR_ALT_M",
]

IN_AIR_ALT_M = 0.3  # armed and higher than this above home: in the air

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR, common.xml)
GYRO, ACCEL, MAG = 0x01, 0x02, 0x04
PREARM_CHECK = 0x10000000
# EKF_STATUS_REPORT flags (ardupilotmega.xml EKF_STATUS_FLAGS)
EKF_POS_HORIZ_REL, EKF_POS_HORIZ_ABS = 8, 16


def _f(v: Any) -> float | None:
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _nan(v: Any) -> float:
    f = _f(v)
    return math.nan if f is None else f


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, dict):
            return None
        d = d.get(p)
    return d


# ---------------------------------------------------------------- MAVSDK's types


@dataclass(frozen=True, slots=True)
class Position:
    """MAVSDK `Position`: WGS84 degrees, altitude above mean sea level and above home, m."""

    latitude_deg: float
    longitude_deg: float
    absolute_altitude_m: float
    relative_altitude_m: float

    def __str__(self) -> str:
        return (f"Position: [latitude_deg: {self.latitude_deg}, longitude_deg: {self.longitude_deg}, "
                f"absolute_altitude_m: {self.absolute_altitude_m}, "
                f"relative_altitude_m: {self.relative_altitude_m}]")


@dataclass(frozen=True, slots=True)
class EulerAngle:
    """MAVSDK `EulerAngle`: degrees, FRD body in NED (roll right-wing-down, pitch nose-up, yaw
    clockwise from north, -180..180); `timestamp_us` the ground station's receive time."""

    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    timestamp_us: int

    def __str__(self) -> str:
        return (f"EulerAngle: [roll_deg: {self.roll_deg}, pitch_deg: {self.pitch_deg}, "
                f"yaw_deg: {self.yaw_deg}, timestamp_us: {self.timestamp_us}]")


@dataclass(frozen=True, slots=True)
class Battery:
    """MAVSDK `Battery`; `remaining_percent` 0..100, NaN where the autopilot does not say."""

    id: int
    temperature_degc: float
    voltage_v: float
    current_battery_a: float
    capacity_consumed_ah: float
    remaining_percent: float
    time_remaining_s: float

    def __str__(self) -> str:
        return (f"Battery: [id: {self.id}, voltage_v: {self.voltage_v}, current_battery_a: "
                f"{self.current_battery_a}, remaining_percent: {self.remaining_percent}]")


@dataclass(frozen=True, slots=True)
class Health:
    """MAVSDK `Health`, from SYS_STATUS's sensor bits and EKF_STATUS_REPORT's flags.

    `is_armable`: the pre-arm check bit when the autopilot reports it (ArduPilot does), else
    the sensors and the EKF healthy. `is_home_position_ok`: ArduPilot sets home at its first
    absolute position, so it is `is_global_position_ok` once GLOBAL_POSITION_INT is heard.
    """

    is_gyrometer_calibration_ok: bool
    is_accelerometer_calibration_ok: bool
    is_magnetometer_calibration_ok: bool
    is_local_position_ok: bool
    is_global_position_ok: bool
    is_home_position_ok: bool
    is_armable: bool

    def __str__(self) -> str:
        return "Health: [" + ", ".join(f"{k}: {getattr(self, k)}" for k in self.__slots__) + "]"


class FixType(IntEnum):
    """MAVSDK `FixType` (GPS_RAW_INT fix_type)."""

    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3
    FIX_DGPS = 4
    RTK_FLOAT = 5
    RTK_FIXED = 6


@dataclass(frozen=True, slots=True)
class GpsInfo:
    """MAVSDK `GpsInfo`."""

    num_satellites: int
    fix_type: FixType

    def __str__(self) -> str:
        return f"GpsInfo: [num_satellites: {self.num_satellites}, fix_type: {self.fix_type.name}]"


class StatusTextType(IntEnum):
    """MAVSDK `StatusTextType` (MAV_SEVERITY order: 0 emergency ... 7 debug, MAVSDK's numbers)."""

    DEBUG = 0
    INFO = 1
    NOTICE = 2
    WARNING = 3
    ERROR = 4
    CRITICAL = 5
    ALERT = 6
    EMERGENCY = 7

    @classmethod
    def of_severity(cls, severity: int) -> StatusTextType:
        return cls(7 - min(7, max(0, int(severity))))


@dataclass(frozen=True, slots=True)
class StatusText:
    """MAVSDK `StatusText`: one STATUSTEXT of the autopilot."""

    type: StatusTextType
    text: str


class FlightMode(StrEnum):
    """The autopilot's mode: ArduPilot Copter's names (pymavlink's table); a `str`, so
    `mode == "LOITER"` holds. `.mavsdk` is the name MAVSDK's `FlightMode` gives it."""

    STABILIZE = "STABILIZE"
    ACRO = "ACRO"
    ALT_HOLD = "ALT_HOLD"
    AUTO = "AUTO"
    GUIDED = "GUIDED"
    LOITER = "LOITER"
    RTL = "RTL"
    CIRCLE = "CIRCLE"
    POSITION = "POSITION"
    LAND = "LAND"
    OF_LOITER = "OF_LOITER"
    DRIFT = "DRIFT"
    SPORT = "SPORT"
    FLIP = "FLIP"
    AUTOTUNE = "AUTOTUNE"
    POSHOLD = "POSHOLD"
    BRAKE = "BRAKE"
    THROW = "THROW"
    AVOID_ADSB = "AVOID_ADSB"
    GUIDED_NOGPS = "GUIDED_NOGPS"
    SMART_RTL = "SMART_RTL"
    FLOWHOLD = "FLOWHOLD"
    FOLLOW = "FOLLOW"
    ZIGZAG = "ZIGZAG"
    SYSTEMID = "SYSTEMID"
    AUTOROTATE = "AUTOROTATE"
    AUTO_RTL = "AUTO_RTL"
    TURTLE = "TURTLE"
    RATE_ACRO = "RATE_ACRO"
    UNKNOWN = "UNKNOWN"

    def __str__(self) -> str:
        return self.value

    @classmethod
    def of(cls, name: Any) -> FlightMode:
        try:
            return cls(str(name).upper())
        except ValueError:
            return cls.UNKNOWN

    @property
    def mavsdk(self) -> str:
        """MAVSDK's `telemetry.FlightMode` name for this ArduPilot mode (its ArduPilot table)."""
        return _MAVSDK_MODES.get(self.value, "UNKNOWN")


_MAVSDK_MODES = {"STABILIZE": "STABILIZED", "ACRO": "ACRO", "ALT_HOLD": "ALTCTL", "AUTO": "MISSION",
                 "GUIDED": "OFFBOARD", "LOITER": "HOLD", "BRAKE": "HOLD", "RTL": "RETURN_TO_LAUNCH",
                 "SMART_RTL": "RETURN_TO_LAUNCH", "LAND": "LAND", "POSHOLD": "POSCTL",
                 "FOLLOW": "FOLLOW_ME"}


@dataclass(frozen=True, slots=True)
class ConnectionState:
    """MAVSDK `core.ConnectionState`: the autopilot's heartbeat is heard by the ground station."""

    is_connected: bool


# ---------------------------------------------------------------- the lab frames (ours)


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


def euler_frd_deg(roll: float, pitch: float, yaw: float) -> tuple[float, float, float]:
    """FLU/ENU rad (ours) -> FRD/NED degrees (MAVSDK's): pitch and yaw flip, yaw from north."""
    yaw_ned = math.pi / 2 - yaw
    yaw_ned = math.atan2(math.sin(yaw_ned), math.cos(yaw_ned))
    return math.degrees(roll), math.degrees(-pitch), math.degrees(yaw_ned)


# ---------------------------------------------------------------- derivations from /api/state


def health_of(st: State) -> Health:
    v = st.get("vehicle") or {}
    sensors = v.get("sensors") or {}
    present, enabled, healthy = (int(sensors.get(k) or 0) for k in ("present", "enabled", "health"))

    def ok(bit: int) -> bool:
        if not sensors:
            return False  # not heard yet
        if not (present & bit and enabled & bit):
            return True  # not fitted / not used: nothing to calibrate
        return bool(healthy & bit)

    ekf = v.get("ekf") or {}
    flags = int(ekf.get("flags") or 0)
    gps = v.get("gps") or {}
    local_ok = bool(ekf.get("healthy"))
    global_ok = bool(flags & EKF_POS_HORIZ_ABS) and int(gps.get("fix_type") or 0) >= FixType.FIX_3D
    home_ok = global_ok and v.get("global_position") is not None
    if sensors and present & PREARM_CHECK:
        armable = bool(enabled & PREARM_CHECK and healthy & PREARM_CHECK)
    else:
        armable = bool(sensors) and not sensors.get("unhealthy") and local_ok
    return Health(ok(GYRO), ok(ACCEL), ok(MAG), local_ok, global_ok, home_ok, armable)


def in_air_of(st: State) -> bool:
    v = st.get("vehicle") or {}
    if not v.get("armed"):
        return False
    rel = _f(_get(v, "global_position", "relative_alt_m"))
    if rel is None:
        p = v.get("position")
        rel = _f(p[2]) if isinstance(p, list) and len(p) == 3 else None
    return rel is not None and rel > IN_AIR_ALT_M


# ---------------------------------------------------------------- the plugin


# set_rate_* -> the MAVLink messages behind the stream
RATE_MESSAGES: dict[str, tuple[str, ...]] = {
    "position": ("GLOBAL_POSITION_INT",), "position_local": ("LOCAL_POSITION_NED",),
    "attitude_euler": ("ATTITUDE",), "battery": ("SYS_STATUS", "BATTERY_STATUS"),
    "gps_info": ("GPS_RAW_INT",), "in_air": ("GLOBAL_POSITION_INT",),
    "health": ("SYS_STATUS", "EKF_STATUS_REPORT"),
}


class Telemetry:
    """MAVSDK's telemetry plugin (and the lab-frame streams); see the module docstring."""

    def __init__(self, client: Client) -> None:
        self._c = client

    # ------------------------------------------------------------ helpers

    async def _changes(self, of: Callable[[State], Any], rate_hz: float) -> AsyncGenerator[Any, None]:
        """`of(state)` now, then each time it changes (None: not known yet, skipped)."""
        last: Any = object()
        async for st in self._c.stream(rate_hz):
            v = of(st)
            if v is not None and v != last:
                last = v
                yield v

    async def _fresh(self, of: Callable[[State], Any], stamp: Callable[[State], Any],
                     rate_hz: float) -> AsyncGenerator[Any, None]:
        """`of(state)` each time `stamp(state)` (the message's own time) is new."""
        last: Any = object()
        async for st in self._c.stream(rate_hz):
            s = stamp(st)
            if s is None or s == last:
                continue
            last = s
            v = of(st)
            if v is not None:
                yield v

    # ------------------------------------------------------------ MAVSDK's streams

    async def position(self, rate_hz: float = 20.0) -> AsyncGenerator[Position, None]:
        """Each GLOBAL_POSITION_INT: latitude, longitude (deg), AMSL and relative altitude (m)."""
        def of(st: State) -> Position | None:
            g = _get(st, "vehicle", "global_position")
            if not isinstance(g, dict):
                return None
            return Position(_nan(g.get("lat_deg")), _nan(g.get("lon_deg")), _nan(g.get("alt_m")),
                            _nan(g.get("relative_alt_m")))

        async for p in self._fresh(of, lambda st: _get(st, "vehicle", "global_position", "t"), rate_hz):
            yield p

    async def attitude_euler(self, rate_hz: float = 20.0) -> AsyncGenerator[EulerAngle, None]:
        """Each ATTITUDE, as MAVSDK gives it: degrees, FRD/NED, yaw clockwise from north."""
        async for a in self.attitude_enu(rate_hz):
            if a.roll is None or a.pitch is None or a.yaw is None:
                continue
            r, p, y = euler_frd_deg(a.roll, a.pitch, a.yaw)
            yield EulerAngle(r, p, y, int(a.t * 1e6))

    async def battery(self, rate_hz: float = 20.0) -> AsyncGenerator[Battery, None]:
        """Each SYS_STATUS / BATTERY_STATUS: voltage, current and the remaining percent."""
        def of(st: State) -> Battery | None:
            b = _get(st, "vehicle", "battery")
            if not isinstance(b, dict):
                return None
            return Battery(0, math.nan, _nan(b.get("voltage_v")), _nan(b.get("current_a")), math.nan,
                           _nan(b.get("remaining_pct")), math.nan)

        def stamp(st: State) -> Any:
            b = _get(st, "vehicle", "battery")
            return None if not isinstance(b, dict) else (b.get("t") or tuple(sorted(b.items())))

        async for b in self._fresh(of, stamp, rate_hz):
            yield b

    async def gps_info(self, rate_hz: float = 20.0) -> AsyncGenerator[GpsInfo, None]:
        """The GPS fix and satellites (GPS_RAW_INT): now, then each change."""
        def of(st: State) -> GpsInfo | None:
            g = _get(st, "vehicle", "gps")
            if not isinstance(g, dict):
                return None
            fix = int(g.get("fix_type") or 0)
            return GpsInfo(int(g.get("satellites") or 0), FixType(min(max(fix, 0), 6)))

        async for g in self._changes(of, rate_hz):
            yield g

    async def in_air(self, rate_hz: float = 20.0) -> AsyncGenerator[bool, None]:
        """Armed and above `IN_AIR_ALT_M` over home: now, then each change."""
        async for v in self._changes(in_air_of, rate_hz):
            yield v

    async def armed(self, rate_hz: float = 20.0) -> AsyncGenerator[bool, None]:
        """The armed flag: its value now, then each change."""
        async for v in self._changes(lambda st: bool(_get(st, "vehicle", "armed")), rate_hz):
            yield v

    async def flight_mode(self, rate_hz: float = 20.0) -> AsyncGenerator[FlightMode, None]:
        """The autopilot's mode, a `FlightMode` (a str: `== "LOITER"` holds): now, then each change."""
        def of(st: State) -> FlightMode | None:
            m = _get(st, "vehicle", "mode")
            return None if m is None else FlightMode.of(m)

        async for m in self._changes(of, rate_hz):
            yield m

    async def health(self, rate_hz: float = 20.0) -> AsyncGenerator[Health, None]:
        """`Health` (sensors, EKF, GPS): now, then each change."""
        async for h in self._changes(health_of, rate_hz):
            yield h

    async def health_all_ok(self, rate_hz: float = 20.0) -> AsyncGenerator[bool, None]:
        """True when every `Health` field is: now, then each change."""
        def of(st: State) -> bool:
            h = health_of(st)
            return all(getattr(h, k) for k in h.__slots__)

        async for v in self._changes(of, rate_hz):
            yield v

    async def status_text(self, rate_hz: float = 20.0) -> AsyncGenerator[StatusText, None]:
        """Each STATUSTEXT the autopilot sends from now on (`/api/state` `autopilot_log`)."""
        seen: int | None = None
        async for st in self._c.stream(rate_hz):
            log = st.get("autopilot_log")
            if not isinstance(log, dict):
                continue
            entries = [e for e in log.get("entries") or () if isinstance(e, dict)]
            if seen is None:  # the texts before the call are history, not news
                seen = int(log.get("seq") or 0)
                continue
            for e in entries:
                if int(e.get("seq") or 0) > seen:
                    seen = int(e["seq"])
                    yield StatusText(StatusTextType.of_severity(int(e.get("severity") or 6)),
                                     str(e.get("text", "")))

    # ------------------------------------------------------------ rates (asked of the autopilot)

    async def _set_rate(self, stream: str, rate_hz: float) -> None:
        rate = float(rate_hz)
        if not math.isfinite(rate) or rate < 0 and rate != -1:
            raise InvalidRequest(f"set_rate_{stream}: {rate_hz!r} is not a rate in Hz (0: default, -1: off)")
        for message in RATE_MESSAGES[stream]:
            await self._c._post("/api/vehicle/message_interval", {"message": message, "rate_hz": rate})

    async def set_rate_position(self, rate_hz: float) -> None:
        """GLOBAL_POSITION_INT at `rate_hz` (the autopilot's COMMAND_ACK; `Refused` if it says no)."""
        await self._set_rate("position", rate_hz)

    async def set_rate_position_local(self, rate_hz: float) -> None:
        await self._set_rate("position_local", rate_hz)

    async def set_rate_attitude_euler(self, rate_hz: float) -> None:
        await self._set_rate("attitude_euler", rate_hz)

    async def set_rate_battery(self, rate_hz: float) -> None:
        await self._set_rate("battery", rate_hz)

    async def set_rate_gps_info(self, rate_hz: float) -> None:
        await self._set_rate("gps_info", rate_hz)

    async def set_rate_in_air(self, rate_hz: float) -> None:
        await self._set_rate("in_air", rate_hz)

    async def set_rate_health(self, rate_hz: float) -> None:
        await self._set_rate("health", rate_hz)

    # ------------------------------------------------------------ the lab's frames (ours)

    async def attitude_enu(self, rate_hz: float = 20.0) -> AsyncGenerator[AttitudeSample, None]:
        """Every ATTITUDE the ground station received, FLU rad (yaw counter-clockwise from east)."""
        def now(st: State) -> list[Any] | None:
            a = _get(st, "vehicle", "attitude")
            return [st.get("t"), a.get("roll"), a.get("pitch"), a.get("yaw")] if isinstance(a, dict) else None

        async for r in self._c._samples("att", now, rate_hz):
            yield AttitudeSample(float(r[0]), *(_f(v) for v in (r[1:4] + [None] * 3)[:3]))

    async def attitude(self, rate_hz: float = 20.0) -> AsyncGenerator[AttitudeSample, None]:
        """`attitude_enu()` under its earlier name."""
        async for a in self.attitude_enu(rate_hz):
            yield a

    async def position_local(self, rate_hz: float = 20.0) -> AsyncGenerator[PositionSample, None]:
        """Every UAV position, ENU m (motion capture when it is there, else the autopilot's)."""
        def now(st: State) -> list[Any] | None:
            p = _get(st, "vehicle", "position")
            return [st.get("t"), *p] if isinstance(p, list) and len(p) == 3 else None

        async for r in self._c._samples("uav", now, rate_hz):
            yield PositionSample(float(r[0]), *(_f(v) for v in (r[1:4] + [None] * 3)[:3]))

    async def tip(self, rate_hz: float = 20.0) -> AsyncGenerator[TipSample, None]:
        """The VSL tip position (ENU m) and deflection alpha (rad)."""
        def now(st: State) -> list[Any] | None:
            tip = _get(st, "vsl", "tip") or {}
            p, a = tip.get("position"), tip.get("alpha")
            if not (isinstance(p, list) and isinstance(a, list)):
                return None
            return [st.get("t"), *p, *a]

        async for r in self._c._samples("tip", now, rate_hz):
            v = [_f(x) for x in (r[1:6] + [None] * 5)[:5]]
            yield TipSample(float(r[0]), (v[0], v[1], v[2]), (v[3], v[4]))
