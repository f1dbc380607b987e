"""`groundstation export --format ros1|ros2` on a real `groundstation demo --record` flight, read
back by two independent readers: rosbags (both formats) and mcap-ros2-support's own CDR decoder
(the ROS 2 bag's MCAP storage, decoded from the schemas in the file). Per topic: the message
count equals what the MCAP holds, the values equal the recorded JSON within float precision,
and the time span equals the recorded one."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from groundstation import cli
from groundstation.recording.reader import LogReader
from groundstation.report.report import write_report
from groundstation.ros import names
from tests import ROOT
from tests.support.ports import free_tcp_port, free_udp_port

pytestmark = pytest.mark.timeout(300)

# bus topic -> (ROS topic, field of the recorded JSON, accessor on the ROS message)
SCALARS: list[tuple[str, str, Any, Any]] = [
    ("vsl/state", "/vsl/sigma", lambda d: d["sigma"], lambda m: m.data),
    ("vsl/state", "/vsl/sigma_target", lambda d: d["sigma_target"], lambda m: m.data),
    ("vsl/state", "/vsl/load_n", lambda d: d["load_n"], lambda m: m.data),
    ("tip/state", "/vsl/alpha_x", lambda d: d["alpha"][0], lambda m: m.data),
    ("tip/state", "/vsl/alpha_y", lambda d: d["alpha"][1], lambda m: m.data),
    ("vehicle/pose", "/mavros/local_position/pose", lambda d: d["position"][2], lambda m: m.pose.position.z),
    ("tip/state", "/vsl/tip/pose", lambda d: d["position"][0], lambda m: m.pose.position.x),
    ("vehicle/attitude", "/mavros/imu/data", lambda d: d["rollspeed"], lambda m: m.angular_velocity.x),
    ("vehicle/battery", "/mavros/battery", lambda d: d["voltage_v"], lambda m: m.voltage),
    ("vehicle/global_position", "/mavros/global_position/global", lambda d: d["lat_deg"], lambda m: m.latitude),
    ("licas/feedback", "/licas/joint_states", lambda d: d["q_right"][3], lambda m: m.position[7]),
    ("teleop/reference", "/licas/reference/joint_states", lambda d: d["q_left"][1], lambda m: m.position[1]),
]


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12 s `groundstation demo --record` (teleop on: the arms are in it)."""
    cwd = tmp_path_factory.mktemp("rosx")
    path = cwd / "demo.mcap"
    cmd = [sys.executable, "-m", "groundstation", "demo", "--vehicle", "rosx",
           "--mavlink", f"udpin:127.0.0.1:{free_udp_port()}", "--leader", f"127.0.0.1:{free_udp_port()}",
           "--licas", f"127.0.0.1:{free_udp_port()}", "--licas-feedback", f"127.0.0.1:{free_udp_port()}",
           "--licas-keepalive", f"127.0.0.1:{free_udp_port()}",
           "--mqtt", f"embedded://127.0.0.1:{free_tcp_port()}",
           "--http", f"127.0.0.1:{free_tcp_port()}", "--viser", f"127.0.0.1:{free_tcp_port()}",
           "--duration", "12", "--record", str(path)]
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0 and path.is_file(), res.stdout[-2000:] + res.stderr[-3000:]
    return path


def _recorded(path: Path) -> dict[str, list[tuple[int, dict[str, Any]]]]:
    out: dict[str, list[tuple[int, dict[str, Any]]]] = defaultdict(list)
    for rec in LogReader(path).messages():
        out[rec.topic].append((rec.log_ns, rec.json()))
    return out


def _expected_counts(rec: dict[str, list[tuple[int, dict[str, Any]]]]) -> dict[str, int]:
    """What each ROS topic must hold, counted from the MCAP (names.EXPORT_TOPICS)."""
    n = {t: len(v) for t, v in rec.items()}
    exp: dict[str, int] = {}
    for t in names.EXPORT_TOPICS:
        if t.topic == "/tf":
            first_pose = rec["vehicle/pose"][0][0] if rec.get("vehicle/pose") else None
            tips = sum(1 for ns, _ in rec.get("tip/state", []) if first_pose is not None and ns >= first_pose)
            exp["/tf"] = n.get("vehicle/pose", 0) + tips + n.get("licas/feedback", 0)
        elif t.topic == "/rosout":
            exp["/rosout"] = sum(n.get(b, 0) for b in ("vehicle/statustext", "alarm", "marker"))
        elif t.topic.startswith("/vrpn_client_node/"):
            body = t.topic.split("/")[2]
            exp[t.topic] = n.get(f"mocap/{body}", 0)
        else:
            exp[t.topic] = n.get(t.bus, 0)
    return {k: v for k, v in exp.items() if v}


