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

import dataclasses
import functools
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

from devices.vsl.payloads import VslState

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
class Battery:
    t: float
    voltage_v: float
    current_a: float
    remaining_pct: float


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
    action: Literal["enable", "disable", "estop"]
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


# ---------------------------------------------------------------- topics

TOPICS: dict[str, type] = {
    "vehicle/heartbeat": Heartbeat,
    "vehicle/attitude": Attitude,
    "vehicle/local_position": LocalPosition,
    "vehicle/global_position": GlobalPosition,
    "vehicle/battery": Battery,
    "vehicle/statustext": StatusText,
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
    # link/<name>: LinkHealth, one topic per link
}

# request topics (bus.request / bus.handle)
REQUESTS: dict[str, type] = {
    "cmd/vehicle/mode": SetModeCommand,
    "cmd/vehicle/arm": ArmCommand,
    "cmd/vehicle/goto": GotoCommand,
    "cmd/vehicle/vision": VisionPoseCommand,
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


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def to_dict(msg: Any) -> dict[str, Any]:
    """A message as a JSON-ready dict (non-finite floats become null, bytes hex)."""
    return {f.name: _jsonable(getattr(msg, f.name)) for f in dataclasses.fields(msg)}


def _schema_of(tp: Any) -> dict[str, Any]:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is float:
        return {"type": "number"}
    if tp is int:
        return {"type": "integer"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is str:
        return {"type": "string"}
    if tp is bytes:
        return {"type": "string", "contentEncoding": "hex"}
    if tp is type(None):
        return {"type": "null"}
    if origin is Literal:
        return {"enum": list(args)}
    if origin in (typing.Union, types.UnionType):
        return {"anyOf": [_schema_of(a) for a in args]}
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return {"type": "array", "items": _schema_of(args[0])}
        return {"type": "array", "prefixItems": [_schema_of(a) for a in args],
                "minItems": len(args), "maxItems": len(args)}
    if origin is list:
        return {"type": "array", "items": _schema_of(args[0]) if args else {}}
    if origin is dict:
        return {"type": "object"}
    return {}


def json_schema(cls: type) -> dict[str, Any]:
    """A JSON Schema (2020-12) for a message class, derived from its fields."""
    hints = typing.get_type_hints(cls)
    props = {f.name: _schema_of(hints[f.name]) for f in dataclasses.fields(cls)}
    required = [
        f.name for f in dataclasses.fields(cls)
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": cls.__name__,
        "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else cls.__name__,
        "type": "object",
        "properties": props,
        "required": required,
    }


@functools.cache
def _fields_and_hints(cls: type) -> tuple[tuple[dataclasses.Field[Any], ...], dict[str, Any]]:
    # typing.get_type_hints costs 60-700 us a call here: once per class is enough
    return dataclasses.fields(cls), typing.get_type_hints(cls)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Rebuild a message from `to_dict` output (lists back to tuples, hex back to bytes)."""
    fields, hints = _fields_and_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in fields:
        if f.name not in data:
            continue
        v = data[f.name]
        tp = hints[f.name]
        if tp is bytes and isinstance(v, str):
            v = bytes.fromhex(v)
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
