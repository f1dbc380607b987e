"""A recorded log -> a ROS 1 `.bag` or a ROS 2 bag folder (`metadata.yaml` + MCAP storage, CDR).

`to_bag(path, out, "ros1"|"ros2")` reads the bus topics of a log (any our readers open: our
MCAP, or a ROS bag through `ros/bag_in.py`) and writes the topics of `names.EXPORT_TOPICS` with
standard message types (plus `mavros_msgs/State`, whose definition the bag carries). Every
message's header stamp and bag time is the recorded `log_time`; with `autopilot_time`, the header
stamp of a message made of an autopilot packet with its own stamp (`/mavros/imu/data` from
ATTITUDE, `/mavros/global_position/global` from GLOBAL_POSITION_INT) is that stamp on our clock
(`recording/autopilot_time.py`), the bag time still the recorded one. Values: JSON `null` (a
non-finite float) becomes NaN.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from groundstation.devices.frames import quat_from_euler
from groundstation.recording.reader import LogError, ProgressFn
from groundstation.ros import names as n
from groundstation.ros.types import Format, typestore

Quat = tuple[float, float, float, float]  # w, x, y, z
_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)

# foxglove.Log / MAV_SEVERITY -> the two log types' levels
_MAV_SEVERITY_TO_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # 1 debug .. 5 fatal
_ROS1_LEVEL = {1: 1, 2: 2, 3: 4, 4: 8, 5: 16}  # rosgraph_msgs/Log DEBUG=1 INFO=2 WARN=4 ERROR=8 FATAL=16
_ROS2_LEVEL = {1: 10, 2: 20, 3: 30, 4: 40, 5: 50}  # rcl_interfaces/Log DEBUG=10 .. FATAL=50
_ALARM_LEVEL = {"info": 2, "warning": 3, "critical": 4}
_DIAG_LEVEL = {"info": 0, "warning": 1, "critical": 2}  # diagnostic_msgs OK / WARN / ERROR


def num(v: Any) -> float:
    """A JSON number as a float; anything else (null for NaN/inf) NaN."""
    return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else math.nan


def vec(v: Any, size: int) -> list[float]:
    if not isinstance(v, list) or len(v) != size:
        return [math.nan] * size
    return [num(x) for x in v]


def qmul(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def qconj(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def qrotate(q: Quat, v: list[float]) -> list[float]:
    """`v` rotated by the unit quaternion `q`."""
    r = qmul(qmul(q, (0.0, v[0], v[1], v[2])), qconj(q))
    return [r[1], r[2], r[3]]


class Converter:
    """Bus messages (as recorded, JSON) -> (ROS topic, message) pairs for one format."""

    def __init__(self, fmt: Format) -> None:
        self.fmt = fmt
        self.ts = typestore(fmt)
        self.T = self.ts.types
        self.seq = 0
        self.uav_q: Quat = _IDENTITY
        self.uav_p: list[float] | None = None
        self.tip_q: Quat = _IDENTITY
        self.handlers: dict[str, Callable[[dict[str, Any], int], list[tuple[str, Any]]]] = {
            "vehicle/pose": self._pose, "vehicle/attitude": self._attitude,
            "vehicle/battery": self._battery, "vehicle/global_position": self._global,
            "vehicle/heartbeat": self._heartbeat, "mocap/uav": self._mocap, "mocap/tip": self._mocap,
            "tip/state": self._tip, "vsl/state": self._vsl, "teleop/leader": self._leader,
            "teleop/reference": self._reference, "licas/feedback": self._follower,
            "alarm": self._alarm, "vehicle/statustext": self._statustext, "marker": self._marker,
        }

    def convert(self, topic: str, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        h = self.handlers.get(topic)
        return h(d, ns) if h is not None else []

    def serialize(self, msg: Any) -> bytes:
        if self.fmt == "ros1":
            return bytes(self.ts.serialize_ros1(msg, msg.__msgtype__))
        return bytes(self.ts.serialize_cdr(msg, msg.__msgtype__))

    # ------------------------------------------------------------------ building blocks

    def _time(self, ns: int) -> Any:
        return self.T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _header(self, ns: int, frame: str) -> Any:
        H = self.T["std_msgs/msg/Header"]
        if self.fmt == "ros1":
            self.seq += 1
            return H(seq=self.seq, stamp=self._time(ns), frame_id=frame)
        return H(stamp=self._time(ns), frame_id=frame)

    def _vec3(self, v: list[float]) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=v[0], y=v[1], z=v[2])

    def _quat(self, q: Quat) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])

    def _pose_stamped(self, ns: int, p: list[float], q: Quat, frame: str = n.MAP) -> Any:
        T = self.T
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]), orientation=self._quat(q))
        return T["geometry_msgs/msg/PoseStamped"](header=self._header(ns, frame), pose=pose)

    def _tf(self, ns: int, parent: str, child: str, p: list[float], q: Quat) -> Any:
        T = self.T
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=self._header(ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=self._vec3(p), rotation=self._quat(q)))
        return T["tf2_msgs/msg/TFMessage"](transforms=[tr])

    def _float(self, v: float) -> Any:
        return self.T["std_msgs/msg/Float64"](data=v)

    def _joints(self, ns: int, pos: list[float], vel: list[float] | None = None,
                eff: list[float] | None = None) -> Any:
        f64 = np.float64
        return self.T["sensor_msgs/msg/JointState"](
            header=self._header(ns, ""), name=list(n.JOINTS), position=np.array(pos, dtype=f64),
            velocity=np.array(vel or [], dtype=f64), effort=np.array(eff or [], dtype=f64))

    def _log(self, ns: int, level: int, name: str, text: str) -> Any:
        if self.fmt == "ros1":
            return self.T["rosgraph_msgs/msg/Log"](
                header=self._header(ns, ""), level=_ROS1_LEVEL[level], name=name, msg=text, file="",
                function="", line=0, topics=[])
        return self.T["rcl_interfaces/msg/Log"](stamp=self._time(ns), level=_ROS2_LEVEL[level], name=name,
                                                msg=text, file="", function="", line=0)

    # ------------------------------------------------------------------ one per bus topic

    def _attitude(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        r, p, y = num(d.get("roll")), num(d.get("pitch")), num(d.get("yaw"))
        q = quat_from_euler(r, p, y)
        if all(math.isfinite(x) for x in (r, p, y)):
            self.uav_q = q
        cov = np.zeros(9, dtype=np.float64)
        acc_cov = np.zeros(9, dtype=np.float64)
        acc_cov[0] = -1.0  # REP-145: not measured
        imu = self.T["sensor_msgs/msg/Imu"](
            header=self._header(ns, n.BASE_LINK), orientation=self._quat(q), orientation_covariance=cov,
            angular_velocity=self._vec3([num(d.get("rollspeed")), num(d.get("pitchspeed")),
                                         num(d.get("yawspeed"))]),
            angular_velocity_covariance=cov.copy(), linear_acceleration=self._vec3([0.0, 0.0, 0.0]),
            linear_acceleration_covariance=acc_cov)
        return [("/mavros/imu/data", imu)]

    def _pose(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        p = vec(d.get("position"), 3)
        out = [("/mavros/local_position/pose", self._pose_stamped(ns, p, self.uav_q))]
        if all(math.isfinite(x) for x in p):
            self.uav_p = p
        out.append(("/tf", self._tf(ns, n.MAP, n.BASE_LINK, p, self.uav_q)))
        return out

    def _tip(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        p = vec(d.get("position"), 3)
        a = vec(d.get("alpha"), 2)
        out = [("/vsl/tip/pose", self._pose_stamped(ns, p, self.tip_q)),
               ("/vsl/alpha_x", self._float(a[0])), ("/vsl/alpha_y", self._float(a[1]))]
        if self.uav_p is not None:  # the tip in the UAV's body frame: map -> base_link -> vsl_tip
            inv = qconj(self.uav_q)
            rel = qrotate(inv, [p[i] - self.uav_p[i] for i in range(3)])
            out.append(("/tf", self._tf(ns, n.BASE_LINK, n.VSL_TIP, rel, qmul(inv, self.tip_q))))
        return out

    def _mocap(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        body = "tip" if d.get("body") == "tip" else "uav"
        qv = vec(d.get("q"), 4)
        q: Quat = (qv[0], qv[1], qv[2], qv[3])
        if body == "tip" and all(math.isfinite(x) for x in q):
            self.tip_q = q
        return [(f"/vrpn_client_node/{body}/pose", self._pose_stamped(ns, vec(d.get("p"), 3), q))]

    def _vsl(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        enc = d.get("encoder")
        enc_i = int(enc) if isinstance(enc, int | float) and not isinstance(enc, bool) \
            and math.isfinite(enc) and -2**31 <= enc < 2**31 else 0
        return [("/vsl/sigma", self._float(num(d.get("sigma")))),
                ("/vsl/sigma_target", self._float(num(d.get("sigma_target")))),
                ("/vsl/load_n", self._float(num(d.get("load_n")))),
                ("/vsl/encoder", self.T["std_msgs/msg/Int32"](data=enc_i))]

    def _battery(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        B = self.T["sensor_msgs/msg/BatteryState"]
        cells_v = d.get("cells_v")
        cells: list[Any] = cells_v if isinstance(cells_v, list) else []
        nan = math.nan
        msg = B(header=self._header(ns, n.BASE_LINK), voltage=num(d.get("voltage_v")), temperature=nan,
                current=num(d.get("current_a")), charge=nan, capacity=nan, design_capacity=nan,
                percentage=num(d.get("remaining_pct")) / 100.0,
                power_supply_status=B.POWER_SUPPLY_STATUS_DISCHARGING,
                power_supply_health=B.POWER_SUPPLY_HEALTH_UNKNOWN,
                power_supply_technology=B.POWER_SUPPLY_TECHNOLOGY_LIPO, present=True,
                cell_voltage=np.array([num(c) for c in cells], dtype=np.float32),
                cell_temperature=np.array([], dtype=np.float32), location="", serial_number="")
        return [("/mavros/battery", msg)]

    def _global(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        T = self.T
        S = T["sensor_msgs/msg/NavSatStatus"]
        msg = T["sensor_msgs/msg/NavSatFix"](
            header=self._header(ns, n.BASE_LINK), status=S(status=S.STATUS_FIX, service=S.SERVICE_GPS),
            latitude=num(d.get("lat_deg")), longitude=num(d.get("lon_deg")), altitude=num(d.get("alt_m")),
            position_covariance=np.zeros(9, dtype=np.float64), position_covariance_type=0)
        return [("/mavros/global_position/global", msg)]

    def _heartbeat(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        mode = str(d.get("mode", ""))
        status = d.get("system_status")
        msg = self.T["mavros_msgs/msg/State"](
            header=self._header(ns, ""), connected=True, armed=bool(d.get("armed")),
            guided=mode in ("GUIDED", "AUTO", "GUIDED_NOGPS"), manual_input=True, mode=mode,
            system_status=int(status) if isinstance(status, int) and 0 <= status < 256 else 0)
        return [("/mavros/state", msg)]

    def _leader(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        return [("/licas/leader/joint_states",
                 self._joints(ns, vec(d.get("q_left"), 4) + vec(d.get("q_right"), 4)))]

    def _reference(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        return [("/licas/reference/joint_states",
                 self._joints(ns, vec(d.get("q_left"), 4) + vec(d.get("q_right"), 4)))]

    def _follower(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        def both(key: str) -> list[float]:
            return vec(d.get(f"{key}_left"), 4) + vec(d.get(f"{key}_right"), 4)
        out = [("/licas/joint_states", self._joints(ns, both("q"), both("dq"), both("tau")))]
        arms = self._arm_frames(ns, vec(d.get("q_left"), 4), vec(d.get("q_right"), 4))
        if arms is not None:
            out.append(("/tf", arms))
        return out

    def _arm_frames(self, ns: int, left: list[float], right: list[float]) -> Any:
        """`vsl_tip` -> each arm's shoulder, elbow and wrist (positions from the arms' kinematics,
        `devices/licas/kinematics.py`, the LiCAS base taken as the tip's frame; no rotation)."""
        from groundstation.devices.licas.kinematics import arm_points

        if not all(math.isfinite(x) for x in left + right):
            return None
        T = self.T
        transforms = []
        for side, q, name in ((+1, left, "left"), (-1, right, "right")):
            pts = arm_points(q, side)
            for frame, p in zip(n.ARM_FRAMES, pts[1:], strict=False):
                if frame == "q2":
                    continue
                transforms.append(T["geometry_msgs/msg/TransformStamped"](
                    header=self._header(ns, n.VSL_TIP), child_frame_id=f"licas_{name}_{frame}",
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=self._vec3([float(x) for x in p]), rotation=self._quat(_IDENTITY))))
        return T["tf2_msgs/msg/TFMessage"](transforms=transforms)

    def _alarm(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        T = self.T
        sev = str(d.get("severity", "info"))
        active = bool(d.get("active", True))
        kv = T["diagnostic_msgs/msg/KeyValue"]
        status = T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=_DIAG_LEVEL.get(sev, 0) if active else 0, name=str(d.get("id", "")),
            message=str(d.get("text", "")), hardware_id=str(d.get("source", "")),
            values=[kv(key="active", value=str(active).lower()),
                    kv(key="acked", value=str(bool(d.get("acked"))).lower()), kv(key="severity", value=sev)])
        diag = T["diagnostic_msgs/msg/DiagnosticArray"](header=self._header(ns, ""), status=[status])
        state = "active" if active else "cleared"
        text = f"[{d.get('id', '')} {state}] {d.get('text', '')}"
        log = self._log(ns, _ALARM_LEVEL.get(sev, 2), f"alarm/{d.get('source', '')}", text)
        return [("/diagnostics", diag), ("/rosout", log)]

    def _statustext(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        sev = d.get("severity")
        level = _MAV_SEVERITY_TO_LEVEL.get(sev, 2) if isinstance(sev, int) else 2
        return [("/rosout", self._log(ns, level, "autopilot", str(d.get("text", ""))))]

    def _marker(self, d: dict[str, Any], ns: int) -> list[tuple[str, Any]]:
        return [("/rosout", self._log(ns, 2, "marker", str(d.get("text", ""))))]


def to_bag(path: str | os.PathLike[str], out: str | os.PathLike[str], fmt: Format, *,
           strict: bool = False, salvage: bool = False, progress: ProgressFn | None = None,
           topic_map: str | None = None, autopilot_time: bool = False) -> tuple[dict[str, int], str | None]:
    """Write the log at `path` as a ROS bag.

    Args:
        path: the log (our MCAP, or a ROS bag: `ros.bag_in.open_log`).
        out: a `.bag` file (ros1) or a folder (ros2) that does not exist yet.
        fmt: "ros1" or "ros2".
        strict, salvage: as for every reader (`recording.reader.LogReader`).
        progress: called with (bytes read, size).
        topic_map: for a ROS bag read in, its `--topic-map` file.
        autopilot_time: header stamps from the autopilot's own stamps where there are (our MCAP only).

    Returns:
        (messages per ROS topic, where an interrupted log stops or None).
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    from groundstation.ros.bag_in import open_log

    target = Path(out)
    if target.exists():
        raise LogError(f"{target}: exists already (a bag is never overwritten)")
    at = None
    if autopilot_time:
        from groundstation.recording.autopilot_time import AutopilotTime

        at = AutopilotTime.from_log(path, strict, salvage)
    reader = open_log(path, strict=strict, salvage=salvage, progress=progress, topic_map=topic_map)
    conv = Converter(fmt)
    counts: dict[str, int] = {}
    writer: Any = Writer1(target) if fmt == "ros1" else Writer2(target, version=8,
                                                                storage_plugin=StoragePlugin.MCAP)
    if fmt == "ros1":
        writer.set_compression(Writer1.CompressionFormat.LZ4)
    connections: dict[str, Any] = {}
    with writer:
        for rec in reader.messages(list(conv.handlers)):
            try:
                d = rec.json()
            except ValueError:
                continue
            if not isinstance(d, dict):
                continue
            stamp_ns = rec.log_ns
            if at is not None:
                wall = at.for_record(rec.topic, d)
                stamp_ns = rec.log_ns if wall is None else round(wall * 1e9)
            for topic, msg in conv.convert(rec.topic, d, stamp_ns):
                conn = connections.get(topic)
                if conn is None:
                    conn = connections[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=conv.ts)
                writer.write(conn, rec.log_ns, conv.serialize(msg))
                counts[topic] = counts.get(topic, 0) + 1
    if not counts:
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)
        raise LogError(f"{path}: nothing to export (no {', '.join(sorted(conv.handlers))})")
    return dict(sorted(counts.items())), reader.truncated
