"""The report on simulated flights with known events, export, and clear errors on bad files."""

from __future__ import annotations

import json
import math
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation import cli
from groundstation.core import messages as m
from groundstation.recording.export import to_csv, to_tlog
from groundstation.recording.reader import LogError, LogReader
from groundstation.recording.recorder import LogWriter
from groundstation.report.report import write_report
from groundstation.sim.dynamics import FullModel
from tests import ROOT

T0 = 1_765_000_000.0
SWITCHES = ((12.0, 1.0), (32.0, 0.0))  # (time, new sigma target)
IMPACTS = ((4.0, 0), (9.0, 1), (22.0, 0), (27.0, 1), (43.0, 0), (48.0, 1))  # (time, axis)
RAMP_S = 8.2  # a linear sigma ramp over 8.2 s reaches 95 % after 7.79 s, the paper's ~7.8 s


def synthesize(path: Path, duration_s: float = 60.0) -> None:
    """The paper's coupled model (MODELING) on both axes, stepped directly, written through
    the recorder's LogWriter: flexible, then rigid from 12 s, flexible again from 32 s, tip
    impulses at IMPACTS; mocap-like noise on every measurement."""
    rnd = random.Random(1)
    J, Kc, Dc = 0.08, 8.0, 1.12  # attitude loop as a spring-damper (wn 10 rad/s, zeta 0.7)
    mp, ln, cp, g = 2.0, 1.0, 0.05, 9.81
    kmax, cmax = 200.0, 5.0
    dt = 0.004
    th, thd, al, ald = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]
    sigma = target = s0 = 0.0
    tc = 0.0
    sw, imp = list(SWITCHES), list(IMPACTS)
    with LogWriter(path, metadata={"vehicle": "uav1", "synthetic": "paper model"}, foxglove=False) as w:
        for k in range(int(duration_s / dt) + 1):
            t = k * dt
            if sw and t >= sw[0][0]:
                s0, target, tc = sigma, sw[0][1], t
                sw.pop(0)
            if target != s0:
                sigma = s0 + (target - s0) * min(1.0, (t - tc) / RAMP_S)
            if imp and t >= imp[0][0]:
                ald[imp[0][1]] += 1.5 / (mp * ln * ln)  # a 1.5 N s impulse at the tip
                imp.pop(0)
            ks, cs = sigma * kmax, sigma * cmax
            for a in range(2):
                thdd = (-(Dc + cs) * thd[a] - (Kc + ks) * th[a] + ks * al[a] + cs * ald[a]) / J
                aldd = (-(cp + cs) * ald[a] - (mp * g * ln + ks) * al[a] + ks * th[a] + cs * thd[a]) / (mp * ln * ln)
                thd[a] += thdd * dt
                th[a] += thd[a] * dt
                ald[a] += aldd * dt
                al[a] += ald[a] * dt
            tt = T0 + t
            ns = int(round(tt * 1e9))
            if k % 5 == 0:  # 50 Hz attitude and pose
                w.write("vehicle/attitude", m.Attitude(tt, th[0] + rnd.gauss(0, 5e-4), th[1] + rnd.gauss(0, 5e-4),
                                                       0.0, thd[0], thd[1], 0.0), ns)
                p = (0.05 * th[1] + rnd.gauss(0, 1e-3), -0.05 * th[0] + rnd.gauss(0, 1e-3), 1.5)
                w.write("vehicle/pose", m.VehiclePose(tt, p, "mocap"), ns)
            if k % 5 == 0:  # 50 Hz tip
                a0, a1 = al[0] + rnd.gauss(0, 2e-4), al[1] + rnd.gauss(0, 2e-4)
                tip = (-ln * math.sin(a1), ln * math.sin(a0), 1.5 - ln * math.cos(a0) * math.cos(a1))
                w.write("tip/state", m.TipState(tt, tip, (a0, a1), "mocap"), ns)
            if k % 10 == 0:  # 25 Hz VSL state
                load = 21.0 + 15.0 * sigma + rnd.gauss(0, 0.2)
                w.write("vsl/state", m.VslState(tt, target, sigma, int(sigma * 4000), int(target * 4000), load,
                                                abs(sigma - target) > 1e-3, None, None), ns)
            if k == int(5.0 / dt):
                w.write("marker", m.Marker(tt, "pick-up"), ns)


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("flight") / "flight.mcap"
    synthesize(path)
    return path


