"""`/api/state`: one JSON snapshot, derived from the bus's latest-value cache.

Nothing here keeps state of its own; every field comes from a message on the bus, so the
snapshot, the WebSocket frames and the recorder can never disagree.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

from groundstation.core.messages import (
    Attitude,
    Battery,
    EkfStatus,
    FollowerReference,
    GlobalPosition,
    GpsRaw,
    Heartbeat,
    LeaderSample,
    LicasFeedback,
    LinkHealth,
    LocalPosition,
    RadioStatus,
    SensorHealth,
    TeleopState,
    TipState,
    VehiclePose,
    VfrHud,
    VslProgress,
    VslState,
    to_dict,
)
from groundstation.devices.frames import pilot_attitude_deg

if TYPE_CHECKING:
    from groundstation.core.station import Station

# every link, in the dashboard's display order, with its label there (`GET /api/meta`)
LINK_LABELS = {"mavlink": "MAVLink", "leader": "Leader", "licas": "LiCAS", "vsl": "VSL node",
               "mqtt": "MQTT", "mocap": "Mocap"}
LINK_NAMES = tuple(LINK_LABELS)
MOCAP_POSE_STALE_S = 0.5  # a mocap `vehicle/pose` older than this yields to the autopilot's


def _finite(x: float | None) -> float | None:
    return x if x is not None and math.isfinite(x) else None


def _vehicle_health(gs: Station) -> dict[str, Any]:
    """The top bar's flight-critical health: EKF, GPS, sensors, radio (None: never received)."""
    bus = gs.bus
    ekf: EkfStatus | None = bus.latest("vehicle/ekf")
    gps: GpsRaw | None = bus.latest("vehicle/gps")
    sensors: SensorHealth | None = bus.latest("vehicle/sensors")
    radio: RadioStatus | None = bus.latest("vehicle/radio")
    return {
        "ekf": ({"healthy": ekf.healthy, "flags": ekf.flags, "velocity_variance": ekf.velocity_variance,
                 "pos_horiz_variance": ekf.pos_horiz_variance, "pos_vert_variance": ekf.pos_vert_variance,
                 "compass_variance": ekf.compass_variance, "age_s": bus.age_s("vehicle/ekf")}
                if ekf else None),
        "gps": ({"fix_type": gps.fix_type, "satellites": gps.satellites, "hdop": _finite(gps.hdop),
                 "age_s": bus.age_s("vehicle/gps")} if gps else None),
        "sensors": ({"present": sensors.present, "enabled": sensors.enabled, "health": sensors.health,
                     "unhealthy": list(sensors.unhealthy)} if sensors else None),
        "radio": ({"rssi": radio.rssi, "remrssi": radio.remrssi, "noise": radio.noise,
                   "remnoise": radio.remnoise, "rxerrors": radio.rxerrors, "fixed": radio.fixed,
                   "txbuf": radio.txbuf, "age_s": bus.age_s("vehicle/radio")} if radio else None),
    }


def _pilot(att: Attitude | None, gpos: GlobalPosition | None, hud: VfrHud | None) -> dict[str, Any]:
    """The pilot's instrument row, as QGroundControl shows it (NED/FRD, degrees): roll right wing
    down positive, pitch nose up positive, heading 0-360 clockwise from true north (from the
    autopilot's ATTITUDE), altitude above home (GLOBAL_POSITION_INT), ground speed and climb
    (VFR_HUD). Only the dashboard reads this; `attitude` stays FLU/ENU (docs/frames.md)."""
    roll = pitch = heading = None
    if att is not None:
        roll, pitch, heading = pilot_attitude_deg(att.roll, att.pitch, att.yaw)
    return {"roll_deg": roll, "pitch_deg": pitch, "heading_deg": heading,
            "alt_rel_m": gpos.relative_alt_m if gpos else None,
            "groundspeed_mps": hud.groundspeed_mps if hud else None,
            "climb_mps": hud.climb_mps if hud else None}


def _global_position(gs: Station) -> dict[str, Any] | None:
    """GLOBAL_POSITION_INT as the autopilot sent it: WGS84 degrees, altitude above mean sea
    level and above home, m; `t` its arrival (Unix s). None until it is heard."""
    g: GlobalPosition | None = gs.bus.latest("vehicle/global_position")
    if g is None:
        return None
    return {"t": g.t, "lat_deg": g.lat_deg, "lon_deg": g.lon_deg, "alt_m": _finite(g.alt_m),
            "relative_alt_m": _finite(g.relative_alt_m), "age_s": gs.bus.age_s("vehicle/global_position")}


