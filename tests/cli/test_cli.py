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


@pytest.mark.slow
def test_non_loopback_without_token_refuses_to_start():
    r = subprocess.run([sys.executable, "-m", "groundstation", "run", "--http", "0.0.0.0:0",
                        "--mqtt", "embedded://127.0.0.1:0", "--viser", "127.0.0.1:0",
                        "--mavlink", "udpin:127.0.0.1:0", "--leader", "127.0.0.1:0",
                        "--licas-feedback", "127.0.0.1:0"],
                       capture_output=True, text=True, timeout=60, env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 2, r.stderr
    assert "token" in r.stderr


def test_version(capsys):
    from groundstation import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"groundstation {__version__}"


def test_run_help_has_an_example_and_real_metavars(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--help"])
    out = capsys.readouterr().out
    assert "examples:" in out and "groundstation run --mavlink /dev/ttyACM0,115200" in out
    assert "--http HOST:PORT" in out and "--mqtt URL" in out and "--mavlink URL" in out
    assert "--leader HOST:PORT" in out and "--token-file FILE" in out


@pytest.mark.slow
def test_run_prints_where_everything_is_and_docs_need_no_internet(tmp_path):
    """`groundstation run` says where the dashboard, 3D view and API are; `/docs` and its
    Swagger UI assets come from the ground station itself, not a CDN."""
    import os
    import signal
    import socket
    import urllib.request

    from tests import ROOT
    from tests.brokers import free_port

    def udp() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])

    http, viser = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "groundstation", "run", "--http", f"127.0.0.1:{http}",
         "--viser", f"127.0.0.1:{viser}", "--mqtt", f"embedded://127.0.0.1:{free_port()}",
         "--mavlink", f"udpin:127.0.0.1:{udp()}", "--leader", f"127.0.0.1:{udp()}",
         "--licas-feedback", f"127.0.0.1:{udp()}", "--licas", f"127.0.0.1:{udp()}",
         "--licas-keepalive", f"127.0.0.1:{udp()}"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1"))
    try:
        assert proc.stdout is not None
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("Ctrl-C"):
                break
        text = "".join(lines)
        assert f"dashboard  http://127.0.0.1:{http}/" in text, text
        assert f"3D view    http://127.0.0.1:{viser}/" in text, text
        assert f"API        http://127.0.0.1:{http}/docs" in text, text
        with urllib.request.urlopen(f"http://127.0.0.1:{http}/docs", timeout=10) as r:
            page = r.read().decode()
        assert "/docs/assets/swagger-ui-bundle.js" in page and "cdn" not in page.lower()
        for name in ("swagger-ui-bundle.js", "swagger-ui.css"):
            with urllib.request.urlopen(f"http://127.0.0.1:{http}/docs/assets/{name}", timeout=10) as r:
                assert r.status == 200 and len(r.read()) > 10_000
        with urllib.request.urlopen(f"http://127.0.0.1:{http}/openapi.json", timeout=10) as r:
            assert "/api/state" in r.read().decode()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0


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
        assert logging.getLogger("groundstation.devices.mqtt").getEffectiveLevel() == (ours or root)
        assert logging.getLogger().level == root
    finally:
        configure_logging(0)
