"""The simulated VSL actuator: transition timing, firmware behaviour, load cell, serial endpoints."""

import socket
import time

import pytest

from groundstation.devices.vsl import serial as vp
from groundstation.sim.vsl_hardware import COUNTS_PER_REV, VslHardware


def transition_time(hw: VslHardware, counts: int, towards_rigid: bool, limit_s: float = 20.0) -> float:
    """Simulated seconds from sending TGT until sigma passes 95 % of the way."""
    hw.feed(vp.encode(vp.TGT, counts))
    t0 = hw.t
    while hw.t - t0 < limit_s:
        hw.step(0.01)
        if (hw.sigma >= 0.95) if towards_rigid else (hw.sigma <= 0.05):
            return hw.t - t0
    raise AssertionError(f"no transition within {limit_s} s (sigma {hw.sigma:.3f})")


@pytest.mark.parametrize("payload_kg", [0.0, 2.0])
def test_transition_takes_about_7_8_s_both_ways(payload_kg: float) -> None:
    hw = VslHardware(payload_kg=payload_kg)
    hw.step(0.2)
    wall = time.monotonic()
    up = transition_time(hw, hw.p.rigid_counts, True)
    hw.step(4.0)
    assert not hw.moving and abs(hw.encoder - hw.p.rigid_counts) <= hw.p.in_position_counts
    down = transition_time(hw, 0, False)
    assert time.monotonic() - wall < 3.0  # ~20 simulated seconds stepped in well under that
    assert 7.0 <= up <= 8.6, up
    assert 6.2 <= down <= 8.6, down


def test_payload_changes_the_time_only_slightly() -> None:
    times = []
    for kg in (0.0, 2.0):
        hw = VslHardware(payload_kg=kg)
        times.append(transition_time(hw, hw.p.rigid_counts, True))
    assert times[1] > times[0]  # the payload raises the torque demand ...
    assert times[1] / times[0] < 1.08  # ... but barely: "about 7.8 s with 0 and 2 kg"


def test_tension_callable_is_used_and_bad_values_ignored() -> None:
    hw = VslHardware(tension_n=lambda: 50.0)
    hw.step(0.1)
    assert hw.last_tension_n == 50.0
    hw.tension_fn = lambda: float("nan")
    hw.step(0.1)
    assert hw.last_tension_n == 0.0


def test_load_cell_reflects_internal_effort_plus_pull() -> None:
    hw = VslHardware(payload_kg=2.0, seed=1)
    hw.step(0.5)
    raw_flex = vp.StateLine.parse(vp.decode(hw.take_output()[-1])[1]).load_raw
    hw.feed(vp.encode(vp.TGT, hw.p.rigid_counts))
    hw.step(12.0)
    raw_rigid = vp.StateLine.parse(vp.decode(hw.take_output()[-1])[1]).load_raw
    f_flex = (raw_flex - hw.p.hx711_offset) / hw.p.hx711_scale
    f_rigid = (raw_rigid - hw.p.hx711_offset) / hw.p.hx711_scale
    assert f_flex == pytest.approx(3.0 * 9.81, abs=0.5)  # 2 kg payload + 1 kg of link
    assert f_rigid == pytest.approx(3.0 * 9.81 + hw.p.rope_force_n, abs=1.0)


def test_state_lines_at_50_hz_with_valid_checksums() -> None:
    hw = VslHardware()
    hw.step(1.0)
    lines = hw.take_output()
    kinds = [vp.decode(x)[0] for x in lines]
    assert kinds.count("ST") in (50, 51)
    ms = [vp.StateLine.parse(vp.decode(x)[1]).ms for x in lines]
    assert all(b - a == 20 for a, b in zip(ms, ms[1:], strict=False))


def test_bad_lines_are_ignored_and_counted() -> None:
    hw = VslHardware()
    # each with a correct checksum unless the checksum is the fault: the firmware reaches its
    # own checks (field type, unknown line type, field count), not just the checksum
    bad_lines = (b"$VSL,TGT,5000*00\r\n",  # wrong checksum
                 b"garbage\n",  # no line at all
                 vp.encode("TGT", "abc"),  # a target that is not a number
                 vp.encode("FOO"),  # an unknown line type
                 vp.encode("TGT", 1, 2),  # one field too many
                 vp.encode("QRY", 7))  # a query takes no field
    for i, bad in enumerate(bad_lines, 1):
        hw.feed(bad)
        hw.step(0.002)  # the firmware's loop reads the UART
        assert hw.bad_lines == i, bad  # each one refused on its own
    hw.step(0.05)
    assert hw.target == 0 and hw.lines_ok == 0
    st = [vp.StateLine.parse(vp.decode(x)[1]) for x in hw.take_output() if b",ST," in x]
    assert st[0].flags & vp.FLAG_BAD_LINE
    assert hw.info_line().bad_lines == 6