def _close(a: Any, b: float) -> bool:
    if a is None:
        return math.isnan(b)
    return math.isclose(float(a), b, rel_tol=1e-6, abs_tol=1e-7)  # float32 cells aside: float64


def _rosbags_read(path: Path) -> dict[str, list[tuple[int, Any]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with AnyReader([path]) as r:  # the types from the bag's own definitions
        for conn, ns, raw in r.messages():
            out[conn.topic].append((ns, r.deserialize(raw, conn.msgtype)))
    return out


def _check(rec: dict[str, list[tuple[int, dict[str, Any]]]], got: dict[str, list[tuple[int, Any]]],
           stamp: Any) -> None:
    counts = {t: len(v) for t, v in got.items()}
    assert counts == _expected_counts(rec)
    for bus, topic, want, have in SCALARS:
        src, dst = rec[bus], got[topic]
        assert len(src) == len(dst) > 0, topic
        bad = [(ns, want(d), have(m)) for (ns, d), (bns, m) in zip(src, dst, strict=True)
               if not _close(want(d), float(have(m))) or ns != bns or stamp(m) not in (ns, None)]
        assert not bad, (topic, bad[:3])
        # the time span: first and last stamp equal the recorded first and last log_time
        assert (dst[0][0], dst[-1][0]) == (src[0][0], src[-1][0])
    # the frames: map -> base_link and base_link -> vsl_tip, nothing else
    pairs = {(t.header.frame_id, t.child_frame_id) for _, m in got["/tf"] for t in m.transforms}
    arms = {(names.VSL_TIP, f"licas_{s}_{f}") for s in ("left", "right") for f in ("shoulder", "elbow", "wrist")}
    assert pairs == {(names.MAP, names.BASE_LINK), (names.BASE_LINK, names.VSL_TIP)} | arms
    state = [m for _, m in got["/mavros/state"]]
    assert [s.mode for s in state] == [d["mode"] for _, d in rec["vehicle/heartbeat"]]
    assert [s.armed for s in state] == [d["armed"] for _, d in rec["vehicle/heartbeat"]]
    joints = got["/licas/joint_states"][0][1]
    assert list(joints.name) == list(names.JOINTS)


def _header_ns(m: Any) -> int | None:
    """The header stamp, ns; None for a message without a header (std_msgs/Float64)."""
    if not hasattr(m, "header"):
        return None
    st = m.header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


@pytest.mark.slow
def test_ros1_bag_reads_back_equal_to_the_mcap(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "flight.bag"
    assert cli.main(["export", str(flight), "--format", "ros1", "-o", str(out)]) == 0
    assert "messages on" in capsys.readouterr().err
    _check(_recorded(flight), _rosbags_read(out), _header_ns)
    # a second export never overwrites the first
    assert cli.main(["export", str(flight), "--format", "ros1", "-o", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err


@pytest.mark.slow
def test_ros2_bag_reads_back_equal_by_rosbags_and_by_mcap_ros2(flight: Path, tmp_path: Path) -> None:
    out = tmp_path / "flight_ros2"
    assert cli.main(["export", str(flight), "--format", "ros2", "-o", str(out)]) == 0
    assert (out / "metadata.yaml").is_file()
    rec = _recorded(flight)
    _check(rec, _rosbags_read(out), _header_ns)

    # the second reader: mcap-ros2-support decodes the CDR from the schemas stored in the file
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    storage = sorted(out.glob("*.mcap"))
    assert len(storage) == 1
    got: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with open(storage[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema is not None and schema.encoding == "ros2msg"
            got[channel.topic].append((message.log_time, decoded))
    _check(rec, got, _header_ns)
    log = [m for _, m in got["/rosout"]]
    assert {m.name for m in log} >= {"alarm/" + d["source"] for _, d in rec["alarm"]}


def test_export_needs_an_output_and_a_known_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "none.mcap"
    assert cli.main(["export", str(missing), "--format", "ros2"]) == 2
    assert "-o" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["export", str(missing), "--format", "ros3", "-o", str(tmp_path / "x")])


def test_the_topic_table_in_the_docs_is_the_exported_one() -> None:
    text = (ROOT / "docs" / "recording.md").read_text().split("## ROS bags", 1)[1]
    for t in names.EXPORT_TOPICS:
        row = next((line for line in text.splitlines() if line.startswith(f"| `{t.topic}` |")), None)
        assert row is not None, t.topic
        assert t.ros1.replace("/msg/", "/") in row and t.ros2.replace("/msg/", "/") in row, row


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["ros1", "ros2"])
def test_the_report_on_the_exported_bag_is_the_report_on_the_mcap(flight: Path, tmp_path: Path, fmt: str) -> None:
    """Out and back in: the bag read by our adapter gives the MCAP's report (times on the
    recorded clock; the same segments, transitions and numbers)."""
    out = tmp_path / ("f.bag" if fmt == "ros1" else "f")
    assert cli.main(["export", str(flight), "--format", fmt, "-o", str(out)]) == 0
    a = write_report(flight, tmp_path / "a", figures_too=False)
    b = write_report(out, tmp_path / "b", figures_too=False)
    assert len(a["segments"]) == len(b["segments"]) > 0
    assert len(a["transitions"]) == len(b["transitions"])
    for x, y in zip(a["transitions"], b["transitions"], strict=True):
        assert a["t0"] + x["t_start"] == pytest.approx(b["t0"] + y["t_start"], abs=0.05)
        assert (x["from"], x["to"]) == (y["from"], y["to"])
    for x, y in zip(a["segments"], b["segments"], strict=True):
        assert x["mode"] == y["mode"]
        for k in ("attitude_rms_rad", "position_dev_rms_m", "alpha_rms_rad"):
            if x[k] is not None:
                assert y[k] == pytest.approx(x[k], rel=0.05, abs=1e-4), k


@pytest.mark.slow
def test_autopilot_time_on_the_demo_flight(flight: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--autopilot-time` on a real recording: the simulated autopilot answers TIMESYNC on the
    clock its time_boot_ms counts on (as ArduPilot does); each ATTITUDE's own stamp on our clock
    lands just before we received it, and is the time_boot_ms that mavutil reads in the tlog
    beside the recording, on the boot epoch the tlog's own TIMESYNC answers give."""
    import csv

    from groundstation.devices.mavlink.link import _mavutil

    tlog = flight.with_suffix(".tlog")
    assert cli.main(["export", str(flight), "--clock"]) == 0
    out = capsys.readouterr().out
    boot, rtt_ms = (float(out.split(k + " ", 1)[1].split()[0]) for k in ("boot_unix_s", "rtt_ms"))
    assert cli.main(["export", str(tlog), "--clock"]) == 0  # the offset from the tlog alone
    from_tlog = float(capsys.readouterr().out.split("boot_unix_s ", 1)[1].split()[0])
    assert abs(from_tlog - boot) < rtt_ms / 2000 + 1e-5, (from_tlog, boot)
    csv_path = tmp_path / "att.csv"
    assert cli.main(["export", str(flight), "--topic", "vehicle/attitude", "--autopilot-time",
                     "-o", str(csv_path)]) == 0
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(r["t_autopilot_wall"] for r in rows)
    lag = [float(r["log_time"]) - float(r["t_autopilot_wall"]) for r in rows]
    # never before it was sampled, within half the round trip and the simulator's 10 ms tick
    # (its stamps are the tick's time; ArduCopter SITL's are held tighter in
    # test_timesync_sitl.py), and within a loaded machine's scheduling after
    assert min(lag) > -(rtt_ms / 2000 + 0.012) and max(lag) < 0.5, (min(lag), max(lag))
    conn = _mavutil().mavlink_connection(str(tlog))
    boot_ms = []
    while (msg := conn.recv_match(type="ATTITUDE")) is not None:
        boot_ms.append(msg.time_boot_ms)
    conn.close()
    assert len(boot_ms) == len(rows)
    # the estimates differ by well under a millisecond over the flight on loopback
    assert all(abs(float(r["t_autopilot_wall"]) - boot - ms / 1000) < 0.001 for r, ms in zip(rows, boot_ms, strict=True))
