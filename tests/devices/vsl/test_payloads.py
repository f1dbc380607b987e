"""The VSL-over-MQTT payloads (devices/vsl/payloads.py) against the contract's examples.

The golden bytes are written from docs/interfaces.md "VSL over MQTT" and docs/mqtt.md, not from
the encoder: `{"mode": "rigid"}`, `{"sigma": 0.4}`, optional `"id"`; the state's nine fields
plus the node's extras; `online` / `offline`.
"""

from __future__ import annotations

import json

import pytest

from groundstation.devices.vsl.payloads import (
    CommandError,
    VslState,
    decode_command,
    decode_state,
    decode_status,
    encode_command,
    encode_state,
    encode_status,
    target_sigma,
)
from tests.devices.vsl.test_vsl_node import BAD

STATE = {"t": 1.0, "sigma_target": 1.0, "sigma": 0.25, "encoder": 1000, "motor_target": 58000,
         "load_n": 12.5, "moving": True, "fault": None, "last_cmd_id": "a"}


# ------------------------------------------------------------------ command


@pytest.mark.parametrize("kwargs,golden", [
    ({"mode": "rigid"}, b'{"mode": "rigid"}'),
    ({"mode": "flexible", "cmd_id": "grasp-1"}, b'{"mode": "flexible", "id": "grasp-1"}'),
    ({"sigma": 0.4}, b'{"sigma": 0.4}'),
    ({"sigma": 1, "cmd_id": "x"}, b'{"sigma": 1.0, "id": "x"}'),
])
def test_encode_command_golden_bytes(kwargs: dict[str, object], golden: bytes) -> None:
    assert encode_command(**kwargs) == golden  # type: ignore[arg-type]


@pytest.mark.parametrize("golden,want", [
    (b'{"mode": "rigid"}', (1.0, None)),
    (b'{"mode": "flexible", "id": "grasp-1"}', (0.0, "grasp-1")),
    (b'{"sigma": 0.4}', (0.4, None)),
    (b'{"sigma":0,"id":"c1"}', (0.0, "c1")),
])
def test_decode_command_golden_bytes(golden: bytes, want: tuple[float, str | None]) -> None:
    assert decode_command(golden) == want


def test_encode_then_decode_round_trips() -> None:
    for mode, sigma in (("rigid", None), ("flexible", None), (None, 0.0), (None, 0.37), (None, 1.0)):
        got = decode_command(encode_command(mode=mode, sigma=sigma, cmd_id="r"))
        assert got == (target_sigma(mode, sigma), "r")


@pytest.mark.parametrize("payload,ok", [
    ('{"mode": "rigid"}', (1.0, None)), ('{"sigma": 0}', (0.0, None)),
    ('{"sigma": 1, "id": "x"}', (1.0, "x")), ('{"mode": "flexible", "id": null}', (0.0, None)),
])
def test_parse_command_accepts(payload: str, ok: tuple[float, str | None]) -> None:
    assert decode_command(payload) == ok


def test_parse_command_refuses_all_bad() -> None:
    for bad in BAD:
        with pytest.raises(CommandError):
            decode_command(bad)


def test_the_exactly_one_rule_is_the_same_both_ways() -> None:
    for mode, sigma in ((None, None), ("rigid", 0.5)):
        with pytest.raises(CommandError, match="exactly one of 'mode'"):
            target_sigma(mode, sigma)
        with pytest.raises(CommandError, match="exactly one of 'mode'"):
            encode_command(mode=mode, sigma=sigma)
    for body in (b"{}", b'{"mode": "rigid", "sigma": 0.5}', b'{"mode": null, "sigma": null}'):
        with pytest.raises(CommandError, match="exactly one of 'mode'"):
            decode_command(body)


def test_encode_command_refuses_what_the_node_would_refuse() -> None:
    for kwargs in ({"mode": "floppy"}, {"sigma": 1.5}, {"sigma": float("nan")}, {"sigma": True},
                   {"sigma": 0.5, "cmd_id": "x" * 129}):
        with pytest.raises(CommandError):
            encode_command(**kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------ state


def test_encode_state_golden_bytes() -> None:
    st = VslState(1.5, 1.0, 0.25, 1000, 58000, 12.5, True, None, "a")
    assert encode_state(st, {"serial": True, "pwm": 120, "flags": 1, "bad_lines": 0}) == (
        b'{"t":1.5,"sigma_target":1.0,"sigma":0.25,"encoder":1000,"motor_target":58000,'
        b'"load_n":12.5,"moving":true,"fault":null,"last_cmd_id":"a",'
        b'"serial":true,"pwm":120,"flags":1,"bad_lines":0}')
    assert decode_state(encode_state(st))[0] == st


def test_decode_vsl_state_accepts_the_contract_and_refuses_the_rest() -> None:
    st, _ = decode_state(json.dumps(STATE))
    assert st == VslState(1.0, 1.0, 0.25, 1000, 58000, 12.5, True, None, "a")
    for change in ({"sigma": 1.2}, {"sigma": "x"}, {"encoder": 1.5}, {"moving": 1}, {"fault": 3},
                   {"t": None}, {"load_n": True}):
        with pytest.raises(ValueError):
            decode_state(json.dumps({**STATE, **change}))
    for raw in (b"{", b"[]", b'{"sigma": NaN}'):
        with pytest.raises(ValueError):
            decode_state(raw)


def test_decode_state_keeps_the_extras() -> None:
    _, raw = decode_state(json.dumps({**STATE, "serial": False, "pwm": 3}))
    assert raw["serial"] is False and raw["pwm"] == 3


# ------------------------------------------------------------------ status


def test_status_golden_bytes() -> None:
    assert encode_status(True) == b"online" and encode_status(False) == b"offline"
    assert decode_status(b"online") == (True, "online")
    assert decode_status('"offline"') == (False, "offline")
    for bad in (b"", b"on", b"ONLINE"):
        with pytest.raises(ValueError, match="unknown status"):
            decode_status(bad)
