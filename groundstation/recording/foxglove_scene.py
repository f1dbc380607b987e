"""`/scene`: a `foxglove.SceneUpdate` for Foxglove's (and Lichtblick's) 3D panel, as viser draws it.

Built in the recorder's writer thread from the messages it writes (never on the publish path),
at most `rate_hz` a second: the UAV (body box, nose, X frame), the VSL bent so that its chord
has the measured deflection alpha (the same `vsl_chain` the viser view draws) and coloured by
the measured sigma (blue flexible, red rigid), the LiCAS arms from `licas/feedback` (the
leader's pose from `teleop/leader` as thin orange ghost arms) and the tip. Frame `map` (ENU,
REP-105; `world` before), the frame `/tf` publishes `base_link` and `vsl_tip` in.

Each entity keeps its `id`, so every update replaces the previous one (lifetime 0).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from groundstation.core import messages as m
from groundstation.devices.licas.kinematics import arm_points
from groundstation.devices.vsl.shape import matrix_quat, quat_matrix, rpy_matrix, vsl_chain
from groundstation.view3d.settings import ARM_M, BLUE, RED, View3dSettings

SCENE_TOPIC = "/scene"

# ------------------------------------------------------------------ the schema (Foxglove's own)

_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_DURATION = {"type": "object", "title": "duration",
             "properties": {"sec": {"type": "integer"},
                            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _obj(title: str, props: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": props, "required": list(props)}


def _num(*names: str) -> dict[str, Any]:
    return {n: {"type": "number"} for n in names}


_VEC3 = _obj("foxglove.Vector3", _num("x", "y", "z"))
_POINT3 = _obj("foxglove.Point3", _num("x", "y", "z"))
_QUAT = _obj("foxglove.Quaternion", _num("x", "y", "z", "w"))
_POSE = _obj("foxglove.Pose", {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj("foxglove.Color", _num("r", "g", "b", "a"))


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


_PRIMITIVES = {
    "arrows": _obj("foxglove.ArrowPrimitive", {"pose": _POSE, **_num(
        "shaft_length", "shaft_diameter", "head_length", "head_diameter"), "color": _COLOR}),
    "cubes": _obj("foxglove.CubePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR}),
    "spheres": _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR}),
    "cylinders": _obj("foxglove.CylinderPrimitive", {"pose": _POSE, "size": _VEC3, **_num(
        "bottom_scale", "top_scale"), "color": _COLOR}),
    "lines": _obj("foxglove.LinePrimitive", {
        "type": {"title": "foxglove.LineType",
                 "oneOf": [{"title": "LINE_STRIP", "const": 0}, {"title": "LINE_LOOP", "const": 1},
                           {"title": "LINE_LIST", "const": 2}]},
        "pose": _POSE, "thickness": {"type": "number"}, "scale_invariant": {"type": "boolean"},
        "points": _arr(_POINT3), "color": _COLOR, "colors": _arr(_COLOR),
        "indices": _arr({"type": "integer", "minimum": 0})}),
    "triangles": _obj("foxglove.TriangleListPrimitive", {
        "pose": _POSE, "points": _arr(_POINT3), "color": _COLOR, "colors": _arr(_COLOR),
        "indices": _arr({"type": "integer", "minimum": 0})}),
    "texts": _obj("foxglove.TextPrimitive", {
        "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number"},
        "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}),
    "models": _obj("foxglove.ModelPrimitive", {
        "pose": _POSE, "scale": _VEC3, "color": _COLOR, "override_color": {"type": "boolean"},
        "url": {"type": "string"}, "media_type": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"}}),
}

SCENE_UPDATE_SCHEMA: dict[str, Any] = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": _arr(_obj("foxglove.SceneEntityDeletion", {
            "timestamp": _TIME,
            "type": {"title": "foxglove.SceneEntityDeletionType",
                     "oneOf": [{"title": "MATCHING_ID", "const": 0}, {"title": "ALL", "const": 1}]},
            "id": {"type": "string"}})),
        "entities": _arr(_obj("foxglove.SceneEntity", {
            "timestamp": _TIME, "frame_id": {"type": "string"}, "id": {"type": "string"},
            "lifetime": _DURATION, "frame_locked": {"type": "boolean"},
            "metadata": _arr(_obj("foxglove.KeyValuePair", {"key": {"type": "string"},
                                                            "value": {"type": "string"}})),
            **{name: _arr(schema) for name, schema in _PRIMITIVES.items()}})),
    },
}

# ------------------------------------------------------------------ building an update

_LINE_LIST = 2
_LINE_STRIP = 0


def _xyz(p: Any) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _pose(p: Any, r: np.ndarray | None = None) -> dict[str, Any]:
    w, x, y, z = matrix_quat(r) if r is not None else (1.0, 0.0, 0.0, 0.0)
    return {"position": _xyz(p), "orientation": {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}}


def _rgba(rgb: Any, a: float = 1.0) -> dict[str, float]:
    return {"r": float(rgb[0]) / 255, "g": float(rgb[1]) / 255, "b": float(rgb[2]) / 255, "a": a}


def sigma_color(sigma: float) -> dict[str, float]:
    """Blue at sigma 0 (flexible) to red at sigma 1 (rigid), as the viser view colours it."""
    s = min(1.0, max(0.0, sigma if math.isfinite(sigma) else 0.0))
    return _rgba(BLUE + (RED - BLUE) * s)


def _entity(eid: str, stamp: dict[str, int], **primitives: list[dict[str, Any]]) -> dict[str, Any]:
    e: dict[str, Any] = {"timestamp": stamp, "frame_id": "map", "id": eid,
                         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": []}
    for name in _PRIMITIVES:
        e[name] = primitives.get(name, [])
    return e


def _finite(v: Any, n: int) -> tuple[float, ...] | None:
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        return None
    return out if len(out) == n and all(math.isfinite(x) for x in out) else None


class SceneBuilder:
    """Keeps the latest pose, deflection, stiffness and joints; builds a SceneUpdate when due.

    Args:
        rate_hz: updates per second of recorded time (0: never).
        view: the link's geometry (length, attachment, segments), the viser view's `[view3d]`.
    """

    TOPICS = ("vehicle/pose", "vehicle/local_position", "vehicle/attitude", "mocap/uav", "tip/state",
              "vsl/state", "licas/feedback", "teleop/leader")

    def __init__(self, rate_hz: float = 10.0, view: View3dSettings | None = None) -> None:
        self.period_ns = int(1e9 / rate_hz) if rate_hz > 0 else 0
        self.view = view or View3dSettings()
        self.next_ns = 0
        self.position: tuple[float, ...] | None = None
        self.position_from_pose = False
        self.body = np.eye(3)
        self.yaw = 0.0
        self.alpha: tuple[float, float] | None = None
        self.tip: tuple[float, ...] | None = None
        self.sigma = 0.0
        self.follower: tuple[tuple[float, ...] | None, tuple[float, ...] | None] = (None, None)
        self.leader: tuple[tuple[float, ...] | None, tuple[float, ...] | None] = (None, None)
        self.built = 0

    def feed(self, topic: str, msg: Any) -> None:
        """Take what the scene needs from one recorded message."""
        if isinstance(msg, m.VehiclePose):
            p = _finite(msg.position, 3)
            if p is not None:
                self.position, self.position_from_pose = p, True
        elif isinstance(msg, m.LocalPosition) and not self.position_from_pose:
            self.position = _finite((msg.x, msg.y, msg.z), 3) or self.position
        elif isinstance(msg, m.Attitude):
            if all(math.isfinite(v) for v in (msg.roll, msg.pitch, msg.yaw)):
                self.body = rpy_matrix(msg.roll, msg.pitch, msg.yaw)
                self.yaw = msg.yaw
        elif isinstance(msg, m.MocapPose) and topic == "mocap/uav" and self.position is None:
            q = _finite(msg.q, 4)
            if q is not None:
                r = quat_matrix(np.array(q))
                self.body, self.yaw = r, math.atan2(r[1, 0], r[0, 0])
        elif isinstance(msg, m.TipState):
            a = _finite(msg.alpha, 2)
            self.alpha = (a[0], a[1]) if a is not None else None
            self.tip = _finite(msg.position, 3)
        elif isinstance(msg, m.VslState):
            if math.isfinite(msg.sigma):
                self.sigma = msg.sigma
        elif isinstance(msg, m.LicasFeedback):
            self.follower = (_finite(msg.q_left, 4), _finite(msg.q_right, 4))
        elif isinstance(msg, m.LeaderSample):
            self.leader = (_finite(msg.q_left, 4), _finite(msg.q_right, 4))

    def due(self, log_ns: int) -> bool:
        """True when an update is due at `log_ns` and there is a UAV position to draw."""
        return bool(self.period_ns) and self.position is not None and log_ns >= self.next_ns

    def build(self, log_ns: int) -> dict[str, Any]:
        """The SceneUpdate at `log_ns` (and the next one is due a period later)."""
        self.next_ns = log_ns + self.period_ns
        self.built += 1
        stamp = {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000}
        p = np.array(self.position if self.position is not None else (0.0, 0.0, 0.0))
        body = self.body
        points, rots = vsl_chain(p, body, self.yaw, self.alpha, self.view)
        grey, dark = _rgba((60, 60, 70)), _rgba((90, 90, 100))
        frame = [p + body @ np.array([math.cos(a), math.sin(a), 0.0]) * ARM_M
                 for a in (math.pi / 4, -3 * math.pi / 4, -math.pi / 4, 3 * math.pi / 4)]
        uav = _entity(
            "uav", stamp,
            cubes=[{"pose": _pose(p, body), "size": _xyz((0.22, 0.14, 0.08)), "color": grey},
                   {"pose": _pose(p + body @ np.array([0.13, 0.0, 0.0]), body),
                    "size": _xyz((0.06, 0.04, 0.03)), "color": _rgba((240, 200, 0))}],
            lines=[{"type": _LINE_LIST, "pose": _pose((0, 0, 0)), "thickness": 0.02,
                    "scale_invariant": False, "points": [_xyz(q) for q in frame], "color": dark,
                    "colors": [], "indices": []}],
            spheres=[{"pose": _pose(q), "size": _xyz((0.24, 0.24, 0.02)),
                      "color": _rgba((230, 120, 30) if k in (0, 3) else (80, 80, 80), 0.6)}
                     for k, q in enumerate(frame)])
        color = sigma_color(self.sigma)
        vsl = _entity(
            "vsl", stamp,
            lines=[{"type": _LINE_STRIP, "pose": _pose((0, 0, 0)), "thickness": 0.035,
                    "scale_invariant": False, "points": [_xyz(q) for q in points], "color": color,
                    "colors": [], "indices": []}],
            texts=[{"pose": _pose(points[len(points) // 2] + np.array([0.1, 0.0, 0.0])),
                    "billboard": True, "font_size": 14.0, "scale_invariant": True,
                    "color": color, "text": f"sigma {self.sigma:.2f}"}])
        end, base_r = points[-1], rots[-1]
        arms = [_arms_line(self.follower, end, base_r, 0.025, _rgba((30, 30, 30)))]
        if self.leader[0] is not None or self.leader[1] is not None:
            arms.append(_arms_line(self.leader, end, base_r, 0.008, _rgba((255, 150, 0))))
        licas = _entity(
            "licas", stamp, lines=arms,
            cubes=[{"pose": _pose(end + base_r @ np.array([0.0, 0.0, 0.03]), base_r),
                    "size": _xyz((0.12, 0.32, 0.06)), "color": _rgba((200, 200, 210))}])
        tip = self.tip if self.tip is not None else tuple(end)
        tip_e = _entity("tip", stamp, spheres=[{"pose": _pose(tip), "size": _xyz((0.06, 0.06, 0.06)),
                                                "color": _rgba((0, 170, 90))}])
        return {"deletions": [], "entities": [uav, vsl, licas, tip_e]}


def _arms_line(q: tuple[tuple[float, ...] | None, tuple[float, ...] | None], base: np.ndarray,
               r: np.ndarray, thickness: float, color: dict[str, float]) -> dict[str, Any]:
    pts: list[dict[str, float]] = []
    for side, joints in ((+1, q[0]), (-1, q[1])):
        chain = [base + r @ x for x in arm_points(joints or (0.0,) * 4, side)]
        for a, b in zip(chain[:-1], chain[1:], strict=True):
            pts += [_xyz(a), _xyz(b)]
    return {"type": _LINE_LIST, "pose": _pose((0, 0, 0)), "thickness": thickness,
            "scale_invariant": False, "points": pts, "color": color, "colors": [], "indices": []}
