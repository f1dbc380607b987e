"""The `[teleop]` table: the relay's gates, maps and limits (read by main and by the relay process).

Dependency-light on purpose: the relay process (`python -m groundstation.teleop.relay`) imports it.
Built and validated as every table is (`devices/tables.py`): the limits are declared on the
fields, the rules across fields in `__post_init__`; main builds it from the config file, the
relay from the init main sends it, both through `tables.build`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Annotated, Any, Literal

from pydantic import Field

from groundstation.core.config import ConfigError, build_dataclass
from groundstation.devices import urls
from groundstation.devices.tables import NonNegative, Positive

Finite = Annotated[float, Field(allow_inf_nan=False)]
Joints = Annotated[list[Finite], Field(min_length=4, max_length=4)]  # q1..q4


@dataclass
class TeleopSettings:
    """The `[teleop]` table. Angles in rad unless the name says `_deg`.

    Joint vectors are [q1, q2, q3, q4] per arm (LiCAS A1: shoulder pitch, shoulder roll,
    shoulder yaw, elbow; see docs/teleop.md). The leader -> follower map is
    `follower = sign * scale * leader + offset`, per joint.
    """

    leader_allow: list[str] = field(default_factory=list)  # "host:port" or "host"; empty: lock the first (loopback only)
    leader_unit: Literal["rad", "deg"] = "rad"  # the leader's joint unit, "rad" or "deg" (converted once, at the input)
    play_time_s: NonNegative = 0.0  # 0: the measured leader period (EWMA)
    play_time_min_s: Positive = 0.001
    play_time_max_s: Positive = 0.2
    period_ewma_alpha: Annotated[float, Field(gt=0, le=1)] = 0.1
    hold_timeout_s: Positive = 0.1
    virtual_hold_timeout_s: Positive = 0.5  # the dashboard's virtual leader streams slower
    max_speed: Positive = 6.0  # rad/s, relative to the last sent reference
    align_speed: Positive = 0.5  # rad/s per joint while aligning
    align_tolerance: Positive = 0.05  # rad, max joint error to enter tracking
    align_rate_hz: Positive = 100.0
    align_timeout_s: Positive = 5.0  # aligning not converged this long after its reference could arrive: hold
    feedback_max_age_s: Positive = 0.5  # older feedback cannot be aligned from
    feedback_publish_hz: float = 50.0  # licas/feedback bus rate; 0: every packet
    leader_timeout_s: Positive = 0.5  # link monitor "leader"
    licas_timeout_s: Positive = 0.5  # link monitor "licas"
    keepalive_period_s: Positive = 0.5
    opcode_repeat: int = 3  # terminate (-1) is sent this many times ...
    opcode_repeat_interval_s: float = 0.1  # ... this far apart
    lock_release_s: float = 5.0  # with leader_allow: a silent locked leader may be replaced by a listed one (not while tracking)
    # the relay process (docs/teleop.md "The relay process")
    main_watchdog_s: Positive = 1.0  # main silent this long (hung): tracking/aligning -> hold
    heartbeat_hz: Positive = 20.0  # main -> relay heartbeats
    bus_rate_hz: NonNegative = 100.0  # teleop/leader and teleop/reference to the bus at most; 0: every sample
    status_hz: Positive = 20.0  # relay -> main counters and state (and at once on a state change)
    relay_stall_s: Positive = 1.0  # no status from a living relay this long: alarm teleop.relay_stalled
    relay_start_timeout_s: Positive = 10.0  # the relay process must report its ports within this
    relay_nice: Annotated[int, Field(ge=-20, le=19)] = -10  # the relay process's niceness (scheduled first when a datagram wakes it); 0: as main
    command_http: str = ""  # the relay's own HTTP command port (e-stop, enable, disable without main): "" the API's host and a free port, "HOST:PORT", or "off"; --teleop-http
    left_min_deg: Joints = field(default_factory=lambda: [-90.0, -20.0, -90.0, -150.0])
    left_max_deg: Joints = field(default_factory=lambda: [90.0, 90.0, 90.0, 150.0])
    right_min_deg: Joints = field(default_factory=lambda: [-90.0, -90.0, -90.0, -150.0])
    right_max_deg: Joints = field(default_factory=lambda: [90.0, 20.0, 90.0, 150.0])
    left_sign: Joints = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_sign: Joints = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_scale: Joints = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_scale: Joints = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_offset: Joints = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    right_offset: Joints = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        """The rules across fields (pydantic runs this too): ValueError naming the key."""
        for side in ("left", "right"):
            lo, hi = getattr(self, f"{side}_min_deg"), getattr(self, f"{side}_max_deg")
            if any(a >= b for a, b in zip(lo, hi, strict=False)):
                raise ValueError(f"{side}_min_deg must be below {side}_max_deg joint by joint")
            if any(s not in (1.0, -1.0) for s in getattr(self, f"{side}_sign")):
                raise ValueError(f"{side}_sign: each entry must be 1 or -1")
        if self.status_hz > 0 and 1.0 / self.status_hz >= self.relay_stall_s:
            raise ValueError("relay_stall_s: must be longer than the status period "
                             "(1 / status_hz; default 1.0 s against 20 Hz)")
        if self.heartbeat_hz > 0 and 1.0 / self.heartbeat_hz >= self.main_watchdog_s:
            raise ValueError("heartbeat_hz: the heartbeat period must be shorter than "
                             "main_watchdog_s (default 20 Hz against 1.0 s)")
        if self.command_http not in ("", "off"):
            try:
                urls.split_hostport(self.command_http, "command_http")
            except ValueError as exc:
                raise ValueError(f"command_http: {exc} (\"\": the API's host and a free port; "
                                 "\"off\": no command port)") from None
        for entry in self.leader_allow:
            _parse_allow(entry)


def _parse_allow(entry: str) -> tuple[str, int | None]:
    host, sep, port = entry.rpartition(":")
    if not sep:
        return entry, None
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        raise ConfigError(f"leader_allow: {entry!r} is not 'host' or 'host:port'") from None


def settings_to_dict(s: TeleopSettings) -> dict[str, Any]:
    """The table as plain JSON values (what main hands the relay process)."""
    return asdict(s)


def settings_from_dict(d: dict[str, Any]) -> TeleopSettings:
    """The inverse of `settings_to_dict`, validated as the config file's table is."""
    return build_dataclass(TeleopSettings, d, "[teleop]")


def parse_allow(entry: str) -> tuple[str, int | None]:
    """One `leader_allow` entry: ("host", port) or ("host", None)."""
    return _parse_allow(entry)
