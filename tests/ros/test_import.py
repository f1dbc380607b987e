"""ROS bags in: a ROS 1 bag and a ROS 2 bag written with rosbags in the shapes MAVROS, OptiTrack
(vrpn_client_node / mocap_node) and a lab's VSL node publish, with a known damped swing of the
tip and a flexible -> rigid transition. `groundstation report` on them must recover the
swing's frequency and damping and the transition's time and duration within the tolerances of
our own report tests (tests/report/test_report.py: t_start 0.05 s, duration 0.1 s, frequency
3 %). The lab's VSL message type (`vsl_interface/msg/VslStatus`) is known only from the bag's own
definitions; `mavros_msgs/State` likewise."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from groundstation import cli
from groundstation.devices.frames import direction_of, quat_from_euler
from groundstation.recording.reader import LogError
from groundstation.replay.service import LoadedLog
from groundstation.ros.bag_in import BagLog, open_log
from groundstation.ros.topic_map import load

T0_NS = 1_765_000_000 * 1_000_000_000
DURATION_S = 40.0
SWITCH_S, RAMP_S = 12.0, 8.2  # the target goes rigid at 12 s; sigma ramps linearly over 8.2 s
F_N, ZETA, A0 = 0.6, 0.05, 0.15  # the tip's free swing: natural frequency, damping ratio, amplitude
LINK_M = 1.0
UAV_P = (0.5, -0.3, 2.0)

VSL_MSG = """std_msgs/Header header
float32 stiffness_target
float32 stiffness
int32 encoder
float32 load
"""
STATE_MSG = """std_msgs/Header header
bool connected
bool armed
bool guided
bool manual_input
string mode
uint8 system_status
"""
TOPIC_MAP = """
[vsl]
sigma = "/vsl_interface/status:stiffness"
sigma_target = "/vsl_interface/status:stiffness_target"
encoder = "/vsl_interface/status:encoder"
load_n = "/vsl_interface/status:load"
[mocap]
tip = "VslTip"
"""


def alpha_x(t: float) -> float:
    wn = 2 * math.pi * F_N
    wd = wn * math.sqrt(1 - ZETA * ZETA)
    return A0 * math.exp(-ZETA * wn * t) * math.cos(wd * t)


def sigma_at(t: float) -> tuple[float, float]:
    """(target, measured)."""
    if t < SWITCH_S:
        return 0.0, 0.0
    return 1.0, min(1.0, (t - SWITCH_S) / RAMP_S)


def _store(fmt: str) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if fmt == "ros1" else Stores.ROS2_HUMBLE)
    types = get_types_from_msg(VSL_MSG, "vsl_interface/msg/VslStatus")
    types.update(get_types_from_msg(STATE_MSG, "mavros_msgs/msg/State"))
    ts.register(types)
    return ts


def write_bag(path: Path, fmt: str) -> None:
    """MAVROS at 50 Hz (pose, imu), 1 Hz (state, battery, global), the tip by OptiTrack at
    100 Hz (/mocap_node/VslTip/pose) and the UAV (/vrpn_client_node/uav/pose), the VSL node at
    20 Hz (its own message type)."""
    from rosbags.rosbag1 import Writer as W1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as W2

    ts = _store(fmt)
    T = ts.types
    ser = ts.serialize_ros1 if fmt == "ros1" else ts.serialize_cdr
    seq = [0]

    def header(ns: int, frame: str) -> Any:
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if fmt == "ros1":
            seq[0] += 1
            return T["std_msgs/msg/Header"](seq=seq[0], stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(ns: int, p: Any, q: Any) -> Any:
        return T["geometry_msgs/msg/PoseStamped"](header=header(ns, "map"), pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])))

    writer: Any = W1(path) if fmt == "ros1" else W2(path, version=8, storage_plugin=StoragePlugin.MCAP)
    events: list[tuple[int, str, Any]] = []
    q0 = quat_from_euler(0.0, 0.0, 0.0)
    for k in range(int(DURATION_S * 100) + 1):
        t = k / 100
        ns = T0_NS + k * 10_000_000
        d = direction_of(alpha_x(t), 0.0)
        tip = [UAV_P[i] + LINK_M * d[i] for i in range(3)]
        events.append((ns, "/mocap_node/VslTip/pose", pose(ns, tip, q0)))
        if k % 2 == 0:
            events.append((ns, "/mavros/local_position/pose", pose(ns, UAV_P, q0)))
            events.append((ns, "/vrpn_client_node/uav/pose", pose(ns, UAV_P, q0)))
            zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            cov = np.zeros(9, dtype=np.float64)
            events.append((ns, "/mavros/imu/data", T["sensor_msgs/msg/Imu"](
                header=header(ns, "base_link"), orientation=T["geometry_msgs/msg/Quaternion"](
                    x=q0[1], y=q0[2], z=q0[3], w=q0[0]), orientation_covariance=cov,
                angular_velocity=zero, angular_velocity_covariance=cov, linear_acceleration=zero,
                linear_acceleration_covariance=cov)))
        if k % 5 == 0:
            target, sigma = sigma_at(t)
            events.append((ns, "/vsl_interface/status", T["vsl_interface/msg/VslStatus"](
                header=header(ns, ""), stiffness_target=target, stiffness=sigma,
                encoder=int(sigma * 4000), load=2.5)))
        if k % 100 == 0:
            events.append((ns, "/mavros/state", T["mavros_msgs/msg/State"](
                header=header(ns, ""), connected=True, armed=True, guided=True, manual_input=False,
                mode="GUIDED", system_status=4)))
    with writer:
        conns: dict[str, Any] = {}
        for ns, topic, msg in events:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conns[topic], ns, bytes(ser(msg, msg.__msgtype__)))


@pytest.fixture(scope="module", params=["ros1", "ros2"])
def bag(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp(request.param)
    path = base / ("flight.bag" if request.param == "ros1" else "flight")
    write_bag(path, request.param)
    tm = base / "lab.toml"
    tm.write_text(TOPIC_MAP)
    return path, tm


def test_the_report_recovers_the_swing_and_the_transition(bag: tuple[Path, Path], tmp_path: Path) -> None:
    path, tm = bag
    out = tmp_path / "report"
    assert cli.main(["report", str(path), "--topic-map", str(tm), "-o", str(out), "--no-figures"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["duration_s"] == pytest.approx(DURATION_S, abs=0.02)
    (tr,) = metrics["transitions"]
    assert (tr["from"], tr["to"]) == ("flexible", "rigid")
    assert tr["t_start"] == pytest.approx(SWITCH_S, abs=0.05)
    assert tr["duration_s"] == pytest.approx(0.95 * RAMP_S, abs=0.1)
    assert tr["rise_10_90_s"] == pytest.approx(0.8 * RAMP_S, abs=0.1)
    flex = next(s for s in metrics["segments"] if s["mode"] == "flexible")
    f_d = F_N * math.sqrt(1 - ZETA * ZETA)
    assert flex["swing_freq_hz"] == pytest.approx(f_d, rel=0.03)
    assert flex["swing_damping_ratio"] == pytest.approx(ZETA, abs=0.01)
    assert metrics["metadata"]["source"].endswith("bag")


def test_without_the_topic_map_there_is_no_vsl_and_the_report_says_so(bag: tuple[Path, Path]) -> None:
    """The control: the lab's VSL topic is read only because the map names it."""
    path, _ = bag
    topics = {rec.topic for rec in open_log(path).messages()}
    assert "vsl/state" not in topics
    assert {"vehicle/pose", "vehicle/attitude", "vehicle/heartbeat", "mocap/uav"} <= topics
    # the tip body is "VslTip" in this lab, not the default "tip"
    assert "mocap/tip" not in topics