@pytest.fixture(scope="module")
def report(flight, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    return out, write_report(flight, out)


def test_finds_each_transition_with_the_papers_timing(report):
    out, metrics = report
    trans = metrics["transitions"]
    assert [(t["from"], t["to"]) for t in trans] == [("flexible", "rigid"), ("rigid", "flexible")]
    for tr, (t_switch, _) in zip(trans, SWITCHES, strict=True):
        assert tr["t_start"] == pytest.approx(t_switch, abs=0.05)
        assert tr["duration_s"] == pytest.approx(0.95 * RAMP_S, abs=0.1)  # ~7.8 s
        assert tr["rise_10_90_s"] == pytest.approx(0.8 * RAMP_S, abs=0.1)
    assert metrics["transition_mean_s"] == pytest.approx(7.8, abs=0.1)
    assert [s["mode"] for s in metrics["segments"]] == ["flexible", "rigid", "flexible"]


def test_finds_each_impact_and_the_papers_rigid_over_flexible_direction(report):
    out, metrics = report
    found = [d["t"] for d in metrics["disturbances"]]
    assert len(found) == len(IMPACTS)
    for t, (t_true, _) in zip(found, IMPACTS, strict=True):
        assert t == pytest.approx(t_true, abs=0.05)
    modes = [d["mode"] for d in metrics["disturbances"]]
    assert modes == ["flexible", "flexible", "rigid", "rigid", "flexible", "flexible"]
    r = metrics["ratios"]
    # the paper: disturbances at the tip reach the UAV's attitude when rigid, not when flexible
    assert r["attitude_response_rigid_over_flexible"] > 5
    assert r["attitude_rms_rigid_over_flexible"] > 5
    # ...and the flexible tip swings more
    assert r["alpha_rms_rigid_over_flexible"] < 1
    flex = metrics["modes"]["flexible"]
    # a 1 m pendulum: f = sqrt(g/l)/2pi = 0.498 Hz, lightly damped
    assert flex["swing_freq_hz"] == pytest.approx(math.sqrt(9.81) / (2 * math.pi), rel=0.03)
    assert 0 <= flex["swing_damping_ratio"] < 0.05
    assert metrics["markers"] == [{"t": pytest.approx(5.0, abs=0.01), "text": "pick-up"}]


def test_writes_figures_html_json_and_csv(report):
    out, metrics = report
    for name in ("positions.png", "attitude.png", "sigma.png", "load.png", "alpha.png", "disturbances.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    page = (out / "report.html").read_text()
    assert "sigma.png" in page and "attitude_response_rigid_over_flexible" in page
    assert json.loads((out / "metrics.json").read_text())["ratios"] == metrics["ratios"]
    rows = (out / "transitions.csv").read_text().splitlines()
    assert rows[0].startswith("from,to,") and len(rows) == 3


def test_export_flattens_fields_to_csv_and_mavlink_to_tlog(tmp_path):
    log = tmp_path / "x.mcap"
    with LogWriter(log) as w:
        w.write("tip/state", m.TipState(1.0, (1.0, 2.0, 3.0), (0.1, 0.2)), 1_000_000_000)
        w.write("link/mavlink", m.LinkHealth(1.5, "mavlink", True, None, 10.0), 1_500_000_000)
        w.write("mavlink/raw", m.MavlinkRaw(2.0, "HEARTBEAT", b"\xfd\x09\x00"), 2_000_000_000)
    out = tmp_path / "x.csv"
    n, warning = to_csv(log, ["tip/state", "link/*"], str(out))
    lines = out.read_text().splitlines()
    assert n == 2 and warning is None
    assert lines[0] == ("log_time,topic,t,position[0],position[1],position[2],alpha[0],alpha[1],source,"
                        "name,up,age_s,rate_hz,rx,rejected,detail,connecting")
    assert lines[1] == "1.000000,/tip/state,1.0,1.0,2.0,3.0,0.1,0.2,mocap,,,,,,,,"  # the name in the file
    tlog = tmp_path / "x.tlog"
    assert to_tlog(log, str(tlog)) == 1
    # tlog: big-endian u64 microseconds, then the packet as received
    assert tlog.read_bytes() == bytes.fromhex("00000000001e8480") + b"\xfd\x09\x00"


def _record_offsets(data: bytes, opcode: int) -> list[int]:
    """Offsets of the records with `opcode`, walking the file as the MCAP spec lays it out:
    8 magic bytes, then records of u8 opcode, u64 little-endian length, body."""
    out, off = [], 8
    while off + 9 <= len(data):
        op, length = data[off], struct.unpack("<Q", data[off + 1:off + 9])[0]
        if op == opcode:
            out.append(off)
        off += 9 + length
    return out


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    """The real command line in a real process (the exit code and stderr the user sees)."""
    return subprocess.run([sys.executable, "-m", "groundstation", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=60)


def _main(capsys, *args: str) -> tuple[int, str]:
    """The same entry point in this process (faster): exit code and stderr."""
    code = cli.main(list(args))
    return code, capsys.readouterr().err


def test_truncated_and_corrupt_logs_give_one_clear_line(flight, tmp_path, capsys):
    data = flight.read_bytes()
    chunks = _record_offsets(data, opcode=0x06)
    # a recording killed between two flushes ends after a complete record, with no footer: the
    # report runs on what is there and says so in one line (--strict: an error)
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(data[: chunks[len(chunks) // 2]])
    r = LogReader(killed)
    n = sum(1 for _ in r.messages())
    assert n > 1000 and r.truncated and "interrupted" in r.truncated
    code, err = _main(capsys, "report", str(killed), "-o", str(tmp_path / "r1"), "--no-figures")
    assert code == 0 and err.startswith("groundstation report: warning:") and len(err.splitlines()) == 1
    assert (tmp_path / "r1" / "metrics.json").exists()
    code, err = _main(capsys, "report", str(killed), "-o", str(tmp_path / "r2"), "--strict")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "at byte" in err
    # a file cut inside a record (a partial copy): an error naming where, unless --salvage
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: chunks[len(chunks) // 2] + 100])
    code, err = _main(capsys, "report", str(cut), "-o", str(tmp_path / "r5"), "--no-figures")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert f"at byte {chunks[len(chunks) // 2]} of" in err and "truncated CHUNK record" in err
    code, err = _main(capsys, "report", str(cut), "-o", str(tmp_path / "r5"), "--no-figures", "--salvage")
    assert code == 0 and "warning" in err
    # a flipped byte inside the third chunk's compressed data: the CRC check catches it
    bad = bytearray(data)
    off = _record_offsets(data, opcode=0x06)[2]
    length = struct.unpack("<Q", data[off + 1:off + 9])[0]
    bad[off + 9 + length // 2] ^= 0xFF
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(bytes(bad))
    with pytest.raises(LogError, match=r"corrupt .* at byte \d+|at byte \d+ .*corrupt"):
        list(LogReader(corrupt).messages())
    p = _cli("report", str(corrupt), "-o", str(tmp_path / "r3"))
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "corrupt CHUNK record" in p.stderr
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    for cmd in (("export", str(corrupt), "--topic", "vsl/state", "-o", str(tmp_path / "x.csv")),
                ("report", str(tmp_path / "missing.mcap"), "-o", str(tmp_path / "r4")),
                ("replay", str(not_mcap))):
        code, err = _main(capsys, *cmd)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "not an MCAP file" in err


def test_full_simulator_flight(tmp_path):
    model = FullModel(payload_kg=2.0, start="air")
    path = tmp_path / "full.mcap"
    dt = 0.01
    sigma = target = s0 = 0.0
    tc = 0.0
    impacts = [(5.0, (2.0, 0.0)), (25.0, (2.0, 0.0)), (50.0, (2.0, 0.0))]
    with LogWriter(path, foxglove=False) as w:
        for k in range(int(60.0 / dt)):
            t = k * dt
            if k == int(15.0 / dt) or k == int(35.0 / dt):
                s0, target, tc = sigma, 1.0 - target, t
            if target != s0:
                sigma = s0 + (target - s0) * min(1.0, (t - tc) / RAMP_S)
            model.sigma = sigma
            if impacts and t >= impacts[0][0]:
                model.apply_tip_impulse(impacts.pop(0)[1])
            model.step(dt)
            tt = T0 + t
            ns = int(round(tt * 1e9))
            if k % 2 == 0:
                r, p, y = (float(v) for v in model.attitude)
                px, py, pz = (float(v) for v in model.position)
                tx, ty, tz = (float(v) for v in model.tip_position())
                ax, ay = (float(v) for v in model.alpha)
                w.write("vehicle/attitude", m.Attitude(tt, r, p, y, 0.0, 0.0, 0.0), ns)
                w.write("vehicle/pose", m.VehiclePose(tt, (px, py, pz), "mocap"), ns)
                w.write("tip/state", m.TipState(tt, (tx, ty, tz), (ax, ay), "model"), ns)
            if k % 4 == 0:
                w.write("vsl/state", m.VslState(tt, target, sigma, 0, 0, float(model.link_tension_n()),
                                                abs(sigma - target) > 1e-3, None, None), ns)
    metrics = write_report(path, tmp_path / "out", figures_too=False)
    assert [round(t["t_start"]) for t in metrics["transitions"]] == [15, 35]
    assert all(t["duration_s"] == pytest.approx(7.8, abs=0.2) for t in metrics["transitions"])
    assert [d["mode"] for d in metrics["disturbances"]][:3] == ["flexible", "rigid", "flexible"]
    assert metrics["ratios"]["attitude_response_rigid_over_flexible"] > 1


def test_odd_messages_neither_crash_the_report_nor_the_recorder(tmp_path):
    log = tmp_path / "odd.mcap"
    with LogWriter(log) as w:
        for i in range(50):
            ns = 1_000_000_000 * (i + 1)
            w.write("vsl/state", {"t": "soon", "sigma": None}, ns)  # not a message class: schema-less JSON
            w.write("tip/state", [1, 2, 3], ns)
            w.write("vehicle/pose", m.VehiclePose(float(i), (1.0, 2.0), "mocap"), ns)  # type: ignore[arg-type]
            w.write("vehicle/attitude", m.Attitude(float(i), math.nan, 0.0, 0.0, 0.0, 0.0, 0.0), ns)
        w.write("vehicle/attitude", m.Attitude(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 10**12)
        w.write("x", m.Marker(1.0, object()), 10**12)  # type: ignore[arg-type]  # not JSON: skipped
        assert w.skipped == 1
    metrics = write_report(log, tmp_path / "out", figures_too=False)
    assert metrics["transitions"] == [] and metrics["disturbances"] == []
