"""The VSL serial line codec against hand-made golden lines (docs/vsl-serial-protocol.md)."""

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from groundstation.devices.vsl import serial as vp

# Golden lines written from the spec: checksum = XOR of the bytes between '$' and '*'.
# "VSL,QRY": 56^53^4C^2C^51^52^59 = 3F (worked through in docs/vsl-serial-protocol.md).
GOLDEN = [
    (b"$VSL,QRY*3F\r\n", "QRY", []),
    (b"$VSL,TGT,1200*0D\r\n", "TGT", ["1200"]),
    (b"$VSL,CUR,29000,20650*2B\r\n", "CUR", ["29000", "20650"]),
    (b"$VSL,ST,123456,20650,29000,255,1250000,0x03*20\r\n", "ST",
     ["123456", "20650", "29000", "255", "1250000", "0x03"]),
]


@pytest.mark.parametrize("line,kind,fields", GOLDEN)
def test_golden_lines_decode(line: bytes, kind: str, fields: list[str]) -> None:
    assert vp.decode(line) == (kind, fields)


def test_encoder_matches_golden() -> None:
    assert vp.encode("QRY") == GOLDEN[0][0]
    assert vp.encode("TGT", 1200) == GOLDEN[1][0]
    assert vp.encode("CUR", 29000, 20650) == GOLDEN[2][0]
    assert vp.StateLine(123456, 20650, 29000, 255, 1250000, 0x03).encode() == GOLDEN[3][0]


def test_state_line_fields() -> None:
    kind, fields = vp.decode(GOLDEN[3][0])
    s = vp.StateLine.parse(fields)
    assert (s.ms, s.enc, s.tgt, s.pwm, s.load_raw, s.flags) == (123456, 20650, 29000, 255, 1250000, 3)
    assert s.flags & vp.FLAG_MOVING and s.flags & vp.FLAG_SATURATED


def signed(body: str, star: bool = True) -> bytes:
    """`$BODY*HH` with the right checksum, so a bad line fails for its own reason, not the checksum."""
    return f"${body}*{vp.checksum(body):02X}\r\n".encode("latin-1") if star else f"${body}\r\n".encode()


# each bad line carries a correct checksum unless the checksum is what is wrong, and the test
# asserts the reason it is refused: so every path of decode() is reached
@pytest.mark.parametrize("bad,reason", [
    (b"$VSL,TGT,1200*0E\r\n", r"checksum 0E != computed 0D"),  # wrong checksum
    (b"$VSL,TGT,1201*0D\r\n", r"checksum 0D != computed 0C"),  # a flipped digit
    (signed("VSL,TGT,1200", star=False), r"no '\*HH'"),  # no checksum
    (signed("VSL,TGT,1200")[1:], r"no '\$'"),  # no '$'
    (b"$VSL,TGT,1200*0\r\n", r"no '\*HH'"),  # short checksum
    (b"$VSL,TGT,1200*ZZ\r\n", r"not hex"),  # not hex
    (signed("GPS,TGT,1200"), r"not a VSL line"),  # another talker
    (signed("VSL"), r"not a VSL line"),  # no type
    (signed("VSL,"), r"not a VSL line"),  # an empty type
    (b"\xff\xfe" + signed("VSL,QRY"), r"non-ASCII"),  # not ASCII
    (signed("VSL," + "A" * 200), r"longer than"),  # too long
])
def test_bad_lines_raise(bad: bytes, reason: str) -> None:
    with pytest.raises(vp.ProtocolError, match=reason):
        vp.decode(bad)


def test_well_formed_lines_with_bad_fields_are_refused_by_their_parser() -> None:
    kind, fields = vp.decode(signed("VSL,CUR,1"))  # syntax and checksum fine ...
    with pytest.raises(vp.ProtocolError, match="expected 2 fields, got 1"):  # ... one field short
        vp.ints(fields, 2, kind)
    kind, fields = vp.decode(signed("VSL,TGT,12a"))
    with pytest.raises(vp.ProtocolError, match="not an integer"):
        vp.ints(fields, 1, kind)
    assert vp.decode(signed("VSL,FOO")) == ("FOO", [])  # an unknown type is the reader's to refuse


def test_garbage_before_a_line_resynchronises() -> None:
    assert vp.decode(b"#$%noise$VSL,QRY*3F\r\n") == ("QRY", [])


def test_reserved_characters_cannot_be_encoded() -> None:
    with pytest.raises(ValueError):
        vp.encode("INF", "a,b")


def test_field_count_and_type_checked() -> None:
    with pytest.raises(vp.ProtocolError):
        vp.StateLine.parse(["1", "2", "3"])
    with pytest.raises(vp.ProtocolError):
        vp.ints(["x"], 1, "TGT")


def test_info_line_round_trip() -> None:
    info = vp.InfoLine("vsl-fw-1.2", 3960, -990, 59500, 50, 7)
    kind, fields = vp.decode(info.encode())
    assert kind == "INF" and vp.InfoLine.parse(fields) == info


@given(st.floats(0.0, 1.0))
def test_sigma_map_inverts(s: float) -> None:
    assert math.isclose(vp.sigma_from_twist(vp.twist_from_sigma(s)), s, abs_tol=1e-9)


def test_sigma_map_ends_and_monotonic() -> None:
    assert vp.sigma_from_twist(0.0) == 0.0 and vp.sigma_from_twist(1.0) == 1.0
    xs = [i / 100 for i in range(101)]
    ys = [vp.sigma_from_twist(x) for x in xs]
    assert all(b > a for a, b in zip(ys, ys[1:], strict=False))
    assert vp.sigma_from_twist(-3.0) == 0.0 and vp.sigma_from_twist(7.0) == 1.0
