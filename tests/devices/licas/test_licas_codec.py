"""LiCAS ECI codecs: golden vectors written by hand from the struct layouts, and every bad packet."""

from __future__ import annotations

import math
import struct

import pytest

from groundstation.devices.licas import codec as lc

# IEEE-754 single precision, little-endian, by hand:
#   0.0 = 00000000, 0.25 = 0000803e, 0.5 = 0000003f, 1.0 = 0000803f, 1.5 = 0000c03f,
#   2.0 = 00000040, 3.0 = 00004040, -0.5 = 000000bf, -1.0 = 000080bf, -2.0 = 000000c0,
#   0.01 = 0ad7233c (0x3c23d70a), 100.0 = 0000c842 (0x42c80000)
Z = "00000000"
REF_GOLDEN = bytes.fromhex(
    "01"                              # mode 1 (joint position)
    "0ad7233c"                        # playTime 0.01
    + Z + Z + Z                       # refLTCP 0, 0, 0
    + "0000803e" "000080bf" "00000040"  # refRTCP 0.25, -1, 2
    + "0000003f" "0000803f" "000000bf" + Z  # refLJ 0.5, 1, -0.5, 0
    + "0000c03f" "000000c0" "0000803e" "00004040"  # refRJ 1.5, -2, 0.25, 3
    + "0000c842"                      # timeStamp 100
)


def test_sizes_are_the_published_ones() -> None:
    assert (lc.REFERENCE_SIZE, lc.FEEDBACK_SIZE, lc.OPCODE_SIZE) == (65, 153, 7)
    assert len(REF_GOLDEN) == 65


def test_reference_golden_decode() -> None:
    r = lc.decode_reference(REF_GOLDEN)
    assert r.mode == 1
    assert r.play_time == pytest.approx(0.01, abs=1e-9)
    assert r.tcp_left == (0.0, 0.0, 0.0)
    assert r.tcp_right == (0.25, -1.0, 2.0)
    assert r.q_left == (0.5, 1.0, -0.5, 0.0)
    assert r.q_right == (1.5, -2.0, 0.25, 3.0)
    assert r.timestamp == 100.0


def test_reference_golden_encode() -> None:
    r = lc.ControlReference(1, struct.unpack("<f", bytes.fromhex("0ad7233c"))[0], (0.0, 0.0, 0.0),
                            (0.25, -1.0, 2.0), (0.5, 1.0, -0.5, 0.0), (1.5, -2.0, 0.25, 3.0), 100.0)
    assert lc.encode_reference(r) == REF_GOLDEN
    assert lc.pack_reference(1, r.play_time, r.q_left, r.q_right, 100.0, r.tcp_left, r.tcp_right) == REF_GOLDEN


def test_feedback_golden() -> None:
    # packetID 7; pL = (0.5, 0, -0.25)... -0.25 = 000080be; pR = (1, 0, 0); qL = (0.5, 0, 0, 0);
    # qR = (0, -1, 0, 0); dq all 0; tauL = (2, 0, 0, 0); tauR 0; pwmL = (0.5, 0, 0, 0); pwmR = (0, 0, 0, -1)
    golden = bytes.fromhex(
        "07"
        "0000003f" + Z + "000080be"
        + "0000803f" + Z + Z
        + "0000003f" + Z * 3
        + Z + "000080bf" + Z * 2
        + Z * 8
        + "00000040" + Z * 3
        + Z * 4
        + "0000003f" + Z * 3
        + Z * 3 + "000080bf"
    )
    assert len(golden) == 153
    fb = lc.decode_feedback(golden)
    assert fb.packet_id == 7
    assert fb.p_left == (0.5, 0.0, -0.25)
    assert fb.p_right == (1.0, 0.0, 0.0)
    assert fb.q_left == (0.5, 0.0, 0.0, 0.0)
    assert fb.q_right == (0.0, -1.0, 0.0, 0.0)
    assert fb.dq_left == fb.dq_right == (0.0, 0.0, 0.0, 0.0)
    assert fb.tau_left == (2.0, 0.0, 0.0, 0.0)
    assert fb.pwm_left == (0.5, 0.0, 0.0, 0.0)
    assert fb.pwm_right == (0.0, 0.0, 0.0, -1.0)
    assert lc.encode_feedback(fb) == golden


@pytest.mark.parametrize("code,hexs", [(0, "47435300000000"), (-1, "474353ffffffff"),
                                       (5, "47435305000000"), (258, "47435302010000")])
def test_opcode_golden(code: int, hexs: str) -> None:
    assert lc.encode_opcode(code) == bytes.fromhex(hexs)
    assert lc.decode_opcode(bytes.fromhex(hexs)).code == code


