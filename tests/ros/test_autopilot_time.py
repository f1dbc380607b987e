"""`groundstation export --autopilot-time`: the autopilot's own stamps (`time_boot_ms`) put on our
clock by the recorded TIMESYNC estimate, in the CSV (`t_autopilot_wall`), the tlog export's
stamps and the ROS bag's header stamps; and the offset read from a `.tlog` alone with pymavlink's
mavutil (`export FLIGHT.tlog --clock`). Here on a recording written as the recorder writes one,
with MAVLink packets encoded by pymavlink and a known boot epoch that drifts by 2 ms over the
flight (the nearest estimate is used); on a real `groundstation demo` flight in test_export.py,
and against ArduCopter SITL in test_timesync_sitl.py."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation import cli
from groundstation.core import messages as m
from groundstation.recording.autopilot_time import clock_from_tlog
from groundstation.recording.recorder import LogWriter
from groundstation.recording.tlog import TlogWriter
from tests.ros.test_frames import _flight

T = 1_800_000_000.0
BOOT = T - 100.0  # the autopilot booted 100 s before the flight: our Unix time at its boot
DRIFT = 0.002  # the boot epoch as measured at the end of the flight (s later)
LAG = 0.004  # each packet arrives 4 ms after the autopilot stamped it


def _mav() -> Any:
    return mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _boot_at(t: float) -> float:
    """The boot epoch as the estimate nearest to `t` gives it (at T + LAG, then at T + 1.03 + LAG)."""
    return BOOT + (DRIFT if t > T + 0.515 + LAG else 0.0)


def _recording(path: Path, tlog: Path | None = None) -> list[tuple[float, int]]:
    """20 ATTITUDE at 10 Hz, each as the vehicle service records it (mavlink/raw, then
    vehicle/attitude with the same receive time `t`), HEARTBEATs (no stamp), SYS_STATUS ->
    vehicle/battery (no stamp), and the boot-clock estimates at 1 Hz; returns (t, time_boot_ms)."""
    mav = _mav()
    out: list[tuple[float, int]] = []
    tl = TlogWriter(tlog) if tlog else None
    with LogWriter(path) as w:
        for i in range(20):
            t = T + i * 0.1 + LAG
            ns = int(t * 1e9)
            boot_ms = round((T + i * 0.1 - _boot_at(t)) * 1000)
            att = mav.attitude_encode(boot_ms, 0.01 * i, -0.02, 0.3, 0.0, 0.0, 0.0).pack(mav)
            w.write("mavlink/raw", m.MavlinkRaw(t, "ATTITUDE", att), ns)
            w.write("vehicle/attitude", m.Attitude(t, 0.01 * i, -0.02, 0.3, 0.0, 0.0, 0.0), ns + 1)
            hb = mav.heartbeat_encode(2, 3, 0, 0, 4).pack(mav)
            w.write("mavlink/raw", m.MavlinkRaw(t + 0.01, "HEARTBEAT", hb), ns + 10_000_000)
            w.write("vehicle/battery", m.Battery(t + 0.02, 22.2, 3.0, 80.0), ns + 20_000_000)
            if tl is not None:
                tl.write(ns // 1000, att)
                tl.write((ns + 10_000_000) // 1000, hb)
            if i % 10 == 0:  # an estimate at 1 Hz, and a TIMESYNC answer in the tlog for it
                rtt = 0.0006
                te = t + 0.03 * (i // 10)
                w.write("vehicle/clock", m.AutopilotClock(te, _boot_at(te), rtt * 1e3, i // 10 + 1), ns + 2)
                if tl is not None:
                    ts1 = round((t - rtt) * 1e9)
                    arrival = ts1 / 1e9 + rtt
                    tc1 = round(((ts1 / 1e9 + arrival) / 2 - _boot_at(te)) * 1e9)
                    tl.write(round(arrival * 1e6), mav.timesync_encode(tc1, ts1).pack(mav))
            out.append((t, boot_ms))
    if tl is not None:
        tl.close()
    return out


def _csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_csv_gets_the_autopilot_stamp_on_our_clock(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "f.mcap"
    truth = _recording(path)
    out = tmp_path / "a.csv"
    assert cli.main(["export", str(path), "--topic", "vehicle/attitude", "--topic", "vehicle/battery",
                     "--autopilot-time", "-o", str(out)]) == 0
    rows = _csv(out)
    assert list(rows[0])[:3] == ["log_time", "t_autopilot_wall", "topic"]
    att = [r for r in rows if r["topic"] == "/vehicle/attitude"]  # the name in the file
    assert len(att) == len(truth) == 20
    for r, (t, boot_ms) in zip(att, truth, strict=True):
        # the estimate nearest in time: the first one for the first second, then the drifted one
        assert float(r["t_autopilot_wall"]) == pytest.approx(_boot_at(t) + boot_ms / 1000, abs=2e-6)
        assert float(r["log_time"]) - float(r["t_autopilot_wall"]) == pytest.approx(LAG, abs=1e-3)
    assert {r["t_autopilot_wall"] for r in rows if r["topic"] == "/vehicle/battery"} == {""}  # no stamp
    # without the option: no such column (the CSV as before)
    plain = tmp_path / "p.csv"
    assert cli.main(["export", str(path), "--topic", "vehicle/attitude", "-o", str(plain)]) == 0
    assert "t_autopilot_wall" not in _csv(plain)[0]


def test_the_tlog_export_stamps_packets_with_the_autopilots_time(tmp_path: Path) -> None:
    from groundstation.devices.mavlink.link import _mavutil

    path = tmp_path / "f.mcap"
    truth = _recording(path)
    plain, moved = tmp_path / "plain.tlog", tmp_path / "moved.tlog"
    assert cli.main(["export", str(path), "--tlog", str(plain)]) == 0
    assert cli.main(["export", str(path), "--tlog", str(moved), "--autopilot-time"]) == 0

    def read(p: Path) -> list[tuple[str, float, Any]]:
        conn = _mavutil().mavlink_connection(str(p))
        got = []
        while (msg := conn.recv_match()) is not None:
            got.append((msg.get_type(), msg._timestamp, msg))
        conn.close()
        return got

    a, b = read(plain), read(moved)
    assert [x[0] for x in a] == [x[0] for x in b] == ["ATTITUDE", "HEARTBEAT"] * 20  # same packets, same order
    att_plain = [ts for k, ts, _ in a if k == "ATTITUDE"]
    att_moved = [(ts, msg.time_boot_ms) for k, ts, msg in b if k == "ATTITUDE"]
    for (t, boot_ms), ts_plain, (ts, tbm) in zip(truth, att_plain, att_moved, strict=True):
        assert ts_plain == pytest.approx(t, abs=1e-6)  # the receive time
        assert tbm == boot_ms and ts == pytest.approx(_boot_at(t) + boot_ms / 1000, abs=2e-6)
    # a packet without a stamp of its own keeps its receive time
    assert [ts for k, ts, _ in a if k == "HEARTBEAT"] == [ts for k, ts, _ in b if k == "HEARTBEAT"]


def test_ros_header_stamps_on_the_autopilots_time(tmp_path: Path) -> None:
    from rosbags.highlevel import AnyReader

    path = tmp_path / "f.mcap"
    truth = _recording(path)
    out = tmp_path / "f.bag"
    assert cli.main(["export", str(path), "--format", "ros1", "--autopilot-time", "-o", str(out)]) == 0
    with AnyReader([out]) as r:
        got: dict[str, list[tuple[int, Any]]] = {}
        for c, ns, raw in r.messages():
            got.setdefault(c.topic, []).append((ns, r.deserialize(raw, c.msgtype)))
    imu = got["/mavros/imu/data"]
    assert len(imu) == 20
    for (bag_ns, msg), (t, boot_ms) in zip(imu, truth, strict=True):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec / 1e9
        assert stamp == pytest.approx(_boot_at(t) + boot_ms / 1000, abs=2e-6)
        assert bag_ns == int(t * 1e9) + 1  # the bag time is still the recorded one
    for bag_ns, msg in got["/mavros/battery"]:  # no stamp of its own: the recorded time
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == bag_ns


def test_the_offset_from_the_tlog_alone(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The tlog beside a recording holds the autopilot's TIMESYNC answers (received packets):
    mavutil reads them, and the boot epoch follows from the shortest round trip."""
    tlog = tmp_path / "f.tlog"
    _recording(tmp_path / "f.mcap", tlog)
    c = clock_from_tlog(tlog)
    assert c is not None and c.samples == 2
    assert c.boot_unix_s == pytest.approx(BOOT, abs=2e-6) and c.rtt_ms == pytest.approx(0.6, abs=0.01)
    assert cli.main(["export", str(tlog), "--clock"]) == 0
    assert float(capsys.readouterr().out.split("boot_unix_s ", 1)[1].split()[0]) == pytest.approx(BOOT, abs=2e-6)