def snapshot(gs: Station) -> dict[str, Any]:
    bus = gs.bus
    now = time.time()
    hb: Heartbeat | None = bus.latest("vehicle/heartbeat")
    att: Attitude | None = bus.latest("vehicle/attitude")
    lpos: LocalPosition | None = bus.latest("vehicle/local_position")
    pose: VehiclePose | None = bus.latest("vehicle/pose")
    bat: Battery | None = bus.latest("vehicle/battery")
    links: dict[str, Any] = {}
    for name in LINK_NAMES:
        h: LinkHealth | None = bus.latest(f"link/{name}")
        links[name] = (
            {"up": h.up, "age_s": _finite(h.age_s), "rate_hz": h.rate_hz, "rx": h.rx,
             "rejected": h.rejected, "detail": h.detail, "connecting": h.connecting}
            if h else {"up": False, "age_s": None, "rate_hz": 0.0, "rx": 0, "rejected": 0,
                       "detail": "not configured", "connecting": False}
        )
    if pose is not None and pose.source == "mocap" and lpos is not None and (
        (bus.age_s("vehicle/pose") or 0.0) > MOCAP_POSE_STALE_S
    ):
        pose = None  # motion capture went quiet: the autopilot's position is the better one
    if pose is not None:
        position: list[float] | None = list(pose.position)
        position_source: str | None = pose.source
    elif lpos is not None:
        position, position_source = [lpos.x, lpos.y, lpos.z], "autopilot"
    else:
        position, position_source = None, None
    vehicle = {
        "connected": links["mavlink"]["up"],
        "mode": hb.mode if hb else None,
        "armed": hb.armed if hb else False,
        "sysid": hb.sysid if hb else None,
        "attitude": (
            {"roll": att.roll, "pitch": att.pitch, "yaw": att.yaw,
             "rollspeed": att.rollspeed, "pitchspeed": att.pitchspeed, "yawspeed": att.yawspeed}
            if att else None
        ),
        "position": position,
        "position_source": position_source,
        "velocity": [lpos.vx, lpos.vy, lpos.vz] if lpos else None,
        "pilot": _pilot(att, bus.latest("vehicle/global_position"), bus.latest("vehicle/hud")),
        "global_position": _global_position(gs),
        "battery": (
            {"voltage_v": bat.voltage_v, "current_a": bat.current_a,
             "remaining_pct": bat.remaining_pct, "t": bat.t} if bat else None
        ),
    }
    vehicle.update(_vehicle_health(gs))
    vs: VslState | None = bus.latest("vsl/state")
    prog: VslProgress | None = bus.latest("vsl/progress")
    tip: TipState | None = bus.latest("tip/state")
    vsl = {
        "sigma": vs.sigma if vs else None,
        "sigma_target": vs.sigma_target if vs else None,
        "moving": vs.moving if vs else False,
        "encoder": vs.encoder if vs else None,
        "motor_target": vs.motor_target if vs else None,
        "load_n": vs.load_n if vs else None,
        "fault": vs.fault if vs else None,
        "last_cmd_id": vs.last_cmd_id if vs else None,
        "progress": to_dict(prog) if prog else None,
        "tip": {"position": list(tip.position) if tip else None,
                "alpha": list(tip.alpha) if tip else None,
                "source": tip.source if tip else None},
    }
    ts: TeleopState | None = bus.latest("teleop/state")
    fb: LicasFeedback | None = bus.latest("licas/feedback")
    leader: LeaderSample | None = bus.latest("teleop/leader")
    ref: FollowerReference | None = bus.latest("teleop/reference")
    teleop = {
        "state": ts.state if ts else "disabled",
        "reason": ts.reason if ts else "",
        "leader_source": ts.leader_source if ts else None,
        "align_progress": ts.align_progress if ts else 0.0,
        "leader": {"q_left": list(leader.q_left), "q_right": list(leader.q_right)} if leader else None,
        "reference": ({"q_left": list(ref.q_left), "q_right": list(ref.q_right),
                       "play_time": ref.play_time, "clamped": ref.clamped} if ref else None),
        "follower": to_dict(fb) if fb else None,
    }
    snap: dict[str, Any] = {
        "t": now,
        "vehicle_id": gs.config.vehicle,
        "vehicle": vehicle,
        "vsl": vsl,
        "teleop": teleop,
        "links": links,
        "alarms": [to_dict(a) for a in gs.alarms.listed()],
        "tasks": [to_dict(h) for h in gs.supervisor.health()],
        "urls": dict(gs.urls),
    }
    for name, fn in gs.extras.items():
        try:
            snap[name] = fn()
        except Exception as exc:  # a broken contributor must not break the snapshot
            snap[name] = {"error": f"{type(exc).__name__}: {exc}"}
    return snap
