import dataclasses

import pytest

from groundstation.core.config import Config, ConfigError, load
from tests import ROOT


def test_defaults_are_the_interfaces_defaults():
    c = load(None, env={})
    assert c.mavlink == "udpin:0.0.0.0:14550"
    assert c.leader == "127.0.0.1:25000" and c.licas == "127.0.0.1:23000"
    assert c.licas_feedback == "0.0.0.0:24003" and c.licas_keepalive == "127.0.0.1:22000"
    assert c.mqtt == "embedded" and c.http == "127.0.0.1:8000" and c.viser == "127.0.0.1:8080"
    assert c.vehicle == "uav1" and c.mavlink_out == [] and c.http_is_loopback


def test_file_env_flag_precedence(tmp_path):
    f = tmp_path / "gs.toml"
    f.write_text('vehicle = "file"\nhttp = "127.0.0.1:9001"\nmqtt = "mqtt://10.0.0.1:1883"\n'
                 '[teleop]\nhold_timeout_s = 0.2\n')
    c = load(f, overrides={"vehicle": "flag", "http": None}, env={"GROUNDSTATION_HTTP": "127.0.0.1:9002"})
    assert c.vehicle == "flag"  # flag wins
    assert c.http == "127.0.0.1:9002"  # env wins over the file
    assert c.mqtt == "mqtt://10.0.0.1:1883"  # file wins over the default
    assert c.sections["teleop"] == {"hold_timeout_s": 0.2}


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"http": "localhost"}, ["http", "HOST:PORT"]),
        ({"leader": "0.0.0.0:99999"}, ["leader", "65535"]),
        ({"mavlink": "serial0"}, ["mavlink", "udpin:"]),
        ({"mqtt": "amqp://x"}, ["mqtt", "mqtt://HOST:PORT"]),
        ({"vehicle": "uav 1"}, ["vehicle", "--vehicle"]),
        ({"mavlink_out": ["udpout:127.0.0.1:x"]}, ["mavlink_out[0]", "not a number"]),
    ],
)
def test_errors_name_the_field_and_the_fix(overrides, words):
    with pytest.raises(ConfigError) as e:
        load(None, overrides=overrides, env={})
    for w in words:
        assert w in str(e.value)


def test_bad_file_and_unknown_keys(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load(tmp_path / "missing.toml", env={})
    bad = tmp_path / "bad.toml"
    bad.write_text("vehicle = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(bad, env={})
    unk = tmp_path / "unk.toml"
    unk.write_text('vehicel = "x"\n')
    with pytest.raises(ConfigError, match="unknown key.*vehicel"):
        load(unk, env={})


def test_sections_build_typed_dataclasses():
    @dataclasses.dataclass
    class T:
        hold_after_s: float = 0.1
        allow: list[str] = dataclasses.field(default_factory=list)
        on: bool = False

    c = Config(sections={"t": {"hold_after_s": "0.25", "allow": "127.0.0.1", "on": "yes"}})
    t = c.section("t", T)
    assert t == T(0.25, ["127.0.0.1"], True)
    assert c.section("none", T) == T()
    with pytest.raises(ConfigError, match=r"\[t\]\.hold_after_s: expected a number"):
        Config(sections={"t": {"hold_after_s": "fast"}}).section("t", T)
    with pytest.raises(ConfigError, match=r"\[t\]: unknown key"):
        Config(sections={"t": {"hold": 1}}).section("t", T)


def test_token_file(tmp_path):
    tok = tmp_path / "token"
    tok.write_text("s3cret-token-0123456789\n")
    c = load(None, overrides={"token_file": str(tok)}, env={})
    assert c.token == "s3cret-token-0123456789"
    short = tmp_path / "short"
    short.write_text("abc")
    with pytest.raises(ConfigError, match="shorter than 16"):
        load(None, overrides={"token_file": str(short)}, env={})
    assert load(None, env={"GROUNDSTATION_TOKEN": "from-env-token-123456"}).token == "from-env-token-123456"


def test_the_documented_example_loads_and_builds_its_sections(tmp_path):
    """docs/configuration.md's example is a real, valid configuration."""
    import re

    from groundstation.teleop.service import TeleopSettings
    from groundstation.vehicle.service import MavlinkSettings

    doc = (ROOT / "docs" / "configuration.md").read_text()
    example = re.search(r"```toml\n(.*?)```", doc, re.S).group(1)
    f = tmp_path / "gs.toml"
    f.write_text(example)
    c = load(f, env={})
    assert c.section("teleop", TeleopSettings).hold_timeout_s == 0.1
    assert c.section("mavlink", MavlinkSettings).stream_rates["ATTITUDE"] == 50.0
    assert c.mavlink == "udpin:0.0.0.0:14550"  # the endpoint inside its own table
    assert c.mqtt == "mqtt://192.168.1.10:1883"
