"""Every value that crosses the bus, as frozen dataclasses.

The recorder, the web frames, the MQTT mirror and `/api/state` are all derived from these
classes (`to_dict`, `json_schema`), never from ad-hoc dicts. Conventions:

- `t` is Unix time in seconds (the ground station's clock at reception, or the source's
  timestamp where the message says so).
- Positions are ENU metres (x east/forward, y north/left, z up); attitude angles are the
  ROS REP-103 body FLU convention (roll right-side-down positive, pitch nose-down positive,
  yaw counter-clockwise from east). NED is converted at the MAVLink link and nowhere else.
- Units other than SI radians/metres/seconds are in the field name (`load_n`, `rate_hz`).

Topics (`TOPICS` below) are plain strings; one ground station serves one vehicle, so the
vehicle id is not part of a bus topic (it is part of the MQTT topics).
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import functools
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

from groundstation.devices.vsl.payloads import VslState

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # w, x, y, z
Joints4 = tuple[float, float, float, float]

# ---------------------------------------------------------------- vehicle (MAVLink link)


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """The autopilot's heartbeat, decoded."""

    t: float
    mode: str  # ArduPilot Copter mode name, "LOITER"; "MODE(n)" if unknown
    custom_mode: int
    armed: bool
    system_status: int
    mav_type: int
    autopilot: int
    sysid: int
    compid: int


@dataclass(frozen=True, slots=True)
class Attitude:
    t: float
    roll: float
    pitch: float
    yaw: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


@dataclass(frozen=True, slots=True)
class LocalPosition:
    """Autopilot local position, converted from NED to ENU."""

    t: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


@dataclass(frozen=True, slots=True)
class GlobalPosition:
    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float


@dataclass(frozen=True, slots=True)
class VfrHud:
    """VFR_HUD: the autopilot's own head-up figures, as QGroundControl shows them (NED)."""

    t: float
    airspeed_mps: float
    groundspeed_mps: float
    heading_deg: float  # 0-360, clockwise from north
    throttle_pct: float
    alt_m: float  # ArduPilot: above mean sea level
    climb_mps: float  # up positive


@dataclass(frozen=True, slots=True)
class Battery:
    t: float
    voltage_v: float
    current_a: float
    remaining_pct: float
    # BATTERY_STATUS only: the autopilot's own verdict (MAV_BATTERY_CHARGE_STATE, 0: not sent)
    # and the per-cell voltages where its monitor measures cells (empty: the pack's only)
    charge_state: int = 0
    cells_v: tuple[float, ...] = ()


@dataclass(frozen=True, slots=True)
class EkfStatus:
    """EKF_STATUS_REPORT (ArduPilot): the estimator's flags and its normalised variances.

    `healthy` is ArduPilot's own test for position control (attitude, horizontal velocity and
    an absolute or relative horizontal position, no constant-position mode); a variance of 1.0
    is the failsafe level (`FS_EKF_THRESH` 0.8 by default).
    """

    t: float
    flags: int  # EKF_STATUS_FLAGS bits
    velocity_variance: float
    pos_horiz_variance: float
    pos_vert_variance: float
    compass_variance: float
    healthy: bool


@dataclass(frozen=True, slots=True)
class GpsRaw:
    """GPS_RAW_INT: the receiver's fix (0-1 none, 2 2D, 3 3D, 4 DGPS, 5 RTK float, 6 RTK fixed)."""

    t: float
    fix_type: int
    satellites: int  # 255: unknown
    hdop: float  # NaN: unknown (eph 65535)
    lat_deg: float
    lon_deg: float


@dataclass(frozen=True, slots=True)
class SensorHealth:
    """SYS_STATUS's sensor bits: the MAV_SYS_STATUS_SENSOR names present, enabled and unhealthy."""

    t: float
    present: int
    enabled: int
    health: int
    unhealthy: tuple[str, ...]  # enabled sensors whose health bit is clear, e.g. ("GPS",)


@dataclass(frozen=True, slots=True)
class RadioStatus:
    """RADIO_STATUS from a SiK-style telemetry radio: RSSI (0-254, 255 unknown) both ends."""

    t: float
    rssi: int
    remrssi: int
    noise: int
    remnoise: int
    rxerrors: int
    fixed: int
    txbuf: int  # % free in the radio's buffer