def test_target_outside_hard_limits_is_refused() -> None:
    hw = VslHardware()
    hw.feed(vp.encode(vp.TGT, hw.p.limit_max_counts + 1))
    hw.feed(vp.encode(vp.TGT, hw.p.limit_min_counts - 1))
    hw.step(0.01)
    out = [vp.decode(x) for x in hw.take_output()]
    assert out.count(("NAK", ["TGT", "LIMIT"])) == 2
    assert hw.target == 0 and hw.refused == 2


def test_query_info_stop_and_reboot_keep_the_target() -> None:
    hw = VslHardware()
    hw.feed(vp.encode(vp.TGT, 20000))
    hw.step(1.0)
    hw.take_output()
    hw.feed(vp.encode(vp.QRY) + vp.encode(vp.INF))
    hw.step(0.002)
    out = [vp.decode(x) for x in hw.take_output() if b",ST," not in x]
    assert out[0][0] == "CUR" and int(out[0][1][0]) == 20000
    info = vp.InfoLine.parse(out[1][1])
    assert info.counts_per_rev == COUNTS_PER_REV == 3960
    hw.reboot()
    assert hw.target == 20000  # from EEPROM
    hw.take_output()
    hw.feed(vp.encode(vp.STOP))
    hw.step(0.002)
    acks = [vp.decode(x)[1] for x in hw.take_output() if b",ACK,STOP," in x]
    assert acks and hw.target == int(acks[0][1]) < 20000  # holds where the motor was


def _read_until(sock: socket.socket, marker: bytes, timeout_s: float = 2.0) -> bytes:
    sock.settimeout(timeout_s)
    buf = b""
    deadline = time.monotonic() + timeout_s
    while marker not in buf and time.monotonic() < deadline:
        buf += sock.recv(4096)
    return buf


def test_tcp_serial_keeps_target_across_reconnect() -> None:
    hw = VslHardware()
    port = hw.serve_tcp()
    try:
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(vp.encode(vp.TGT, 12345))
            deadline = time.monotonic() + 5
            while hw.lines_ok == 0 and time.monotonic() < deadline:
                hw.step(0.002)
                time.sleep(0.002)
            hw.step(0.002)
            assert b"$VSL,ACK,TGT,12345*" in _read_until(s, b"ACK")
        deadline = time.monotonic() + 5
        while hw._client is not None and time.monotonic() < deadline:
            time.sleep(0.01)
        with socket.create_connection(("127.0.0.1", port)) as s:
            s.sendall(vp.encode(vp.QRY))
            deadline = time.monotonic() + 5
            got = b""
            while b"CUR" not in got and time.monotonic() < deadline:
                hw.step(0.002)
                s.settimeout(0.01)
                try:
                    got += s.recv(4096)
                except TimeoutError:
                    pass
            assert b"$VSL,CUR,12345," in got
        assert hw.connections == 2
        with socket.create_connection(("127.0.0.1", port)) as first:
            first.sendall(vp.encode(vp.QRY))
            deadline = time.monotonic() + 5
            while hw.connections < 3 and time.monotonic() < deadline:
                time.sleep(0.01)
            with socket.create_connection(("127.0.0.1", port)) as second:
                second.settimeout(5)
                assert second.recv(100) == b""  # refused: the port is open elsewhere
            assert hw.busy_refused == 1 and hw.connections == 3
    finally:
        hw.close()


def test_pty_serial_with_pyserial() -> None:
    import serial

    hw = VslHardware()
    path = hw.serve_pty()
    try:
        ser = serial.Serial(path, 115200, timeout=0.05)
        ser.write(vp.encode(vp.TGT, 777))
        deadline = time.monotonic() + 2
        got = b""
        while b"ACK" not in got and time.monotonic() < deadline:
            hw.step(0.002)
            got += ser.read(4096)
        ser.close()
        assert b"$VSL,ACK,TGT,777*" in got and hw.target == 777
    finally:
        hw.close()