def test_keepalive_datagram() -> None:
    assert lc.KEEPALIVE_DATAGRAM == b"GCS\x00\x00\x00\x00"


# ------------------------------------------------------------------ rejections


@pytest.mark.parametrize("n", [0, 1, 7, 64, 66, 153, 1000])
def test_reference_wrong_size(n: int) -> None:
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_reference(bytes(n))
    assert e.value.reason == "size"


@pytest.mark.parametrize("mode", [0, 4, 100, 104, 255])
def test_reference_unknown_mode(mode: int) -> None:
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_reference(bytes([mode]) + REF_GOLDEN[1:])
    assert e.value.reason == "mode"


@pytest.mark.parametrize("mode", [2, 3, 101, 102, 103])
def test_reference_unsupported_mode(mode: int) -> None:
    data = bytes([mode]) + REF_GOLDEN[1:]
    assert lc.decode_reference(data).mode == mode  # valid ECI ...
    with pytest.raises(lc.LicasDecodeError) as e:  # ... but not what the leader may send
        lc.decode_reference(data, frozenset({1}))
    assert e.value.reason == "unsupported_mode"


NAN, PINF, NINF = "0000c07f", "0000807f", "000080ff"  # 0x7fc00000, 0x7f800000, 0xff800000


TCP_FIELDS = range(1, 7)  # refLTCP[3], refRTCP[3] in the flat order after the mode


@pytest.mark.parametrize("field", [f for f in range(16) if f not in TCP_FIELDS])
@pytest.mark.parametrize("bad", [NAN, PINF, NINF])
def test_reference_non_finite_each_field_the_mode_uses(field: int, bad: str) -> None:
    off = 1 + 4 * field
    data = REF_GOLDEN[:off] + bytes.fromhex(bad) + REF_GOLDEN[off + 4:]
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_reference(data)
    assert e.value.reason == "non_finite"
    assert lc.REFERENCE_FIELDS[field + 1] in e.value.detail


# What the LiCAS authors' client (LiCAS_ECI_UDP, sendJointPositionRef) sends: mode 1, playTime,
# the 8 joints and the timestamp set; refLTCP/refRTCP never written, so they hold the stack's
# leftovers. Bit patterns by hand: quiet NaN 0x7fc00000, negative quiet NaN 0xffc00000,
# signalling NaN 0x7f800001, +Inf 0x7f800000, -Inf 0xff800000, and plain garbage 3.0e38.
UNSET_TCP = [
    "0000c07f" "0000c0ff" "0100807f" + "0000807f" "000080ff" "0000c07f",
    "0000807f" * 6,
    "0000c0ff" + Z * 5,
    "ffff7f7f" "0000c07f" + Z * 4,
]


@pytest.mark.parametrize("tcp", UNSET_TCP)
def test_unset_tcp_fields_of_a_joint_mode_packet_are_ignored_and_counted(tcp: str) -> None:
    packet = bytes.fromhex(
        "01" "0ad7233c" + tcp
        + "0000003f" "0000803f" "000000bf" + Z  # refLJ 0.5, 1, -0.5, 0
        + "0000c03f" "000000c0" "0000803e" "00004040"  # refRJ 1.5, -2, 0.25, 3
        + "0000c842")  # timeStamp 100
    assert len(packet) == 65
    seen = [0]
    v = lc.unpack_reference(packet, unused_non_finite=seen)
    assert seen == [1]
    assert v[lc.REF_Q] == (0.5, 1.0, -0.5, 0.0, 1.5, -2.0, 0.25, 3.0) and v[lc.REF_TIMESTAMP] == 100.0
    assert v[2:8] == (0.0,) * 6  # never passed on
    r = lc.decode_reference(packet)
    assert r.tcp_left == r.tcp_right == (0.0, 0.0, 0.0)
    # and what we send in joint mode always carries zeros there
    assert lc.pack_joint_reference(0.01, list(v[lc.REF_Q]), 100.0)[5:29] == bytes(24)


def test_a_finite_tcp_field_is_not_counted_and_a_tcp_mode_still_needs_them_finite() -> None:
    seen = [0]
    lc.unpack_reference(REF_GOLDEN, unused_non_finite=seen)
    assert seen == [0]
    tcp_mode = bytes([101]) + REF_GOLDEN[1:5] + bytes.fromhex("0000c07f") + REF_GOLDEN[9:]
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_reference(tcp_mode)
    assert e.value.reason == "non_finite" and "refLTCP[0]" in e.value.detail