@dataclass(frozen=True, slots=True)
class StatusText:
    t: float
    severity: int  # MAV_SEVERITY: 0 emergency .. 7 debug
    text: str


@dataclass(frozen=True, slots=True)
class MavlinkRaw:
    """One raw MAVLink message as bytes, for the recorder (and nothing on the hot path)."""

    t: float
    msg_type: str
    data: bytes
    direction: Literal["in", "out"] = "in"


# ---------------------------------------------------------------- commands (request/response)


@dataclass(frozen=True, slots=True)
class CommandResult:
    """The answer to any request on the bus."""

    ok: bool
    status: Literal["accepted", "refused", "timeout", "unavailable", "invalid"]
    detail: str = ""
    id: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SetModeCommand:
    mode: str


@dataclass(frozen=True, slots=True)
class ArmCommand:
    arm: bool
    force: bool = False


@dataclass(frozen=True, slots=True)
class GotoCommand:
    """GUIDED local position target, ENU metres, yaw ENU rad (None: keep)."""

    x: float
    y: float
    z: float
    yaw: float | None = None


@dataclass(frozen=True, slots=True)
class TakeoffCommand:
    """Take off from the ground: arm if needed, GUIDED, MAV_CMD_NAV_TAKEOFF, wait for `alt_m`."""

    alt_m: float  # above home, m
    timeout_s: float = 60.0  # how long the climb may take once the autopilot accepted it


@dataclass(frozen=True, slots=True)
class LandCommand:
    """Land where the vehicle is (LAND mode); the autopilot disarms on touchdown."""

    source: str = "api"


@dataclass(frozen=True, slots=True)
class RtlCommand:
    """Return to launch and land there (RTL mode)."""

    source: str = "api"


@dataclass(frozen=True, slots=True)
class HoldCommand:
    """Stop and hold position: BRAKE, else LOITER, else POSHOLD (the first the autopilot takes)."""

    source: str = "api"


@dataclass(frozen=True, slots=True)
class KillCommand:
    """Stop the motors now, flying or not (forced disarm, magic 21196). Needs `confirm=True`."""

    confirm: bool = False
    source: str = "api"


@dataclass(frozen=True, slots=True)
class VisionPoseCommand:
    """A pose to forward to the autopilot as VISION_POSITION_ESTIMATE (ENU, FLU)."""

    t: float
    p: Vec3
    q: Quat
    usec: int  # the pose's own timestamp, microseconds


@dataclass(frozen=True, slots=True)
class VslCommand:
    """A stiffness request: exactly one of `mode` and `sigma`."""

    id: str
    t: float
    mode: Literal["flexible", "rigid"] | None = None
    sigma: float | None = None
    source: str = "api"  # "api", "scheduler", "mission", ...
    reason: str = ""


@dataclass(frozen=True, slots=True)
class TeleopCommand:
    action: Literal["enable", "disable", "estop", "release"]  # release: the leader source lock
    source: str = "api"


@dataclass(frozen=True, slots=True)
class OpcodeCommand:
    code: int
    confirm: bool = False


@dataclass(frozen=True, slots=True)
class AlarmAck:
    alarm_id: str


@dataclass(frozen=True, slots=True)
class MarkerCommand:
    text: str


@dataclass(frozen=True, slots=True)
class SimCommand:
    """Scenario control of the SIMULATOR (groundstation/simcontrol.py -> `sim/{vehicle}/control`).

    `cmd` is "impact", "fan", "fan_off", "parcel" or "payload"; `args` its JSON fields
    (sim/control.py). Refused ("unavailable") unless a simulator says it is online.
    """

    cmd: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class MqttPublish:
    """Publish on the ground station's MQTT client (groundstation/mqtt_link.py, docs/mqtt.md)."""

    topic: str
    payload: bytes
    qos: int = 0
    retain: bool = False
    timeout_s: float = 1.0  # a QoS 1 publish not acknowledged by then is "unavailable"


# ---------------------------------------------------------------- VSL


# VslState (`vsl/{vehicle}/state`) lives with its codec: devices/vsl/payloads.py


