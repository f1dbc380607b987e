"""Start-up mistakes and missing devices are one clear line, never a traceback: a serial device
that is not there yet (`--mavlink serial:///dev/...`) is said once, shown as a lost link and
picked up when it is plugged in; `--mqtt embedded://HOST:0` picks a free port and prints it (the
station's own MQTT clients use it); port 0 for a broker to connect to is refused at the CLI."""

from __future__ import annotations

import os
import pty
import re
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from groundstation.cli import main
from tests.support.procs import DemoProcess, GsProcess, Ports
from tests.support.waiting import wait_until

PRINTED_MQTT = re.compile(r"^  MQTT       mqtt://127\.0\.0\.1:(\d+)  \(the embedded broker\)$", re.M)


def test_port_0_for_a_broker_to_connect_to_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "--mqtt", "mqtt://127.0.0.1:0"]) == 2
    err = capsys.readouterr().err
    assert "port 0 is not a broker's port" in err and "embedded://127.0.0.1:0" in err, err
    assert "Traceback" not in err
    # a cluster with one node on port 0: the same
    assert main(["run", "--mqtt", "mqtt://127.0.0.1:1883,mqtt://127.0.0.1:0"]) == 2
    assert "port 0" in capsys.readouterr().err


@pytest.mark.slow
def test_embedded_broker_on_port_0_picks_a_port_prints_it_and_every_client_uses_it(tmp_path: Path) -> None:
    gs = GsProcess(Ports(), tmp_path, mqtt="embedded://127.0.0.1:0", vehicle="mq0").start()
    try:
        wait_until(lambda: gs.state()["links"]["mqtt"]["up"], 60, "the MQTT link up")
        # the scenario-control client (its own MQTT session) reaches the same broker
        wait_until(lambda: gs.state()["sim"]["broker_connected"], 60, "sim control on the broker")
        wait_until(lambda: PRINTED_MQTT.search(gs.output()) is not None, 30, "the MQTT line printed")
        m = PRINTED_MQTT.search(gs.output())
        assert m is not None and int(m.group(1)) > 0
        out = gs.output()
        assert "Invalid port" not in out and "Traceback" not in out, out[-3000:]
    finally:
        gs.stop()


@pytest.mark.slow
def test_demo_with_its_broker_on_port_0_flies_the_simulator_through_it(tmp_path: Path) -> None:
    """`demo --mqtt embedded://127.0.0.1:0`: the simulated aircraft's VSL node is given the port
    the broker picked (the VSL link comes up over it), as is sim control."""
    demo = DemoProcess(Ports(), tmp_path, extra=["--mqtt", "embedded://127.0.0.1:0", "--start", "ground",
                                                 "--leader-sim", "off"]).start()
    try:
        wait_until(lambda: (s := demo.state())["links"]["vsl"]["up"] and s["sim"]["broker_connected"], 60,
                   "the VSL node and sim control on the picked port")
        out = demo.output()
        assert "Invalid port" not in out and "Traceback" not in out, out[-3000:]
    finally:
        demo.stop()


@pytest.mark.slow
def test_a_missing_serial_device_is_one_line_a_lost_link_and_picked_up_when_plugged(tmp_path: Path) -> None:
    """`--mavlink serial:///dev/...` naming a device that is not there: one ERROR line saying it
    retries, no supervisor traceback; the link shows lost with the reason and the `mavlink.serial`
    alarm; a pty then appears at that path (a radio plugged in) and the vehicle is found on it."""
    link = Path("/dev/shm") / f"gs-test-{os.getpid()}-ttyUSB-radio"
    if link.exists() or link.is_symlink():
        link.unlink()
    gs = GsProcess(Ports(), tmp_path, vehicle="nos", mavlink=f"serial://{link}:57600",
                   config="[links]\ngrace_s = 0.5\n").start()
    fds: list[int] = []
    stop = threading.Event()
    try:
        def lost_with_reason() -> bool:
            s = gs.state()
            mav = s["links"]["mavlink"]
            alarms = {a["id"] for a in s.get("alarms", []) if a.get("active")}
            return (not mav["up"] and not mav.get("connecting") and "gone" in (mav.get("detail") or "")
                    and "mavlink.serial" in alarms and s["mavlink"]["transport"]["connected"] is False)

        wait_until(lost_with_reason, 30, "the serial link shown lost, with its reason")
        assert gs.state()["vehicle"]["connected"] is False
        out = gs.output()
        said = [x for x in out.splitlines() if "cannot open it" in x]
        assert len(said) == 1 and "retrying" in said[0] and str(link) in said[0], out[-3000:]
        assert "Traceback" not in out and "task mavlink failed" not in out, out[-3000:]
        # plugged in: a pty at that path, an autopilot's heartbeats on it
        master, slave = pty.openpty()
        fds += [master, slave]
        link.symlink_to(os.ttyname(slave))

        def heartbeats() -> None:
            mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            while not stop.is_set():
                msg = mav.heartbeat_encode(mavutil.mavlink.MAV_TYPE_QUADROTOR,
                                           mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                                           mavutil.mavlink.MAV_STATE_STANDBY)
                try:
                    os.write(master, msg.pack(mav))
                except OSError:
                    return
                time.sleep(0.1)

        threading.Thread(target=heartbeats, daemon=True).start()
        wait_until(lambda: gs.state()["vehicle"]["connected"], 60, "the vehicle on the plugged-in device")
        s = gs.state()
        assert s["links"]["mavlink"]["up"] and s["mavlink"]["transport"]["connected"] is True
        assert "mavlink.serial" not in {a["id"] for a in s.get("alarms", []) if a.get("active")}
        assert "Traceback" not in gs.output()
    finally:
        stop.set()
        gs.stop()
        for fd in fds:
            try:
                os.close(fd)
            except OSError:
                pass
        if link.is_symlink():
            link.unlink()
