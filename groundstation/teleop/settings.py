"""The `[teleop]` table: the relay's gates, maps and limits (read by main and by the relay process).

Dependency-light on purpose: the relay process (`python -m groundstation.teleop.relay`) imports it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from groundstation.core.config import ConfigError
from groundstation.devices import urls


@dataclass
class TeleopSettings:
    """The `[teleop]` table. Angles in rad unless the name says `_deg`.

    Joint vectors are [q1, q2, q3, q4] per arm (LiCAS A1: shoulder pitch, shoulder roll,
    shoulder yaw, elbow; see docs/teleop.md). The leader -> follower map is
    `follower = sign * scale * leader + offset`, per joint.
    """

    leader_allow: list[str] = field(default_factory=list)  # "host:port" or "host"; empty: lock the first (loopback only)
    leader_unit: str = "rad"  # the leader's joint unit, "rad" or "deg" (converted once, at the input)
    play_time_s: float = 0.0  # 0: the measured leader period (EWMA)
    play_time_min_s: float = 0.001
    play_time_max_s: float = 0.2
    period_ewma_alpha: float = 0.1
    hold_timeout_s: float = 0.1
    virtual_hold_timeout_s: float = 0.5  # the dashboard's virtual leader streams slower
    max_speed: float = 6.0  # rad/s, relative to the last sent reference
    align_speed: float = 0.5  # rad/s per joint while aligning
    align_tolerance: float = 0.05  # rad, max joint error to enter tracking
    align_rate_hz: float = 100.0
    align_timeout_s: float = 5.0  # aligning not converged this long after its reference could arrive: hold
    feedback_max_age_s: float = 0.5  # older feedback cannot be aligned from
    feedback_publish_hz: float = 50.0  # licas/feedback bus rate; 0: every packet
    leader_timeout_s: float = 0.5  # link monitor "leader"
    licas_timeout_s: float = 0.5  # link monitor "licas"
    keepalive_period_s: float = 0.5
    opcode_repeat: int = 3  # terminate (-1) is sent this many times ...
    opcode_repeat_interval_s: float = 0.1  # ... this far apart
    lock_release_s: float = 5.0  # with leader_allow: a silent locked leader may be replaced by a listed one (not while tracking)
    # the relay process (docs/teleop.md "The relay process")
    main_watchdog_s: float = 1.0  # main silent this long (hung): tracking/aligning -> hold
    heartbeat_hz: float = 20.0  # main -> relay heartbeats
    bus_rate_hz: float = 100.0  # teleop/leader and teleop/reference to the bus at most; 0: every sample
    status_hz: float = 20.0  # relay -> main counters and state (and at once on a state change)
    relay_stall_s: float = 1.0  # no status from a living relay this long: alarm teleop.relay_stalled
    relay_start_timeout_s: float = 10.0  # the relay process must report its ports within this
    relay_nice: int = -10  # the relay process's niceness (scheduled first when a datagram wakes it); 0: as main
    command_http: str = ""  # the relay's own HTTP command port (e-stop, enable, disable without main): "" the API's host and a free port, "HOST:PORT", or "off"; --teleop-http
    left_min_deg: list[float] = field(default_factory=lambda: [-90.0, -20.0, -90.0, -150.0])
    left_max_deg: list[float] = field(default_factory=lambda: [90.0, 90.0, 90.0, 150.0])
    right_min_deg: list[float] = field(default_factory=lambda: [-90.0, -90.0, -90.0, -150.0])
    right_max_deg: list[float] = field(default_factory=lambda: [90.0, 20.0, 90.0, 150.0])
    left_sign: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_sign: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    right_scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 1.0])
    left_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])
    right_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0, 0.0])

    def check(self) -> None:
        """Raise ConfigError naming the `[teleop]` key that is wrong."""
        for name in ("left_min_deg", "left_max_deg", "right_min_deg", "right_max_deg", "left_sign",
                     "right_sign", "left_scale", "right_scale", "left_offset", "right_offset"):
            v = getattr(self, name)
            if len(v) != 4 or not all(math.isfinite(x) for x in v):
                raise ConfigError(f"[teleop].{name}: expected 4 finite numbers (q1..q4), got {v!r}")
        if self.leader_unit not in ("rad", "deg"):
            raise ConfigError(f"[teleop].leader_unit: {self.leader_unit!r} must be \"rad\" or \"deg\"")
        for side in ("left", "right"):
            lo, hi = getattr(self, f"{side}_min_deg"), getattr(self, f"{side}_max_deg")
            if any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ConfigError(f"[teleop].{side}_min_deg must be below {side}_max_deg joint by joint")
            if any(s not in (1.0, -1.0) for s in getattr(self, f"{side}_sign")):
                raise ConfigError(f"[teleop].{side}_sign: each entry must be 1 or -1")
        for name in ("hold_timeout_s", "virtual_hold_timeout_s", "max_speed", "align_speed",
                     "align_tolerance", "align_rate_hz", "feedback_max_age_s", "leader_timeout_s",
                     "licas_timeout_s", "keepalive_period_s", "play_time_min_s", "play_time_max_s",
                     "main_watchdog_s", "heartbeat_hz", "status_hz", "relay_start_timeout_s",
                     "align_timeout_s", "relay_stall_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"[teleop].{name}: must be a positive number, got {v!r}")
        if not 0 < self.period_ewma_alpha <= 1:
            raise ConfigError("[teleop].period_ewma_alpha: must be in (0, 1]")
        if 1.0 / self.status_hz >= self.relay_stall_s:
            raise ConfigError("[teleop].relay_stall_s: must be longer than the status period "
                              "(1 / status_hz; default 1.0 s against 20 Hz)")
        if 1.0 / self.heartbeat_hz >= self.main_watchdog_s:
            raise ConfigError("[teleop].heartbeat_hz: the heartbeat period must be shorter than "
                              "main_watchdog_s (default 20 Hz against 1.0 s)")
        if isinstance(self.relay_nice, bool) or not isinstance(self.relay_nice, int) or not -20 <= self.relay_nice <= 19:
            raise ConfigError("[teleop].relay_nice: an integer from -20 to 19 (0: the same as main)")
        if not (math.isfinite(self.bus_rate_hz) and self.bus_rate_hz >= 0):
            raise ConfigError("[teleop].bus_rate_hz: must be >= 0 (0 = every sample)")
        if self.play_time_s < 0:
            raise ConfigError("[teleop].play_time_s: must be >= 0 (0 = measured leader period)")
        if self.command_http not in ("", "off"):
            try:
                urls.split_hostport(self.command_http, "command_http")
            except ValueError as exc:
                raise ConfigError(f"[teleop].command_http: {exc} (\"\": the API's host and a free port; "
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
        raise ConfigError(f"[teleop].leader_allow: {entry!r} is not 'host' or 'host:port'") from None


def settings_to_dict(s: TeleopSettings) -> dict[str, Any]:
    """The table as plain JSON values (what main hands the relay process)."""
    return asdict(s)


def settings_from_dict(d: dict[str, Any]) -> TeleopSettings:
    """The inverse of `settings_to_dict`, checked."""
    s = TeleopSettings(**d)
    s.check()
    return s


def parse_allow(entry: str) -> tuple[str, int | None]:
    """One `leader_allow` entry: ("host", port) or ("host", None)."""
    return _parse_allow(entry)