@dataclass(frozen=True, slots=True)
class VslNodeStatus:
    """`vsl/{vehicle}/status`: the onboard node's retained "online"/"offline" (its last will)."""

    t: float
    online: bool
    text: str  # the payload as received


@dataclass(frozen=True, slots=True)
class VslProgress:
    """The ground station's view of a transition."""

    t: float
    sigma_target: float
    sigma: float
    moving: bool
    progress: float  # 0..1 of the current step
    eta_s: float | None
    rate_per_s: float  # measured d sigma / dt
    node_online: bool
    last_cmd_id: str | None
    fault: str | None


# ---------------------------------------------------------------- LiCAS / teleoperation


@dataclass(frozen=True, slots=True)
class LeaderSample:
    """A valid AC1 leader sample (an ECI mode-1 control reference)."""

    t: float
    source: str  # "host:port"
    play_time: float
    q_left: Joints4
    q_right: Joints4
    timestamp: float  # the sender's own timeStamp field


@dataclass(frozen=True, slots=True)
class FollowerReference:
    """What the relay sent to the LiCAS control program."""

    t: float
    mode: int
    play_time: float
    q_left: Joints4
    q_right: Joints4
    clamped: bool


@dataclass(frozen=True, slots=True)
class LicasFeedback:
    t: float
    packet_id: int
    p_left: Vec3
    p_right: Vec3
    q_left: Joints4
    q_right: Joints4
    dq_left: Joints4
    dq_right: Joints4
    tau_left: Joints4
    tau_right: Joints4
    pwm_left: Joints4
    pwm_right: Joints4


@dataclass(frozen=True, slots=True)
class TeleopState:
    t: float
    state: Literal["disabled", "aligning", "tracking", "hold", "estop"]
    reason: str = ""
    leader_source: str | None = None
    align_progress: float = 0.0


# ---------------------------------------------------------------- motion capture


@dataclass(frozen=True, slots=True)
class MocapPose:
    """`mocap/{vehicle}/{body}/pose`, ENU."""

    t: float
    body: str  # "uav" or "tip"
    p: Vec3
    q: Quat


@dataclass(frozen=True, slots=True)
class TipState:
    """The VSL tip: position and deflection alpha = [alpha_x, alpha_y] (see docs/frames.md)."""

    t: float
    position: Vec3
    alpha: tuple[float, float]
    source: Literal["mocap", "model"] = "mocap"


@dataclass(frozen=True, slots=True)
class VehiclePose:
    """The vehicle position the ground station believes, with its source."""

    t: float
    position: Vec3
    source: Literal["mocap", "autopilot"]


# ---------------------------------------------------------------- health, alarms, markers


@dataclass(frozen=True, slots=True)
class LinkHealth:
    t: float
    name: str  # mavlink, leader, licas, vsl, mqtt, mocap
    up: bool
    age_s: float | None  # since the last message; None if never
    rate_hz: float
    rx: int = 0
    rejected: int = 0
    detail: str = ""
    connecting: bool = False  # down, but still in the start-up grace period: no alarm yet


@dataclass(frozen=True, slots=True)
class Alarm:
    t: float
    id: str  # stable key, e.g. "mavlink.lost"
    severity: Literal["info", "warning", "critical"]
    source: str
    text: str
    active: bool = True
    acked: bool = False


@dataclass(frozen=True, slots=True)
class TaskHealth:
    name: str
    state: Literal["running", "restarting", "failed", "stopped", "done"]
    restarts: int
    last_error: str | None


@dataclass(frozen=True, slots=True)
class Marker:
    t: float
    text: str


@dataclass(frozen=True, slots=True)
class AutopilotClock:
    """`vehicle/clock`: the autopilot's boot clock on ours (vehicle/timesync.py), from TIMESYNC.

    `boot_unix_s` is our Unix time at the autopilot's boot (time_boot_ms 0): a `time_boot_ms`
    stamp is at `boot_unix_s + time_boot_ms / 1000` on our clock, to within `rtt_ms / 2`.
    `system_boot_unix_s` is the same from the autopilot's own SYSTEM_TIME (its GPS clock; NaN
    until it has one)."""

    t: float
    boot_unix_s: float
    rtt_ms: float  # the round trip of the probe the estimate comes from (the shortest lately)
    samples: int
    system_boot_unix_s: float = math.nan


