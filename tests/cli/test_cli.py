import logging
import subprocess
import sys

import pytest

from groundstation.cli import COMMANDS, build_parser, configure_logging, main


def test_every_command_has_a_help_that_teaches(capsys):
    parser = build_parser()
    for name, _ in COMMANDS:
        with pytest.raises(SystemExit) as e:
            parser.parse_args([name, "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert f"groundstation {name}" in out and len(out) > 300, name


def test_interfaces_flags_exist_on_the_commands_that_use_them(capsys):
    parser = build_parser()
    helps = {}
    for name in ("run", "sim", "demo"):
        with pytest.raises(SystemExit):
            parser.parse_args([name, "--help"])
        helps[name] = capsys.readouterr().out
    for flag in ("--vehicle", "--mavlink", "--mavlink-out", "--leader", "--licas", "--licas-feedback",
                 "--licas-keepalive", "--mqtt", "--http", "--viser", "--token-file", "--record", "--config"):
        assert flag in helps["run"], flag
    assert "--payload-kg" in helps["sim"] and "--headless" in helps["sim"]


def test_config_errors_exit_2_with_the_field(tmp_path, capsys):
    assert main(["run", "--http", "nonsense"]) == 2
    assert "http" in capsys.readouterr().err
    assert main(["run", "--config", str(tmp_path / "missing.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_non_loopback_without_token_refuses_to_start():
    r = subprocess.run([sys.executable, "-m", "groundstation", "run", "--http", "0.0.0.0:0",
                        "--mqtt", "embedded://127.0.0.1:0", "--viser", "127.0.0.1:0",
                        "--mavlink", "udpin:127.0.0.1:0", "--leader", "127.0.0.1:0",
                        "--licas-feedback", "127.0.0.1:0"],
                       capture_output=True, text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 2, r.stderr
    assert "token" in r.stderr


@pytest.mark.parametrize("argv, ours, root", [
    (["run"], logging.NOTSET, logging.INFO),
    (["-v", "run"], logging.DEBUG, logging.INFO),
    (["run", "-v"], logging.DEBUG, logging.INFO),
    (["-vv", "run"], logging.DEBUG, logging.DEBUG),
])
def test_verbose_sets_the_log_levels_before_or_after_the_command(argv, ours, root):
    args = build_parser().parse_args(argv)
    try:
        configure_logging(args.verbose)
        assert logging.getLogger("groundstation").level == ours
        assert logging.getLogger("devices.mqtt").getEffectiveLevel() == (ours or root)
        assert logging.getLogger().level == root
    finally:
        configure_logging(0)
