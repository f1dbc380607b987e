"""Field faults against real processes and sockets (issue 14, docs/reliability.md).

Each test breaks one thing the way the field does (kill -9, a pulled cable, a full disk, a
clock step) and asserts what the product promises: detection, the operator's view, recovery by
itself, and nothing accepted then silently lost. Detection and recovery times are printed
(`-s`) for the account in docs/reliability.md; no test asserts a timing.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from groundstation.report.report import LogReader
from groundstation.sim.vsl_hardware import VslHardware
from tests.brokers import BrokerHandle
from tests.e2e.harness import (
    Follower,
    GsProcess,
    Leader,
    MqttWatch,
    Ports,
    Process,
    check_reference,
    enable_and_track,
    sim_args,
    wait_until,
)

pytestmark = pytest.mark.slow


def report(what: str, **times: float) -> None:
    """One line per measurement, for docs/reliability.md (`pytest -s` shows them)."""
    print(f"\nRELIABILITY {what}: " + ", ".join(f"{k} {v:.2f} s" for k, v in times.items()), flush=True)


def kill9_broker(b: BrokerHandle) -> None:
    proc = getattr(b, "proc", None)
    assert proc is not None
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    b.proc = None  # type: ignore[attr-defined]


# ------------------------------------------------------------------ 1. the broker


@pytest.mark.mosquitto
def test_mosquitto_killed_and_restarted_everyone_reconnects(mosquitto_broker: BrokerHandle,
                                                            tmp_path: Path) -> None:
    b = mosquitto_broker
    p = Ports()
    v = "brk"
    gs = GsProcess(p, tmp_path, mqtt=b.url, vehicle=v).start()
    sim = Process(sim_args(p, b.url, v, ["--leader", "none"]), tmp_path / "sim.log").start()
    bridge = None
    if importlib.util.find_spec("motioncapture") is not None:
        bridge = Process([sys.executable, "-m", "groundstation", "mocap-bridge", "--system", "mock",
                          "--body", "uav=drone", "--option", "rigid_bodies=drone(0,0,1,1,0,0,0)",
                          "--option", "frequency=50", "--mqtt", b.url, "--vehicle", "brg"],
                         tmp_path / "bridge.log").start()
    watch = MqttWatch("127.0.0.1", b.port, ["vsl/brk/state", "mocap/brg/uav/pose"])
    try:
        def all_up() -> bool:
            s = gs.state()
            lk = s["links"]
            return bool(lk["mqtt"]["up"] and lk["vsl"]["up"] and lk["mocap"]["up"])

        wait_until(all_up, 90, "MQTT, VSL and mocap links up")
        wait_until(lambda: gs.get("/api/sim")[1]["online"], 30, "scenario control online")
        if bridge is not None:
            wait_until(lambda: watch.since(0, "mocap/brg/uav/pose"), 30, "the bridge's poses")

        code, body = gs.post("/api/vsl/stiffness", {"sigma": 0.5})
        assert code == 202, body
        cmd_id = body["id"]
        kill9_broker(b)
        t_kill = time.monotonic()
        wait_until(lambda: not gs.state()["links"]["mqtt"]["up"], 30, "the MQTT link shown down")
        t_detect = time.monotonic() - t_kill
        s = gs.state()
        assert not s["links"]["vsl"]["up"]
        # while the broker is gone a command is refused at once, never accepted then lost
        for body in ({"mode": "rigid"}, {"sigma": 0.1}):
            code, res = gs.post("/api/vsl/stiffness", body)
            assert code == 503, res
            assert res["outcome"] == "unavailable" and "MQTT" in res["detail"]
        code, res = gs.post("/api/sim/payload", {"kg": 1.0})
        assert code == 503, res

        b.start()  # same port
        t_restart = time.monotonic()
        wait_until(all_up, 60, "every MQTT link up again")
        t_gs = time.monotonic() - t_restart
        wait_until(lambda: watch.since(t_restart, "vsl/brk/state"), 30, "the VSL node publishing again")
        t_node = time.monotonic() - t_restart
        wait_until(lambda: gs.get("/api/sim")[1]["online"], 30, "scenario control online again")
        t_sim = time.monotonic() - t_restart
        times = {"detect": t_detect, "gs_back": t_gs, "node_back": t_node, "simcontrol_back": t_sim}
        if bridge is not None:
            wait_until(lambda: watch.since(t_restart, "mocap/brg/uav/pose"), 30, "the bridge's poses again")
            times["bridge_back"] = time.monotonic() - t_restart
            assert bridge.alive()

        # the command accepted just before the kill: done, or a visible failure under its id
        def outcome() -> str | None:
            vsl = gs.get("/api/vsl")[1]
            st = vsl["state"] or {}
            if st.get("last_cmd_id") == cmd_id and abs(st.get("sigma", -1) - 0.5) < 0.05:
                return "done"
            alarms = gs.state()["alarms"]
            if any(a["id"] == "vsl.timeout" and a["active"] for a in alarms):
                return "failed: vsl.timeout"
            return None

        print("\nRELIABILITY broker: command before the kill ->", wait_until(outcome, 60, "an outcome"))
        code, body = gs.post("/api/vsl/stiffness", {"mode": "flexible"})
        assert code == 202, body
        report("broker mosquitto kill -9", **times)
        assert gs.alive() and sim.alive()
    finally:
        watch.close()
        for proc in (bridge, sim, gs):
            if proc is not None:
                proc.stop()


# ------------------------------------------------------------------ 3. the aircraft process


def test_aircraft_process_restarted_link_lost_then_found_and_pending_command_ends(tmp_path: Path) -> None:
    p = Ports()
    v = "mav"
    gs = GsProcess(p, tmp_path, vehicle=v).start()
    mqtt = f"mqtt://127.0.0.1:{p.mqtt}"
    sim = Process(sim_args(p, mqtt, v, ["--leader", "none"]), tmp_path / "sim.log").start()
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle")
        sim.kill9()
        t_kill = time.monotonic()
        # a command sent the moment the aircraft is gone: it ends, as a lost link, never hangs
        code, res = gs.post("/api/vehicle/mode", {"mode": "GUIDED"}, timeout=60)
        t_cmd = time.monotonic() - t_kill
        assert code == 503 and res["outcome"] == "unavailable" and "lost" in res["detail"], (code, res)
        wait_until(lambda: not gs.state()["vehicle"]["connected"], 30, "the link shown lost")
        t_lost = time.monotonic() - t_kill
        s = gs.state()
        assert s["links"]["mavlink"]["up"] is False
        # and a command after the loss is refused at once
        code, res = gs.post("/api/vehicle/arm", {"force": False})
        assert code == 503, res

        sim = Process(sim_args(p, mqtt, v, ["--leader", "none"]), tmp_path / "sim2.log").start()
        t_start = time.monotonic()
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle found again")
        t_found = time.monotonic() - t_start
        wait_until(lambda: gs.state()["links"]["mavlink"]["rate_hz"] > 10, 30, "the streams requested again")
        code, res = gs.post("/api/vehicle/mode", {"mode": "GUIDED"}, timeout=30)
        assert code == 200, res
        report("aircraft process kill -9", lost_shown=t_lost, pending_command_ended=t_cmd,
               found_after_restart=t_found)
    finally:
        sim.stop()
        gs.stop()


def test_serial_autopilot_unplugged_and_replugged(tmp_path: Path) -> None:
    """A pty standing in for the autopilot's USB serial: it vanishes and comes back at the same
    path (a udev by-id symlink); the link is shown lost and found again by itself."""
    import pty

    from pymavlink import mavutil

    # a path under /dev/ as the config expects of a serial device (/dev/shm is writable)
    link = Path("/dev/shm") / f"gs-test-{os.getpid()}-ttyACM-autopilot"

    def plug() -> tuple[int, int]:
        master, slave = pty.openpty()
        if link.exists() or link.is_symlink():
            link.unlink()
        link.symlink_to(os.ttyname(slave))
        return master, slave

    master, slave = plug()
    p = Ports()
    gs = GsProcess(p, tmp_path, vehicle="ser", mavlink=f"{link},115200").start()

    def heartbeats(fd: int, stop_after_s: float) -> None:
        mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        end = time.monotonic() + stop_after_s
        while time.monotonic() < end:
            msg = mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       0, 0, mavutil.mavlink.MAV_STATE_STANDBY)
            try:
                os.write(fd, msg.pack(mav))
            except OSError:
                return
            time.sleep(0.1)

    import threading
    try:
        th = threading.Thread(target=heartbeats, args=(master, 10.0), daemon=True)
        th.start()
        wait_until(lambda: gs.state()["vehicle"]["connected"], 30, "the vehicle on serial")
        os.close(master)
        os.close(slave)
        link.unlink()
        t0 = time.monotonic()
        wait_until(lambda: not gs.state()["vehicle"]["connected"], 30, "lost")
        t_lost = time.monotonic() - t0
        master, slave = plug()
        t1 = time.monotonic()
        th = threading.Thread(target=heartbeats, args=(master, 30.0), daemon=True)
        th.start()
        wait_until(lambda: gs.state()["vehicle"]["connected"], 30, "found again on the same path")
        report("serial autopilot unplug", lost_shown=t_lost, found_after_replug=time.monotonic() - t1)
        assert gs.alive()
    finally:
        gs.stop()
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if link.is_symlink():
            link.unlink()


# ------------------------------------------------------------------ 4. the ground station itself


def test_gs_killed_while_tracking_comes_back_disabled_and_its_recording_is_readable(tmp_path: Path) -> None:
    p = Ports()
    fol = Follower(p)
    lead = Leader(p, rate_hz=200)
    rec = tmp_path / "flight.mcap"
    gs = GsProcess(p, tmp_path, vehicle="kil", extra=["--record", str(rec)]).start()
    gs2: GsProcess | None = None
    try:
        wait_until(lambda: (s := gs.state())["links"]["licas"]["up"] and s["links"]["leader"]["up"], 30,
                   "leader and feedback links")
        enable_and_track(gs)
        n = len(fol.refs)
        wait_until(lambda: len(fol.refs) > n + 200, 30, "references reaching the arms")
        wait_until(lambda: gs.state()["record"]["bytes"] > 0, 30, "the recording flushed once")
        gs.kill9()
        t_kill = time.monotonic()
        t_kill_wall = time.time()

        gs2 = GsProcess(p, tmp_path, vehicle="kil", extra=["--record", str(tmp_path / "after.mcap")],
                        log="gs2.log").start()
        t_up = time.monotonic()
        s = gs2.state()
        assert s["teleop"]["state"] == "disabled"
        # the leader and the follower never stopped: the new station hears both ...
        wait_until(lambda: (s := gs2.state())["teleop_stats"]["leader_valid"] > 400
                   and s["links"]["licas"]["up"], 30, "the leader and the follower heard again")
        # ... and sends the arms nothing until the operator enables
        assert fol.refs_since(t_up) == [], "references reached the arms before enable"
        assert gs2.state()["teleop"]["state"] == "disabled"
        assert [c for t, c in fol.opcodes if t > t_up and c == 0], "no keep-alive from the new station"
        t_enable = time.monotonic()
        enable_and_track(gs2)
        wait_until(lambda: len(fol.refs_since(t_enable)) > 50, 30, "references after enable")
        assert all(check_reference(d) is None for d in fol.refs_since(t_enable))
        report("ground station kill -9", back_up=t_up - t_kill)

        # the killed station's recording, up to (nearly) the kill, is readable
        reader = LogReader(rec)
        refs = [json.loads(r.data)["t"] for r in reader.messages() if r.topic == "teleop/reference"]
        assert reader.truncated is not None and not reader.complete
        assert len(refs) > 100
        lost = t_kill_wall - refs[-1]
        report("ground station kill -9 recording", lost_before_kill=lost)
        assert lost < 5.0
        out = subprocess.run([sys.executable, "-m", "groundstation", "export", str(rec), "--list"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "teleop/reference" in out.stdout, out.stdout + out.stderr
        fixed = tmp_path / "fixed.mcap"
        out = subprocess.run([sys.executable, "-m", "groundstation", "export", str(rec), "--repair",
                              str(fixed)], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        with open(fixed, "rb") as fh:  # a file the mcap tools open
            n_fixed = sum(1 for _, c, _m in make_reader(fh).iter_messages() if c.topic == "/teleop/reference")
        assert n_fixed == len(refs)
    finally:
        lead.close()
        fol.close()
        if gs.alive():
            gs.stop()
        if gs2 is not None:
            gs2.stop()


# ------------------------------------------------------------------ 2. the VSL serial line


class CountingHardware(VslHardware):
    """The simulated Arduino, counting every target line it is sent."""

    def __init__(self) -> None:
        super().__init__()
        self.tgt_lines = 0

    def _handle_line(self, raw: bytes) -> None:
        if raw.lstrip(b"$").startswith(b"VSL,TGT"):
            self.tgt_lines += 1
        super()._handle_line(raw)


@pytest.mark.parametrize("kind", ["socket", "pty"])
def test_vsl_serial_unplugged_and_replugged(kind: str, tmp_path: Path) -> None:
    hw = CountingHardware()
    hw.start_clock()
    link = Path("/dev/shm") / f"gs-test-{os.getpid()}-ttyACM-vsl"

    def plug() -> str:
        if kind == "socket":
            return f"socket://127.0.0.1:{hw.serve_tcp(port=port)}"
        path = hw.serve_pty()
        if link.is_symlink():
            link.unlink()
        link.symlink_to(path)
        return str(link)

    port = 0
    url = plug()
    if kind == "socket":
        port = int(url.rsplit(":", 1)[1])
    p = Ports()
    v = "ser"
    gs = GsProcess(p, tmp_path, vehicle=v).start()
    node = Process([sys.executable, "-m", "groundstation", "vsl-node", "--serial", url,
                    "--mqtt", f"mqtt://127.0.0.1:{p.mqtt}", "--vehicle", v], tmp_path / "node.log").start()
    watch = MqttWatch("127.0.0.1", p.mqtt, [f"vsl/{v}/state"])
    try:
        wait_until(lambda: gs.state()["links"]["vsl"]["up"], 60, "the VSL link up")
        code, res = gs.post("/api/vsl/stiffness", {"sigma": 0.3})
        assert code == 202, res
        wait_until(lambda: (st := gs.get("/api/vsl")[1]["state"]) and st["last_cmd_id"] == res["id"]
                   and st["motor_target"] == hw.target, 30, "the target applied")
        target, tgts = hw.target, hw.tgt_lines
        assert tgts == 1

        hw.stop_serving()  # the cable is pulled: the port (and for a pty its path) is gone
        if kind == "pty":
            link.unlink()
        t_pull = time.monotonic()
        wait_until(lambda: any(json.loads(m).get("serial") is False for m in watch.since(t_pull, f"vsl/{v}/state")),
                   30, "the node reporting serial: false")
        t_node = time.monotonic() - t_pull
        wait_until(lambda: not gs.state()["links"]["vsl"]["up"], 30, "the GS showing the VSL offline")
        t_gs = time.monotonic() - t_pull
        code, res2 = gs.post("/api/vsl/stiffness", {"mode": "rigid"})
        assert code == 503 and res2["outcome"] == "unavailable", res2

        plug()  # the same socket port / the same device path, a new pty behind it
        t_plug = time.monotonic()
        wait_until(lambda: gs.state()["links"]["vsl"]["up"], 60, "the VSL back by itself")
        t_back = time.monotonic() - t_plug
        st = wait_until(lambda: (m := watch.since(t_plug, f"vsl/{v}/state")) and json.loads(m[-1])["serial"]
                        and json.loads(m[-1]), 30, "serial: true")
        # the Arduino's target was read back; no stale command (the refused "rigid") re-sent
        assert hw.target == target and hw.tgt_lines == tgts
        assert abs(st["sigma_target"] - 0.3) < 1e-3 and st["motor_target"] == target
        report(f"VSL serial unplug ({kind})", node_reports=t_node, gs_offline=t_gs, back_after_replug=t_back)
        code, res3 = gs.post("/api/vsl/stiffness", {"sigma": 0.4})
        assert code == 202, res3
        wait_until(lambda: hw.tgt_lines == tgts + 1, 30, "a new command applied")
    finally:
        watch.close()
        node.stop()
        gs.stop()
        hw.close()
        if link.is_symlink():
            link.unlink()


# ------------------------------------------------------------------ 6. the recorder's disk fills up


def _cannot_mount_tmpfs() -> str | None:
    """Why a small tmpfs cannot be mounted here (None if it can): decided once, at collection,
    so the test is skipped up front with the reason, never part-way through a run."""
    if os.geteuid() != 0:
        return "mounting a small tmpfs needs root"
    probe = Path(tempfile.mkdtemp(prefix="gs-tmpfs-probe-"))
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(probe)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            return f"cannot mount a small tmpfs here: {r.stderr.strip() or r.returncode}"
        subprocess.run(["umount", str(probe)], capture_output=True)
        return None
    except OSError as exc:
        return f"cannot mount a small tmpfs here: {exc}"
    finally:
        shutil.rmtree(probe, ignore_errors=True)


NO_TMPFS = _cannot_mount_tmpfs()


@pytest.fixture
def small_disk(tmp_path: Path):
    """A 1 MiB tmpfs (needs root and mount rights: the test is skipped at collection otherwise)."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1M", "tmpfs", str(mnt)], capture_output=True, text=True)
    assert r.returncode == 0, f"the probe could mount a tmpfs, this mount failed: {r.stderr.strip()}"
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.skipif(NO_TMPFS is not None, reason=NO_TMPFS or "")
def test_recorder_disk_full_alarm_stops_cleanly_file_readable_relay_goes_on(small_disk: Path,
                                                                              tmp_path: Path) -> None:
    # most of the disk is already taken, so the recording fills the rest in seconds
    (small_disk / "ballast").write_bytes(b"\0" * (1024 * 1024 - 160 * 1024))
    p = Ports()
    fol = Follower(p)
    lead = Leader(p, rate_hz=500)
    rec = small_disk / "flight.mcap"
    # the API records only inside the recordings folder: tmp_path is it ("a new recording on another disk")
    gs = GsProcess(p, tmp_path, vehicle="dsk", extra=["--record", str(rec)],
                   config=f'[record]\ndirectory = "{tmp_path}"\n').start()
    try:
        wait_until(lambda: gs.state()["links"]["licas"]["up"], 30, "feedback")
        enable_and_track(gs)
        t0 = time.monotonic()
        err = wait_until(lambda: (r := gs.get("/api/record")[1])["error"] and r, 120, "the recorder's error")
        t_full = time.monotonic() - t0
        # the writer closes what it can, then the recording is over
        err = wait_until(lambda: (r := gs.get("/api/record")[1])["recording"] is False and r, 30,
                         "the recording stopped")
        assert "space" in err["error"].lower() or "ENOSPC" in err["error"] or "28" in err["error"], err
        alarm = wait_until(lambda: [a for a in gs.state()["alarms"] if a["id"] == "record.error" and a["active"]],
                           30, "the record.error alarm")
        t_alarm = time.monotonic() - t0
        # the relay goes on
        t_err = time.monotonic()
        wait_until(lambda: len(fol.refs_since(t_err)) > 200, 30, "references after the disk filled")
        s = gs.state()
        assert s["teleop"]["state"] == "tracking" and gs.alive()
        # the file so far is readable (cut inside a record by ENOSPC: salvage reads up to the cut)
        reader = LogReader(rec, salvage=True)
        n = sum(1 for r in reader.messages() if r.topic == "teleop/reference")
        assert n > 100 and reader.truncated is not None
        report("recorder disk full", full_after=t_full, alarm_after=t_alarm)
        print(f"RELIABILITY recorder disk full: alarm text {alarm[0]['text']!r}; {n} references readable; "
              f"{reader.truncated}")
        # a new recording on a disk with space works again
        code, res = gs.post("/api/record/start", {"path": str(tmp_path / "again.mcap")})
        assert code == 200, res
    finally:
        lead.close()
        fol.close()
        gs.stop()