# ---------------------------------------------------------------- topics

TOPICS: dict[str, type] = {
    "vehicle/heartbeat": Heartbeat,
    "vehicle/attitude": Attitude,
    "vehicle/local_position": LocalPosition,
    "vehicle/global_position": GlobalPosition,
    "vehicle/hud": VfrHud,
    "vehicle/battery": Battery,
    "vehicle/statustext": StatusText,
    "vehicle/ekf": EkfStatus,
    "vehicle/gps": GpsRaw,
    "vehicle/sensors": SensorHealth,
    "vehicle/radio": RadioStatus,
    "vehicle/pose": VehiclePose,
    "mavlink/raw": MavlinkRaw,
    "vsl/state": VslState,
    "vsl/progress": VslProgress,
    "vsl/cmd": VslCommand,
    "vsl/status": VslNodeStatus,
    "teleop/leader": LeaderSample,
    "teleop/reference": FollowerReference,
    "teleop/state": TeleopState,
    "licas/feedback": LicasFeedback,
    "mocap/uav": MocapPose,
    "mocap/tip": MocapPose,
    "tip/state": TipState,
    "alarm": Alarm,  # published once per change of an alarm
    "marker": Marker,
    "vehicle/clock": AutopilotClock,  # vehicle/timesync.py
    # link/<name>: LinkHealth, one topic per link
}

# request topics (bus.request / bus.handle)
REQUESTS: dict[str, type] = {
    "cmd/vehicle/mode": SetModeCommand,
    "cmd/vehicle/arm": ArmCommand,
    "cmd/vehicle/goto": GotoCommand,
    "cmd/vehicle/vision": VisionPoseCommand,
    "cmd/vehicle/takeoff": TakeoffCommand,
    "cmd/vehicle/land": LandCommand,
    "cmd/vehicle/rtl": RtlCommand,
    "cmd/vehicle/hold": HoldCommand,
    "cmd/vehicle/kill": KillCommand,
    "cmd/vsl": VslCommand,
    "cmd/teleop": TeleopCommand,
    "cmd/licas/opcode": OpcodeCommand,
    "cmd/teleop/virtual_leader": LeaderSample,  # the dashboard's virtual leader (teleop.py)
    "cmd/alarm/ack": AlarmAck,
    "cmd/marker": MarkerCommand,
    "cmd/sim": SimCommand,  # groundstation/simcontrol.py: scenario control, simulator only
    "cmd/mqtt/publish": MqttPublish,  # groundstation/mqtt_link.py
}


def topic_type(topic: str) -> type | None:
    """The message class of a topic, including the `link/<name>` family."""
    if topic.startswith("link/"):
        return LinkHealth
    return TOPICS.get(topic) or REQUESTS.get(topic)


BYTES_ENCODING = "base64"  # how `to_dict` writes bytes (recordings before 0.2 used "hex")


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bytes):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def to_dict(msg: Any) -> dict[str, Any]:
    """A message as a JSON-ready dict (non-finite floats become null, bytes base64)."""
    return {f.name: _jsonable(getattr(msg, f.name)) for f in dataclasses.fields(msg)}


def decode_bytes(text: str, encoding: str = BYTES_ENCODING) -> bytes:
    """A bytes field back from its JSON text.

    Args:
        text: the field as `to_dict` wrote it.
        encoding: "base64" (what `to_dict` writes) or "hex" (recordings made before the switch;
            their `groundstation` metadata has no `bytes_encoding` key).

    Raises:
        ValueError: `text` is not valid in that encoding.
    """
    if encoding == "hex":
        return bytes.fromhex(text)
    try:
        return base64.b64decode(text, validate=True)
    except binascii.Error as exc:
        raise ValueError(f"not base64: {exc}") from None


