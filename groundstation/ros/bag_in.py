"""A ROS bag read as our log: the adapter that lets report, replay and export open a lab's bags.

`open_log(path)` returns our `LogReader` for an MCAP file, and a `BagLog` for a ROS 1 `.bag`
or a ROS 2 bag folder (its `metadata.yaml`). `BagLog.messages()` yields the same
`recording.reader.LogRecord`s our recordings hold (topic `vehicle/pose`, JSON of
`messages.to_dict` shape, schema `groundstation.<Class>`), so the code that reads them is the
same. Message types come from the bag's own definitions (rosbags' `AnyReader` builds its
type store from the connections' `msgdef`), so a lab's `mavros_msgs/State` or its own VSL
message decodes with no ROS installed. Which topics hold what: `topic_map.py`.

`log_ns` is the bag's receive time; each message's `t` is its header stamp (or that time if
it has none): the report lines the two up as it does for our recordings.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

from groundstation.devices.frames import quat_to_euler
from groundstation.recording.reader import LogError, LogReader, LogRecord, ProgressFn
from groundstation.ros import names
from groundstation.ros import topic_map as tmap

Emit = list[tuple[str, dict[str, Any]]]


def is_bag(path: str | os.PathLike[str]) -> bool:
    """A ROS 1 bag (`.bag` file) or a ROS 2 bag (a folder with `metadata.yaml`)."""
    p = Path(path)
    return (p.is_file() and p.suffix == ".bag") or (p.is_dir() and (p / "metadata.yaml").is_file())


def open_log(path: str | os.PathLike[str], strict: bool = False, salvage: bool = False,
             progress: ProgressFn | None = None, topic_map: str | None = None) -> Any:
    """Our `LogReader` for an MCAP log, a `BagLog` for a ROS bag (`--topic-map` applies to it)."""
    if is_bag(path):
        return BagLog(path, tmap.load(topic_map), progress)
    if topic_map is not None:
        raise LogError(f"{path}: --topic-map is for ROS bags (.bag, or a folder with metadata.yaml)")
    if Path(path).is_dir():
        raise LogError(f"{path}: a folder, but not a ROS 2 bag (no metadata.yaml)")
    return LogReader(path, strict, progress, salvage)


def _num(v: Any) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _field(msg: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        msg = getattr(msg, name, None)
        if msg is None:
            return None
    return msg


def _stamp_s(msg: Any, ns: int) -> float:
    st = _field(msg, ("header", "stamp"))
    if st is not None:
        sec = getattr(st, "sec", None)
        nsec = getattr(st, "nanosec", getattr(st, "nsec", 0))
        if isinstance(sec, int) and sec > 0:
            return sec + nsec / 1e9
    return ns / 1e9


def _xyz(v: Any) -> list[float | None]:
    return [_num(getattr(v, a, None)) for a in ("x", "y", "z")]


def _wxyz(q: Any) -> list[float | None]:
    return [_num(getattr(q, a, None)) for a in ("w", "x", "y", "z")]


class BagLog:
    """A ROS bag with the interface of `LogReader` that report, replay and export use.

    Args:
        path: the `.bag` file or the ROS 2 bag folder.
        tm: which topics hold what.
        progress: called with (messages read, messages in the bag).
    """

    def __init__(self, path: str | os.PathLike[str], tm: tmap.TopicMap | None = None,
                 progress: ProgressFn | None = None) -> None:
        self.path = Path(path)
        self.tm = tm or tmap.TopicMap()
        self.progress = progress
        self.truncated: str | None = None
        self.complete = True
        fmt = "ros1" if self.path.suffix == ".bag" else "ros2"
        self.metadata: dict[str, dict[str, str]] = {"groundstation": {"source": f"{fmt} bag"}}
        self.fmt = fmt

    # ---------------------------------------------------------------- the adapter's state

    def _reset(self) -> None:
        self.vsl: dict[str, float | None] = {}
        self.tip: dict[str, Any] = {}
        self.uav_p: list[float | None] | None = None
        self.pending: list[tuple[int, str, Callable[[], dict[str, Any]]]] = []

    def _handlers(self, topics: set[str]) -> dict[str, list[Callable[[Any, int], Emit]]]:
        h: dict[str, list[Callable[[Any, int], Emit]]] = {}

        def add(topic: str, fn: Callable[[Any, int], Emit]) -> None:
            if topic in topics:
                h.setdefault(topic, []).append(fn)

        mv = self.tm.mavros
        add(mv["pose"], self._pose)
        add(mv["imu"], self._imu)
        add(mv["state"], self._state)
        add(mv["battery"], self._battery)
        add(mv["global"], self._global)
        for body in ("uav", "tip"):
            for t in self.tm.mocap_topics(body):
                add(t, self._mocap(body))
        vsl = {k: s for k, s in self.tm.vsl.items() if s.topic in topics}
        primary = next((k for k in ("sigma", "sigma_target", "load_n", "encoder") if k in vsl), None)
        for key, src in vsl.items():
            add(src.topic, self._vsl(key, src.path, key == primary))
        tip = self.tm.tip
        alpha = [k for k in ("alpha_x", "alpha_y") if tip[k].topic in topics]
        if tip["pose"].topic in topics:
            # with alpha topics the pose is the tip's position; without, it is a mocap body
            add(tip["pose"].topic, self._tip_pose if alpha else self._mocap("tip"))
        for key in alpha:
            add(tip[key].topic, self._alpha(key, tip[key].path, key == alpha[0]))
        for role in ("leader", "reference", "follower"):
            add(self.tm.licas[role], self._joints(role))
        return h

    # ---------------------------------------------------------------- one per kind of message

    def _pose(self, msg: Any, ns: int) -> Emit:
        p = _xyz(_field(msg, ("pose", "position")))
        self.uav_p = p
        return [("vehicle/pose", {"t": _stamp_s(msg, ns), "position": p, "source": "autopilot"})]

    def _imu(self, msg: Any, ns: int) -> Emit:
        q = _wxyz(msg.orientation)
        if any(x is None for x in q):
            return []
        r, p, y = quat_to_euler([float(x) for x in q if x is not None])
        w = _xyz(msg.angular_velocity)
        return [("vehicle/attitude", {"t": _stamp_s(msg, ns), "roll": r, "pitch": p, "yaw": y,
                                      "rollspeed": w[0], "pitchspeed": w[1], "yawspeed": w[2]})]

    def _state(self, msg: Any, ns: int) -> Emit:
        status = getattr(msg, "system_status", 0)
        return [("vehicle/heartbeat", {
            "t": _stamp_s(msg, ns), "mode": str(getattr(msg, "mode", "")), "custom_mode": 0,
            "armed": bool(getattr(msg, "armed", False)),
            "system_status": int(status) if isinstance(status, int) else 0,
            "mav_type": 2, "autopilot": 3, "sysid": 1, "compid": 1})]

    def _battery(self, msg: Any, ns: int) -> Emit:
        pct = _num(getattr(msg, "percentage", None))
        cells = getattr(msg, "cell_voltage", [])
        return [("vehicle/battery", {
            "t": _stamp_s(msg, ns), "voltage_v": _num(getattr(msg, "voltage", None)),
            "current_a": _num(getattr(msg, "current", None)),
            "remaining_pct": None if pct is None else pct * 100.0,
            "cells_v": [_num(c) for c in cells]})]

    def _global(self, msg: Any, ns: int) -> Emit:
        return [("vehicle/global_position", {
            "t": _stamp_s(msg, ns), "lat_deg": _num(getattr(msg, "latitude", None)),
            "lon_deg": _num(getattr(msg, "longitude", None)),
            "alt_m": _num(getattr(msg, "altitude", None)), "relative_alt_m": None})]

    def _mocap(self, body: str) -> Callable[[Any, int], Emit]:
        def fn(msg: Any, ns: int) -> Emit:
            p = _xyz(_field(msg, ("pose", "position")))
            if body == "tip":
                self.tip["p"] = p
            return [(f"mocap/{body}", {"t": _stamp_s(msg, ns), "body": body, "p": p,
                                       "q": _wxyz(_field(msg, ("pose", "orientation")))})]
        return fn

    def _tip_pose(self, msg: Any, ns: int) -> Emit:
        self.tip["p"] = _xyz(_field(msg, ("pose", "position")))
        return []

    def _alpha(self, key: str, path: tuple[str, ...], primary: bool) -> Callable[[Any, int], Emit]:
        def fn(msg: Any, ns: int) -> Emit:
            self.tip[key] = _num(_field(msg, path))
            if not primary:
                return []
            t = _stamp_s(msg, ns)

            def build() -> dict[str, Any]:
                # the tip's position from its pose topic; without one, the UAV's (docs/recording.md)
                pos = self.tip.get("p") or self.uav_p or [None, None, None]
                return {"t": t, "position": pos, "source": "mocap",
                        "alpha": [self.tip.get("alpha_x"), self.tip.get("alpha_y", 0.0)]}
            self._defer("tip/state", ns, build)
            return []
        return fn

    def _vsl(self, key: str, path: tuple[str, ...], primary: bool) -> Callable[[Any, int], Emit]:
        def fn(msg: Any, ns: int) -> Emit:
            self.vsl[key] = _num(_field(msg, path))
            if not primary:
                return []
            t = _stamp_s(msg, ns)

            def build() -> dict[str, Any]:
                v = self.vsl
                enc = v.get("encoder")
                return {"t": t, "sigma_target": v.get("sigma_target"), "sigma": v.get("sigma"),
                        "encoder": int(enc) if enc is not None else 0, "motor_target": 0,
                        "load_n": v.get("load_n"), "moving": False, "fault": None, "last_cmd_id": None}
            self._defer("vsl/state", ns, build)
            return []
        return fn

    def _defer(self, topic: str, ns: int, build: Callable[[], dict[str, Any]]) -> None:
        """A record made of several topics goes out once every message of its time is in (the
        VSL node's sigma, target and load published at one stamp, in any order)."""
        self.pending.append((ns, topic, build))

    def _flush(self, before_ns: int | None) -> list[tuple[int, str, dict[str, Any]]]:
        out = []
        while self.pending and (before_ns is None or self.pending[0][0] < before_ns):
            ns, topic, build = self.pending.pop(0)
            out.append((ns, topic, build()))
        return out

    def _joints(self, role: str) -> Callable[[Any, int], Emit]:
        def arr(msg: Any, name: str, order: list[int] | None) -> list[list[float | None]]:
            vals = [_num(x) for x in getattr(msg, name, [])]
            if order is not None and len(vals) == len(order):
                vals = [vals[i] for i in order]
            vals = (vals + [None] * 8)[:8] if vals else [0.0] * 8
            return [vals[:4], vals[4:]]

        def fn(msg: Any, ns: int) -> Emit:
            got = list(getattr(msg, "name", []))
            order = [got.index(j) for j in names.JOINTS] if all(j in got for j in names.JOINTS) else None
            t = _stamp_s(msg, ns)
            q = arr(msg, "position", order)
            if role == "leader":
                return [("teleop/leader", {"t": t, "source": f"{self.tm.licas[role]}", "play_time": t,
                                           "q_left": q[0], "q_right": q[1], "timestamp": t})]
            if role == "reference":
                return [("teleop/reference", {"t": t, "mode": 0, "play_time": t, "q_left": q[0],
                                              "q_right": q[1], "clamped": False})]
            dq, tau = arr(msg, "velocity", order), arr(msg, "effort", order)
            zero3, zero4 = [0.0] * 3, [0.0] * 4
            return [("licas/feedback", {"t": t, "packet_id": 0, "p_left": zero3, "p_right": zero3,
                                        "q_left": q[0], "q_right": q[1], "dq_left": dq[0], "dq_right": dq[1],
                                        "tau_left": tau[0], "tau_right": tau[1], "pwm_left": zero4,
                                        "pwm_right": zero4})]
        return fn

    # ---------------------------------------------------------------- the reader's interface

    def topics(self) -> dict[str, tuple[str, int]]:
        """The bag's own topics: type and message count."""
        r = self._open()
        try:
            return {c.topic: (c.msgtype, c.msgcount) for c in r.connections}
        finally:
            r.close()

    def _open(self) -> Any:
        try:
            from rosbags.highlevel import AnyReader
        except ImportError:
            raise LogError(f"{self.path}: reading ROS bags needs rosbags: "
                           "pip install 'groundstation[ros]'") from None
        from groundstation.ros.types import typestore

        try:
            r = AnyReader([self.path], default_typestore=typestore(self.fmt))  # type: ignore[arg-type]
            r.open()
        except Exception as exc:  # rosbags' errors are many; all mean "not a readable bag"
            raise LogError(f"{self.path}: not a readable ROS bag: {exc}") from None
        return r

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
        """Our records from the bag, in time order (optionally only these bus `topics`)."""
        wanted = set(topics) if topics is not None else None
        self._reset()
        r = self._open()
        try:
            handlers = self._handlers({c.topic for c in r.connections})
            conns = [c for c in r.connections if c.topic in handlers]
            total = sum(c.msgcount for c in conns) or 1
            for i, (conn, ns, raw) in enumerate(r.messages(connections=conns)):
                if self.progress is not None and i % 500 == 0:
                    self.progress(i, total)
                try:
                    msg = r.deserialize(raw, conn.msgtype)
                except Exception as exc:
                    raise LogError(f"{self.path}: message {i} on {conn.topic} ({conn.msgtype}) does not "
                                   f"decode: {exc}") from None
                if self.pending and self.pending[0][0] < ns:
                    yield from self._records(self._flush(ns), wanted)
                for fn in handlers[conn.topic]:
                    yield from self._records([(ns, topic, d) for topic, d in fn(msg, ns)], wanted)
            yield from self._records(self._flush(None), wanted)
            if self.progress is not None:
                self.progress(total, total)
        finally:
            r.close()


    @staticmethod
    def _records(emit: list[tuple[int, str, dict[str, Any]]], wanted: set[str] | None) -> Iterator[LogRecord]:
        for ns, topic, d in emit:
            if wanted is None or topic in wanted:
                yield LogRecord(topic, ns, ns, json.dumps(d).encode(), f"groundstation.{_CLASS[topic]}", "json")


_CLASS = {"vehicle/pose": "VehiclePose", "vehicle/attitude": "Attitude", "vehicle/heartbeat": "Heartbeat",
          "vehicle/battery": "Battery", "vehicle/global_position": "GlobalPosition",
          "mocap/uav": "MocapPose", "mocap/tip": "MocapPose", "tip/state": "TipState",
          "vsl/state": "VslState", "teleop/leader": "LeaderSample", "teleop/reference": "FollowerReference",
          "licas/feedback": "LicasFeedback"}
