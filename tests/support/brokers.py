"""MQTT broker fixtures for any test: the embedded amqtt broker and a real mosquitto.

Use `mqtt_broker` to run a test against BOTH (it is parametrized), or `embedded_broker` /
`mosquitto_broker` for one. Each yields a `BrokerHandle` with `url` (`mqtt://127.0.0.1:PORT`,
an ephemeral port), `stop()` and `start()` (same port, for "broker killed and restarted"
tests). mosquitto runs from a config in a tmp dir owned by the `mosquitto` user (it drops
privileges to it when started as root) and is stopped by its pid; without the binary the
mosquitto variants skip with the reason.
"""

from __future__ import annotations

import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from groundstation.devices.mqtt import EmbeddedBroker
from tests.support.ports import free_port

MOSQUITTO = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if os.path.exists("/usr/sbin/mosquitto") else None)

__all__ = ["BrokerHandle", "EmbeddedHandle", "MosquittoHandle", "free_port", "embedded_broker",
           "mosquitto_broker", "mqtt_broker", "mosquitto_auth_broker", "MOSQUITTO"]


def _wait_listening(port: int, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.02)
    raise RuntimeError(f"broker did not listen on 127.0.0.1:{port} within {timeout_s} s")


class BrokerHandle:
    """A broker a test can stop and start again on the same port."""

    kind = "?"
    host = "127.0.0.1"
    port = 0
    username: str | None = None
    password: str | None = None

    @property
    def url(self) -> str:
        auth = f"{self.username}:{self.password}@" if self.username else ""
        return f"mqtt://{auth}{self.host}:{self.port}"

    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def cleanup(self) -> None:
        self.stop()


class EmbeddedHandle(BrokerHandle):
    kind = "embedded"

    def __init__(self) -> None:
        self._broker: EmbeddedBroker | None = None

    def start(self) -> None:
        b = EmbeddedBroker(self.host, self.port)
        b.start()
        self._broker = b
        self.port = b.port

    def stop(self) -> None:
        if self._broker is not None:
            self._broker.stop()
            self._broker = None


class MosquittoHandle(BrokerHandle):
    kind = "mosquitto"

    def __init__(self, passwords: dict[str, str] | None = None) -> None:
        if MOSQUITTO is None:
            pytest.skip("mosquitto is not installed (apt-get install mosquitto)")
        # not under pytest's tmp_path: its parents are private to root, and mosquitto (which
        # drops to its own user) could not reach its files there
        self.dir = Path(tempfile.mkdtemp(prefix="gs-mosquitto-"))
        self.port = free_port()
        self.proc: subprocess.Popen[bytes] | None = None
        lines = [f"listener {self.port} 127.0.0.1",
                 "persistence false", "set_tcp_nodelay true",  # as docs/mqtt.md advises
                 f"log_dest file {self.dir / 'mosquitto.log'}",
                 "log_type error", "log_type warning"]
        if passwords:
            pw = self.dir / "passwd"
            pw.write_text("")
            for user, secret in passwords.items():
                subprocess.run(["mosquitto_passwd", "-b", str(pw), user, secret], check=True,
                               capture_output=True)
            lines += ["allow_anonymous false", f"password_file {pw}"]
            self.username, self.password = next(iter(passwords.items()))
        else:
            lines.append("allow_anonymous true")
        self.conf = self.dir / "mosquitto.conf"
        self.conf.write_text("\n".join(lines) + "\n")
        if os.geteuid() == 0:
            # started as root mosquitto drops to the mosquitto user: it must own its files
            try:
                u = pwd.getpwnam("mosquitto")
                for p in [self.dir, *self.dir.iterdir()]:
                    os.chown(p, u.pw_uid, u.pw_gid)
                os.chmod(self.dir, 0o755)
                if passwords:
                    os.chmod(self.dir / "passwd", 0o600)
            except KeyError:
                pass

    def start(self) -> None:
        self.proc = subprocess.Popen([MOSQUITTO, "-c", str(self.conf)],  # type: ignore[list-item]
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            _wait_listening(self.port)
        except RuntimeError:
            err = b""
            if self.proc.poll() is not None and self.proc.stderr is not None:
                err = self.proc.stderr.read()
            self.stop()
            raise RuntimeError(f"mosquitto did not start: {err.decode(errors='replace')}") from None

    def stop(self) -> None:
        p = self.proc
        if p is not None and p.poll() is None:
            p.terminate()  # by its pid: never by name, other engineers run their own
            try:
                p.wait(3.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(3.0)
        self.proc = None

    def cleanup(self) -> None:
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def embedded_broker() -> Iterator[BrokerHandle]:
    h = EmbeddedHandle()
    try:
        h.start()
        yield h
    finally:
        h.cleanup()


@pytest.fixture
def mosquitto_broker() -> Iterator[BrokerHandle]:
    h = MosquittoHandle()
    try:
        h.start()
        yield h
    finally:
        h.cleanup()


@pytest.fixture
def mosquitto_auth_broker() -> Iterator[BrokerHandle]:
    """mosquitto with a password file: user `gs`, password `s3cret-pw` (anonymous refused)."""
    h = MosquittoHandle(passwords={"gs": "s3cret-pw"})
    try:
        h.start()
        yield h
    finally:
        h.cleanup()


@pytest.fixture(params=["embedded", pytest.param("mosquitto", marks=pytest.mark.mosquitto)])
def mqtt_broker(request: pytest.FixtureRequest) -> Iterator[BrokerHandle]:
    """Every test using it runs twice: against the embedded broker and a real mosquitto."""
    h: BrokerHandle = EmbeddedHandle() if request.param == "embedded" else MosquittoHandle()
    try:
        h.start()
        yield h
    finally:
        h.cleanup()