# The JSON Schemas below stay inside the subset Foxglove's and Lichtblick's JSON-schema reader
# (`parseJsonSchema` in their message-definition code) accepts; a channel whose schema steps
# outside it is dropped whole with "Error in topic ...". Every field is one of:
#   boolean | string (plain, or contentEncoding "base64") | number | integer
#   | object with properties (checked recursively) | array whose items is one of those
#   (not an array) | oneOf made only of numeric `const`s.
# So `X | None` is X (the data may still hold null), a tuple is an array with `items`, a string
# Literal a string (its values kept as `enum`, which the reader ignores), bytes base64.


def _json_type(schema: dict[str, Any]) -> Any:
    return schema.get("type", "oneOf" if "oneOf" in schema else None)


def _schema_of(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is bool:
        return {"type": "boolean"}
    if tp is float:
        return {"type": "number"}
    if tp is int:
        return {"type": "integer"}
    if tp is str:
        return {"type": "string"}
    if tp is bytes:
        return {"type": "string", "contentEncoding": "base64"}
    if origin is Literal:
        if all(isinstance(a, str) for a in args):
            return {"type": "string", "enum": list(args)}
        if all(isinstance(a, int | float) and not isinstance(a, bool) for a in args):
            return {"oneOf": [{"title": str(a), "const": a} for a in args]}
        return {"type": "string"}
    if origin in (typing.Union, types.UnionType):
        # `X | None`: the non-null type; the value may still be null in the data
        kinds = [_schema_of(a) for a in args if a is not type(None)]
        if not kinds:
            return {"type": "string"}
        if len({json.dumps(k, sort_keys=True) for k in kinds}) == 1:
            return kinds[0]
        if all(_json_type(k) in ("number", "integer") for k in kinds):
            return {"type": "number"}
        return {"type": "string"}  # a union of unlike types: shown as text
    if origin in (tuple, list):
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            items = [_schema_of(a) for a in args]
            same = len({json.dumps(i, sort_keys=True) for i in items}) == 1
            item = items[0] if items and same else {"type": "number"} if all(
                _json_type(i) in ("number", "integer") for i in items) else {"type": "string"}
            return {"type": "array", "items": item, "minItems": len(args), "maxItems": len(args)}
        item = _schema_of(args[0]) if args else {"type": "string"}
        if item.get("type") == "array":
            item = {"type": "string"}  # arrays of arrays are outside the subset
        return {"type": "array", "items": item}
    if origin is dict or tp is dict:
        return {"type": "object", "properties": {}, "additionalProperties": True}
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        return _object_schema(tp)
    return {"type": "string"}  # Any and the like: free text as far as a viewer knows


def _object_schema(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {"type": "object",
            "properties": {f.name: _schema_of(hints[f.name]) for f in dataclasses.fields(cls)}}


def json_schema(cls: type) -> dict[str, Any]:
    """A JSON Schema (2020-12) for a message class, derived from its fields.

    It stays inside the subset Foxglove and Lichtblick read (see the comment above), so every
    recorded channel is plottable there.
    """
    fields = dataclasses.fields(cls)
    required = [
        f.name for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": cls.__name__,
        "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else cls.__name__,
        **_object_schema(cls),
        "required": required,
    }


@functools.cache
def _fields_and_hints(cls: type) -> tuple[tuple[dataclasses.Field[Any], ...], dict[str, Any]]:
    # typing.get_type_hints costs 60-700 us a call here: once per class is enough
    return dataclasses.fields(cls), typing.get_type_hints(cls)


def from_dict(cls: type, data: dict[str, Any], bytes_encoding: str = BYTES_ENCODING) -> Any:
    """Rebuild a message from `to_dict` output (lists back to tuples, base64 back to bytes).

    Args:
        cls: the message class.
        data: its `to_dict` form.
        bytes_encoding: "base64", or "hex" for a recording made before the switch
            (see `decode_bytes`).
    """
    fields, hints = _fields_and_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in fields:
        if f.name not in data:
            continue
        v = data[f.name]
        tp = hints[f.name]
        if tp is bytes and isinstance(v, str):
            v = decode_bytes(v, bytes_encoding)
        elif isinstance(v, list):
            v = _tupleize(v)
        elif v is None and tp is float:
            v = math.nan
        kwargs[f.name] = v
    return cls(**kwargs)


def _tupleize(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_tupleize(x) for x in v)
    return v
