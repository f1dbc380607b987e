"""Names a ROS user expects: REP-105 frame ids, LiCAS joint names, MAVROS-style topics.

`EXPORT_TOPICS` is the one table of what `groundstation export --format ros1|ros2` writes
(docs/recording.md, "ROS bags", shows it); `ros/export.py` and tests/ros/ use it.
"""

from __future__ import annotations

from dataclasses import dataclass

MAP = "map"  # REP-105: the world frame (ENU), was `world`
BASE_LINK = "base_link"  # the UAV's body (FLU), was `uav`
VSL_TIP = "vsl_tip"  # the VSL's tip, was `tip`
RENAMED_FRAMES = {"world": MAP, "uav": BASE_LINK, "tip": VSL_TIP}

# LiCAS arms: four joints each (shoulder yaw, shoulder pitch, shoulder roll, elbow)
JOINTS = tuple(f"{side}_joint{i}" for side in ("left", "right") for i in range(1, 5))
# the points of `view3d.service.arm_points` after the base: frames licas_<side>_<name> ("q2" skipped)
ARM_FRAMES = ("shoulder", "q2", "elbow", "wrist")


@dataclass(frozen=True)
class RosTopic:
    """One exported topic: `bus` (our recorded topic) -> `topic` of ROS type `ros1`/`ros2`."""

    topic: str
    ros1: str
    ros2: str
    bus: str
    content: str


def _same(topic: str, typ: str, bus: str, content: str) -> RosTopic:
    return RosTopic(topic, typ, typ, bus, content)


EXPORT_TOPICS: tuple[RosTopic, ...] = (
    _same("/tf", "tf2_msgs/msg/TFMessage", "vehicle/pose, tip/state, licas/feedback",
          "`map` -> `base_link` (each UAV pose, orientation from the last attitude); "
          "`base_link` -> `vsl_tip` (each tip state after the first UAV pose); "
          "`vsl_tip` -> `licas_{left,right}_{shoulder,elbow,wrist}` (each `licas/feedback`, "
          "positions from the arms' kinematics, the LiCAS base as the tip's frame)"),
    _same("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped", "vehicle/pose",
          "the UAV in `map` (ENU), orientation from the last `vehicle/attitude`"),
    _same("/mavros/imu/data", "sensor_msgs/msg/Imu", "vehicle/attitude",
          "orientation (FLU in ENU) and body rates; no acceleration (covariance[0] = -1)"),
    _same("/mavros/battery", "sensor_msgs/msg/BatteryState", "vehicle/battery",
          "voltage, current (A, as the autopilot gives it), percentage 0..1, cell voltages"),
    _same("/mavros/global_position/global", "sensor_msgs/msg/NavSatFix", "vehicle/global_position",
          "latitude, longitude (deg), altitude (m above mean sea level, as MAVLink gives it)"),
    _same("/mavros/state", "mavros_msgs/msg/State", "vehicle/heartbeat",
          "connected, armed, guided, mode, system_status (the type's definition is in the bag)"),
    _same("/vrpn_client_node/uav/pose", "geometry_msgs/msg/PoseStamped", "mocap/uav",
          "the motion-capture body `uav` in `map`"),
    _same("/vrpn_client_node/tip/pose", "geometry_msgs/msg/PoseStamped", "mocap/tip",
          "the motion-capture body `tip` in `map`"),
    _same("/vsl/tip/pose", "geometry_msgs/msg/PoseStamped", "tip/state",
          "the tip in `map`, orientation from the last `mocap/tip`"),
    _same("/vsl/alpha_x", "std_msgs/msg/Float64", "tip/state", "alpha[0] (rad)"),
    _same("/vsl/alpha_y", "std_msgs/msg/Float64", "tip/state", "alpha[1] (rad)"),
    _same("/vsl/sigma", "std_msgs/msg/Float64", "vsl/state", "measured stiffness 0..1"),
    _same("/vsl/sigma_target", "std_msgs/msg/Float64", "vsl/state", "target stiffness 0..1"),
    _same("/vsl/load_n", "std_msgs/msg/Float64", "vsl/state", "load cell (N)"),
    _same("/vsl/encoder", "std_msgs/msg/Int32", "vsl/state", "encoder position (counts)"),
    _same("/licas/leader/joint_states", "sensor_msgs/msg/JointState", "teleop/leader",
          "the AC1 leader's joints (position, rad)"),
    _same("/licas/reference/joint_states", "sensor_msgs/msg/JointState", "teleop/reference",
          "the reference the relay sent the arms (position, rad)"),
    _same("/licas/joint_states", "sensor_msgs/msg/JointState", "licas/feedback",
          "the follower's joints: position (rad), velocity (rad/s), effort (the reported torque)"),
    _same("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "alarm",
          "one status per alarm change: level OK (cleared or info) / WARN / ERROR, name the alarm id, "
          "hardware_id its source, values `active`, `acked`, `severity`"),
    RosTopic("/rosout", "rosgraph_msgs/msg/Log", "rcl_interfaces/msg/Log",
             "vehicle/statustext, alarm, marker",
             "the log as `/log` holds it: STATUSTEXT (name `autopilot`), alarms (`alarm/<source>`), "
             "markers (`marker`)"),
)


def export_topic(topic: str) -> RosTopic:
    for t in EXPORT_TOPICS:
        if t.topic == topic:
            return t
    raise KeyError(topic)