def test_without_an_autopilot_clock_or_on_a_ros_bag_it_says_so(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "noclock.mcap"
    with LogWriter(path) as w:
        _flight(w)
    assert cli.main(["export", str(path), "--topic", "vehicle/attitude", "--autopilot-time",
                     "-o", str(tmp_path / "x.csv")]) == 2
    assert "no autopilot clock" in capsys.readouterr().err and not (tmp_path / "x.csv").exists()
    bag = tmp_path / "b.bag"
    assert cli.main(["export", str(path), "--format", "ros1", "-o", str(bag)]) == 0
    assert cli.main(["export", str(bag), "--topic", "vehicle/attitude", "--autopilot-time", "-o", "-"]) == 2
    assert "our MCAP recordings" in capsys.readouterr().err
    assert cli.main(["export", str(bag), "--format", "ros2", "--autopilot-time", "-o", str(tmp_path / "d")]) == 2
    assert "our MCAP recordings" in capsys.readouterr().err
    # a tlog without TIMESYNC answers
    tl = tmp_path / "none.tlog"
    with TlogWriter(tl) as f:
        f.write(int(T * 1e6), _mav().heartbeat_encode(2, 3, 0, 0, 4).pack(_mav()))
    assert cli.main(["export", str(tl), "--clock"]) == 2
    assert "no TIMESYNC answer" in capsys.readouterr().err
