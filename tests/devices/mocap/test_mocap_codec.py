"""devices/mocap_codec.py: the pose JSON of docs/interfaces.md, golden bytes written by hand."""

from __future__ import annotations

import math

import pytest

from groundstation.devices.mocap import codec as codec

GOLDEN = b'{"t":1700000000.123456,"p":[1.0,-2.5,0.25],"q":[1.0,0.0,0.0,0.0]}'


def test_encode_golden():
    assert codec.encode_pose(1700000000.123456, (1.0, -2.5, 0.25), (1.0, 0.0, 0.0, 0.0)) == GOLDEN


def test_encode_rounds_to_micrometres():
    out = codec.encode_pose(10.0, (0.12345678, 0.0, 0.0), (0.70710678118, 0.0, 0.0, 0.70710678118))
    assert out == b'{"t":10.0,"p":[0.123457,0.0,0.0],"q":[0.7071068,0.0,0.0,0.7071068]}'


def test_encode_takes_numpy_and_refuses_non_finite():
    import numpy as np

    out = codec.encode_pose(np.float64(2.0), np.array([1, 2, 3], dtype=np.float32), (1, 0, 0, 0))
    assert out == b'{"t":2.0,"p":[1.0,2.0,3.0],"q":[1.0,0.0,0.0,0.0]}'
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode_pose(1.0, (math.nan, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))


def test_decode_golden_and_other_producers():
    assert codec.decode_pose(GOLDEN) == (1700000000.123456, (1.0, -2.5, 0.25), (1.0, 0.0, 0.0, 0.0))
    # spaces, integers, key order, extra keys and a non-unit q (normalised) are all fine
    t, p, q = codec.decode_pose('{ "q": [0, 0, 0, 2], "p": [1, 2, 3], "t": 5, "frame": 7 }')
    assert (t, p, q) == (5.0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))


@pytest.mark.parametrize("payload, why", [
    (b"", "JSON"),
    (b"\xff\xfe", "JSON"),
    (b"[1, 2]", "object"),
    (b'{"p": [0, 0, 0], "q": [1, 0, 0, 0]}', "'t'"),
    (b'{"t": "now", "p": [0, 0, 0], "q": [1, 0, 0, 0]}', "'t'"),
    (b'{"t": true, "p": [0, 0, 0], "q": [1, 0, 0, 0]}', "'t'"),
    (b'{"t": 1, "p": [0, 0], "q": [1, 0, 0, 0]}', "'p'"),
    (b'{"t": 1, "p": [0, 0, NaN], "q": [1, 0, 0, 0]}', "'p'"),
    (b'{"t": 1, "p": [0, 0, Infinity], "q": [1, 0, 0, 0]}', "'p'"),
    (b'{"t": 1, "p": [0, "0", 0], "q": [1, 0, 0, 0]}', "'p'"),
    (b'{"t": 1, "p": [0, 0, 0], "q": [1, 0, 0]}', "'q'"),
    (b'{"t": 1, "p": [0, 0, 0], "q": [0, 0, 0, 0]}', "zero norm"),
    (b'{"t": 1, "p": [0, 0, 0], "q": [1, 0, 0, 0], "x": "' + b"a" * 2000 + b'"}', "longer"),
])
def test_decode_rejects_with_a_reason(payload, why):
    with pytest.raises(ValueError, match=why):
        codec.decode_pose(payload)


def test_topics_and_status():
    assert codec.pose_topic("uav1", "tip") == "mocap/uav1/tip/pose"
    assert codec.status_topic("uav1", "uav") == "mocap/uav1/uav/status"
    assert codec.bridge_status_topic("uav1") == "mocap/uav1/status"
    assert codec.parse_pose_topic("mocap/uav1/tip/pose") == ("uav1", "tip")
    for bad in ("mocap/uav1/tip", "mocap//tip/pose", "vsl/uav1/tip/pose", "mocap/uav1/tip/pose/x"):
        with pytest.raises(ValueError):
            codec.parse_pose_topic(bad)
    assert codec.decode_status(b"lost") == "lost"
    assert codec.decode_status('"tracking"') == "tracking"
    with pytest.raises(ValueError):
        codec.decode_status(b"maybe")


def test_round_trip_keeps_finite_values():
    t, p, q = codec.decode_pose(codec.encode_pose(1.5, (1e3, -1e-3, 0.0), (0.5, 0.5, 0.5, 0.5)))
    assert t == 1.5 and p == (1000.0, -0.001, 0.0)
    assert all(math.isclose(a, 0.5) for a in q)
