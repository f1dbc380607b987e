"""Issue 22's flags and names, as a QGroundControl/MAVProxy/MAVSDK user types them: `--sysid N`
(`--source-system`), MAVSDK-style URLs beside pymavlink's, and the flight modes from pymavlink's
table for the vehicle's type (AUTOTUNE, FLOWHOLD, ZIGZAG are modes, not "unknown")."""

from __future__ import annotations

import socket
import threading
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from groundstation.cli import build_parser
from groundstation.commands.common import load_config
from groundstation.commands.run import NAMES
from groundstation.core.messages import SetModeCommand
from tests.e2e.harness import GsProcess, Ports, Process, free_udp_port, sim_args, wait_until
from tests.vehicle.test_vehicle import Peer, station
from tests.vehicle.test_vehicle import wait_for as wait_for_async

__all__ = ["station"]  # the fixture, imported for its use below


# ------------------------------------------------------------------ --sysid


@pytest.mark.parametrize("flag", ["--sysid", "--source-system"])
def test_sysid_flag_sets_the_mavlink_sysid(flag: str) -> None:
    args = build_parser().parse_args(["run", flag, "200"])
    cfg = load_config(args, NAMES)
    assert cfg.sections["mavlink"]["sysid"] == 200


@pytest.mark.parametrize("bad", ["0", "256", "x"])
def test_sysid_flag_refuses_what_is_not_a_system_id(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["run", "--sysid", bad])
    assert e.value.code == 2
    assert "--sysid" in capsys.readouterr().err


def test_sysid_flag_wins_over_the_config_file(tmp_path: Path) -> None:
    f = tmp_path / "gs.toml"
    f.write_text("[mavlink]\nsysid = 77\nheartbeat_hz = 2.0\n")
    cfg = load_config(build_parser().parse_args(["run", "--config", str(f), "--sysid", "201"]), NAMES)
    assert cfg.sections["mavlink"]["sysid"] == 201 and cfg.sections["mavlink"]["heartbeat_hz"] == 2.0
    cfg = load_config(build_parser().parse_args(["run", "--config", str(f)]), NAMES)
    assert cfg.sections["mavlink"]["sysid"] == 77


# ------------------------------------------------------------------ modes


class ModePeer(Peer):
    """An autopilot of a given MAV_TYPE that accepts every DO_SET_MODE and shows it in its heartbeat."""

    def __init__(self, port: int, mav_type: int) -> None:
        super().__init__(port, ack=self._answer)
        self.hb = (mav_type, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 0, 3)

    def _answer(self, m: Any) -> int:
        if m.command == mavlink.MAV_CMD_DO_SET_MODE:
            self.hb = (self.hb[0], self.hb[1], self.hb[2], int(m.param2), self.hb[4])
        return mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(("mode", "number"), [("AUTOTUNE", 15), ("FLOWHOLD", 22), ("ZIGZAG", 24),
                                              ("zigzag", 24), ("LOITER", 5)])
async def test_copter_modes_are_pymavlinks_table(station: Any, mode: str, number: int) -> None:
    gs, svc, port = station
    ap = await ModePeer(port, mavlink.MAV_TYPE_QUADROTOR).start()
    try:
        await wait_for_async(lambda: svc.connected)
        res = await svc.set_mode(SetModeCommand(mode))
        assert res.ok, res
        cmds = ap.commands(mavlink.MAV_CMD_DO_SET_MODE)
        assert cmds and int(cmds[-1].param2) == number  # ArduCopter's number, sent to the autopilot
        assert gs.bus.latest("vehicle/heartbeat").mode == mode.upper()
        assert mode.upper() in svc.state()["modes"]
    finally:
        await ap.stop()


async def test_modes_follow_the_vehicle_type_and_unknown_ones_are_refused_unsent(station: Any) -> None:
    gs, svc, port = station
    rover = await ModePeer(port, mavlink.MAV_TYPE_GROUND_ROVER).start()
    try:
        await wait_for_async(lambda: svc.connected and gs.bus.latest("vehicle/heartbeat") is not None)
        # Rover's table: HOLD is 4 (Copter's GUIDED), and Copter's ALT_HOLD is no Rover mode
        res = await svc.set_mode(SetModeCommand("HOLD"))
        assert res.ok and int(rover.commands(mavlink.MAV_CMD_DO_SET_MODE)[-1].param2) == 4, res
        assert gs.bus.latest("vehicle/heartbeat").mode == "HOLD"
        sent = len(rover.commands(mavlink.MAV_CMD_DO_SET_MODE))
        for bad in ("ALT_HOLD", "NO_SUCH_MODE", ""):
            res = await svc.set_mode(SetModeCommand(bad))
            assert res.status == "invalid" and "HOLD" in res.detail and "STEERING" in res.detail, res
        assert len(rover.commands(mavlink.MAV_CMD_DO_SET_MODE)) == sent  # nothing reached the autopilot
        assert "STEERING" in svc.state()["modes"] and "ALT_HOLD" not in svc.state()["modes"]
    finally:
        await rover.stop()


# ------------------------------------------------------------------ end to end


class Tap(threading.Thread):
    """The far end of a `--mavlink-out udpout://` output: every COMMAND_ACK the vehicle sent."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.2)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.acks: list[Any] = []
        self.messages = 0
        self.stopping = False

    def run(self) -> None:
        while not self.stopping:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            for m in self.parser.parse_buffer(data) or []:
                self.messages += 1
                if m.get_type() == "COMMAND_ACK":
                    self.acks.append(m)

    def stop(self) -> None:
        self.stopping = True
        self.join(5)
        self.sock.close()


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_mavsdk_urls_and_sysid_against_the_simulated_aircraft(tmp_path: Path) -> None:
    p = Ports()
    out_port = free_udp_port()
    tap = Tap(out_port)
    tap.start()
    v = "sdk"
    gs = GsProcess(p, tmp_path, vehicle=v, mavlink=f"udpin://127.0.0.1:{p.mav}",
                   extra=["--sysid", "201", "--out", f"udpout://127.0.0.1:{out_port}"]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", v, ["--leader", "none", "--mavlink",
                                                                 f"udpout://127.0.0.1:{p.mav}"]),
                  tmp_path / "sim.log").start()
    try:
        wait_until(lambda: gs.state()["vehicle"]["connected"], 90, "the vehicle over udpin://")
        s = gs.state()
        assert s["mavlink"]["sysid"] == 201 and s["mavlink"]["url"] == f"udpin://127.0.0.1:{p.mav}"
        # a mode change is confirmed by a COMMAND_ACK addressed to system 201 (ours), which the
        # --out udpout:// output (a GCS beside us) sees as well
        code, res = gs.post("/api/vehicle/mode", {"mode": "GUIDED"})
        assert code == 200, res
        wait_until(lambda: any(a.command == mavlink.MAV_CMD_DO_SET_MODE and a.target_system == 201
                               for a in tap.acks), 10, "the autopilot's ack to sysid 201 on the output")
        # a Copter mode the simulator does not fly: it reaches the autopilot, which refuses it (409
        # with the MAV_RESULT), not an "unknown mode" 422 of ours
        code, res = gs.post("/api/vehicle/mode", {"mode": "ZIGZAG"})
        assert code == 409 and "MAV_RESULT_DENIED" in str(res), (code, res)
        code, res = gs.post("/api/vehicle/mode", {"mode": "WARP_DRIVE"})
        assert code == 422, (code, res)
        assert tap.messages > 50
    finally:
        sim.stop()
        gs.stop()
        tap.stop()
