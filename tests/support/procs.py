"""Launchers for the product's processes, talking to it only through its public ports.

- `Ports`: every endpoint `run`/`sim`/`demo` needs, each a port no other test process holds.
- `Process`: a child with its output in a file (an unread `stdout=PIPE` blocks the child once
  64 KiB of log fill it), stopped by its pid only (SIGINT, then SIGKILL).
- `GsProcess`: `groundstation run` on `Ports` (killable with -9 and restartable on the same
  ports); `SimProcess`: `groundstation sim` flying to those ports; `DemoProcess`:
  `groundstation demo` (simulator + ground station + embedded broker in one process).
- `http`: one JSON request with urllib (no client library state between calls).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests import ROOT
from tests.support.ports import free_tcp_port, free_udp_port
from tests.support.waiting import wait_for

__all__ = ["Ports", "Process", "GsProcess", "SimProcess", "DemoProcess", "http", "env", "sim_args",
           "run_args"]

free_port = free_tcp_port


def http(method: str, url: str, body: Any = None, timeout: float = 10.0,
         headers: dict[str, str] | None = None) -> tuple[int, Any]:
    data = None if body is None else (body if isinstance(body, bytes) else json.dumps(body).encode())
    req = urllib.request.Request(url, data=data, method=method,
                                 headers={"content-type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            raw = r.read()
            return r.status, (json.loads(raw) if raw else None)
    except urllib.error.HTTPError as e:
        raw = e.read()
        try:
            return e.code, json.loads(raw)
        except ValueError:
            return e.code, raw.decode(errors="replace")


def env() -> dict[str, str]:
    e = dict(os.environ, PYTHONUNBUFFERED="1")
    e["PYTHONPATH"] = str(ROOT) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e.pop("GROUNDSTATION_TOKEN", None)
    return e


@dataclass
class Ports:
    mav: int = field(default_factory=free_udp_port)
    leader: int = field(default_factory=free_udp_port)
    licas: int = field(default_factory=free_udp_port)
    fb: int = field(default_factory=free_udp_port)
    ka: int = field(default_factory=free_udp_port)
    http: int = field(default_factory=free_port)
    viser: int = field(default_factory=free_port)
    mqtt: int = field(default_factory=free_port)


class Process:
    """A child process with its output in a file; stopped by its pid only."""

    def __init__(self, args: list[str], log: Path, cwd: Path | None = None) -> None:
        self.args = args
        self.log = log
        self.cwd = cwd or ROOT
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> Process:
        fh = open(self.log, "ab")  # noqa: SIM115 - the child owns it
        self.proc = subprocess.Popen(self.args, env=env(), stdout=fh, stderr=subprocess.STDOUT,
                                     cwd=self.cwd)
        fh.close()
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill9(self) -> None:
        assert self.proc is not None
        os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout_s: float = 10.0) -> int | None:
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def output(self) -> str:
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""


class GsProcess(Process):
    """`groundstation run` on the ports `p`; `mqtt` defaults to its own embedded broker."""

    def __init__(self, p: Ports, tmp: Path, mqtt: str | None = None, vehicle: str = "flt",
                 extra: list[str] | None = None, config: str | None = None,
                 mavlink: str | None = None, log: str = "gs.log", cwd: Path | None = None) -> None:
        args = [sys.executable, "-m", "groundstation", "run",
                "--mavlink", mavlink or f"udpin:127.0.0.1:{p.mav}", "--leader", f"127.0.0.1:{p.leader}",
                "--licas", f"127.0.0.1:{p.licas}", "--licas-feedback", f"127.0.0.1:{p.fb}",
                "--licas-keepalive", f"127.0.0.1:{p.ka}",
                "--mqtt", mqtt or f"embedded://127.0.0.1:{p.mqtt}",
                "--http", f"127.0.0.1:{p.http}", "--viser", f"127.0.0.1:{p.viser}",
                "--vehicle", vehicle, *(extra or [])]
        if config is not None:
            cfg = tmp / "gs.toml"
            cfg.write_text(config)
            args += ["--config", str(cfg)]
        super().__init__(args, tmp / log, cwd)
        self.p = p
        self.base = f"http://127.0.0.1:{p.http}"

    def start(self, timeout_s: float = 60.0) -> GsProcess:
        super().start()
        try:
            wait_for(lambda: self.state(), timeout_s, "the ground station's API")
        except AssertionError:
            raise AssertionError(f"ground station did not come up:\n{self.output()[-3000:]}") from None
        return self

    def state(self) -> dict[str, Any]:
        if not self.alive():
            raise AssertionError(f"the ground station died:\n{self.output()[-3000:]}")
        code, s = http("GET", self.base + "/api/state", timeout=5)
        assert code == 200, (code, s)
        return s  # type: ignore[no-any-return]

    def post(self, path: str, body: Any = None, timeout: float = 15.0) -> tuple[int, Any]:
        return http("POST", self.base + path, {} if body is None else body, timeout=timeout)

    def get(self, path: str) -> tuple[int, Any]:
        return http("GET", self.base + path)


def sim_args(p: Ports, mqtt: str, vehicle: str = "flt", extra: list[str] | None = None) -> list[str]:
    return [sys.executable, "-m", "groundstation", "sim", "--vehicle", vehicle,
            "--mavlink", f"udpout:127.0.0.1:{p.mav}", "--leader", f"127.0.0.1:{p.leader}",
            "--licas", f"127.0.0.1:{p.licas}", "--licas-feedback", f"127.0.0.1:{p.fb}",
            "--licas-keepalive", f"127.0.0.1:{p.ka}", "--mqtt", mqtt,
            "--no-mocap-noise", "--no-mocap-dropouts", *(extra or [])]


def run_args(p: Ports, mqtt: str | None = None, vehicle: str = "flt",
             extra: list[str] | None = None, command: str = "run") -> list[str]:
    """`groundstation run` (or `demo`: the same endpoints) on the ports `p`."""
    return [sys.executable, "-m", "groundstation", command,
            "--mavlink", f"udpin:127.0.0.1:{p.mav}", "--leader", f"127.0.0.1:{p.leader}",
            "--licas", f"127.0.0.1:{p.licas}", "--licas-feedback", f"127.0.0.1:{p.fb}",
            "--licas-keepalive", f"127.0.0.1:{p.ka}",
            "--mqtt", mqtt or f"embedded://127.0.0.1:{p.mqtt}",
            "--http", f"127.0.0.1:{p.http}", "--viser", f"127.0.0.1:{p.viser}",
            "--vehicle", vehicle, *(extra or [])]


class SimProcess(Process):
    """`groundstation sim` flying to the ports `p` (a ground station's `--mavlink udpin`)."""

    def __init__(self, p: Ports, tmp: Path, mqtt: str, vehicle: str = "flt",
                 extra: list[str] | None = None, log: str = "sim.log", cwd: Path | None = None) -> None:
        super().__init__(sim_args(p, mqtt, vehicle, extra), tmp / log, cwd)
        self.p = p


class DemoProcess(Process):
    """`groundstation demo` on the ports `p`, its recordings in `cwd` (default `tmp`).

    `start()` waits until the vehicle is connected with a position and the VSL reports sigma.
    """

    def __init__(self, p: Ports, tmp: Path, vehicle: str = "demo", extra: list[str] | None = None,
                 log: str = "demo.log", cwd: Path | None = None,
                 environ: dict[str, str] | None = None) -> None:
        super().__init__(run_args(p, None, vehicle, extra, command="demo"), tmp / log, cwd or tmp)
        self.p = p
        self.base = f"http://127.0.0.1:{p.http}"
        self.environ = environ or {}

    def start(self, timeout_s: float = 90.0) -> DemoProcess:
        fh = open(self.log, "ab")  # noqa: SIM115 - the child owns it
        self.proc = subprocess.Popen(self.args, env={**env(), **self.environ}, stdout=fh,
                                     stderr=subprocess.STDOUT, cwd=self.cwd)
        fh.close()

        def up() -> dict[str, Any] | None:
            s = self.state()
            ok = (s["vehicle"]["connected"] and s["vehicle"]["position"] is not None
                  and s["vsl"]["sigma"] is not None)
            return s if ok else None

        try:
            wait_for(up, timeout_s, "the demo's vehicle and VSL")
        except AssertionError as exc:
            raise AssertionError(f"the demo did not come up ({exc}):\n{self.output()[-3000:]}") from None
        return self

    def state(self) -> dict[str, Any]:
        if not self.alive():
            raise AssertionError(f"the demo died:\n{self.output()[-3000:]}")
        code, s = http("GET", self.base + "/api/state", timeout=5)
        assert code == 200, (code, s)
        return s  # type: ignore[no-any-return]

    def post(self, path: str, body: Any = None, timeout: float = 15.0) -> tuple[int, Any]:
        return http("POST", self.base + path, {} if body is None else body, timeout=timeout)

    def get(self, path: str) -> tuple[int, Any]:
        return http("GET", self.base + path)