# A leader in degrees (the authors' example program sends amplitudes of 30-60): 45, 30, -60, 0 /
# 10, -20, 90, 120; 45.0 = 42340000, 30.0 = 41f00000, -60.0 = c2700000, 10.0 = 41200000,
# -20.0 = c1a00000, 90.0 = 42b40000, 120.0 = 42f00000.
LEADER_DEG = bytes.fromhex(
    "01" "0ad7233c" + Z * 6
    + "00003442" "0000f041" "000070c2" + Z
    + "00002041" "0000a0c1" "0000b442" "0000f042"
    + "0000c842")


def test_leader_in_degrees_golden() -> None:
    r = lc.decode_reference(LEADER_DEG)
    assert r.q_left == (45.0, 30.0, -60.0, 0.0) and r.q_right == (10.0, -20.0, 90.0, 120.0)


def test_reference_inf_plus_minus_inf_is_caught() -> None:
    data = REF_GOLDEN[:1] + bytes.fromhex(PINF + NINF) + REF_GOLDEN[9:]
    with pytest.raises(lc.LicasDecodeError):
        lc.decode_reference(data)


def test_reference_largest_float32_is_finite() -> None:
    big = "ffff7f7f"  # 3.4028235e38: many of them must not sum to inf
    data = REF_GOLDEN[:1] + bytes.fromhex(big * 16)
    r = lc.decode_reference(data)
    assert math.isfinite(r.q_left[0]) and r.q_left[0] > 3e38


@pytest.mark.parametrize("n", [0, 65, 152, 154])
def test_feedback_wrong_size(n: int) -> None:
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_feedback(bytes(n))
    assert e.value.reason == "size"


@pytest.mark.parametrize("field", [0, 5, 17, 37])
def test_feedback_non_finite(field: int) -> None:
    data = bytearray(153)
    data[1 + 4 * field: 5 + 4 * field] = bytes.fromhex(NAN)
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_feedback(bytes(data))
    assert e.value.reason == "non_finite"
    assert lc.FEEDBACK_FIELDS[field + 1] in e.value.detail


def test_opcode_rejections() -> None:
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_opcode(b"GCS\x00\x00\x00")
    assert e.value.reason == "size"
    with pytest.raises(lc.LicasDecodeError) as e:
        lc.decode_opcode(b"XYZ\x00\x00\x00\x00")
    assert e.value.reason == "magic"
    for bad in (2**31, -(2**31) - 1, 1.5, True, "1"):
        with pytest.raises(ValueError):
            lc.encode_opcode(bad)  # type: ignore[arg-type]


def test_encoders_refuse_what_cannot_travel() -> None:
    with pytest.raises(ValueError):
        lc.pack_reference(7, 0.01, (0, 0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError):
        lc.pack_reference(1, 0.01, (math.nan, 0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError):
        lc.pack_reference(1, 0.01, (1e39, 0, 0, 0), (0, 0, 0, 0))
    with pytest.raises(ValueError):
        lc.pack_reference(1, 0.01, (0, 0, 0), (0, 0, 0, 0))


def test_the_relays_named_fast_path_agrees_with_the_dataclasses() -> None:
    ql, qr = (0.5, 1.0, -0.5, 0.0), (1.5, -2.0, 0.25, 3.0)
    fast = lc.pack_joint_reference(0.01, [*ql, *qr], 100.0)
    assert fast == lc.pack_reference(1, 0.01, ql, qr, timestamp=100.0)
    v = lc.unpack_reference(fast)
    ref = lc.decode_reference(fast)
    assert v[lc.REF_Q] == ref.q_left + ref.q_right
    assert (v[lc.REF_Q_LEFT], v[lc.REF_Q_RIGHT]) == (ref.q_left, ref.q_right)
    assert (v[lc.REF_MODE], v[lc.REF_PLAY_TIME], v[lc.REF_TIMESTAMP]) == (1, ref.play_time, 100.0)
    fb = lc.Feedback(7, (0.0, 0.0, -0.25), (0.0, 0.0, -0.25), ql, qr, *([(0.0,) * 4] * 6))  # type: ignore[arg-type]
    raw = lc.encode_feedback(fb)
    fv = lc.unpack_feedback(raw)
    assert fv[lc.FB_PACKET_ID] == 7 and fv[lc.FB_Q] == ql + qr
    assert lc.decode_feedback(raw) == fb
    for bad, reason in ((raw[:-1], "size"), (raw[:9] + struct.pack("<f", math.nan) + raw[13:], "non_finite")):
        with pytest.raises(lc.LicasDecodeError) as e:
            lc.unpack_feedback(bad)
        assert e.value.reason == reason