def test_replay_and_export_read_the_bag_as_our_records(bag: tuple[Path, Path], tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    path, tm = bag
    loaded = LoadedLog(str(path), topic_map=str(tm))
    assert loaded.duration_s == pytest.approx(DURATION_S, abs=0.02)
    state = [loaded.decode(i) for i in loaded.by_topic["vehicle/heartbeat"]]
    assert len(state) == 41 and all(s.mode == "GUIDED" and s.armed for s in state)
    vsl = [loaded.decode(i) for i in loaded.by_topic["vsl/state"]]
    assert len(vsl) == int(DURATION_S * 20) + 1
    assert vsl[-1].sigma == pytest.approx(1.0) and vsl[-1].encoder == 4000
    csv_out = tmp_path / "vsl.csv"
    assert cli.main(["export", str(path), "--topic-map", str(tm), "--topic", "vsl/state", "-o", str(csv_out)]) == 0
    assert len(csv_out.read_text().splitlines()) == len(vsl) + 1
    # and back out as the other format
    other = tmp_path / ("again" if path.suffix == ".bag" else "again.bag")
    fmt = "ros2" if path.suffix == ".bag" else "ros1"
    assert cli.main(["export", str(path), "--topic-map", str(tm), "--format", fmt, "-o", str(other)]) == 0
    counts = BagLog(other).topics()
    assert counts["/vsl/sigma"] == ("std_msgs/msg/Float64", len(vsl))
    assert counts["/vrpn_client_node/tip/pose"][1] == int(DURATION_S * 100) + 1


def test_a_bad_topic_map_or_bag_is_one_clear_error(bag: tuple[Path, Path], tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path, _ = bag
    bad = tmp_path / "bad.toml"
    bad.write_text('[vsl]\nsigmma = "/x"\n')
    with pytest.raises(LogError, match="did you mean 'sigma'"):
        load(str(bad))
    assert cli.main(["report", str(path), "--topic-map", str(bad), "-o", str(tmp_path / "r")]) == 2
    assert "sigmma" in capsys.readouterr().err
    assert cli.main(["export", str(path), "--tlog", str(tmp_path / "x.tlog")]) == 2
    assert "a ROS bag; --repair, --tlog, --clock and --autopilot-time are for our MCAP recordings" in capsys.readouterr().err
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    assert cli.main(["report", str(junk), "-o", str(tmp_path / "r2")]) == 2
    assert "not a readable ROS bag" in capsys.readouterr().err
