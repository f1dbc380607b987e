"""ArduPilot's ArduCopter SITL as a child process: the real autopilot, headless.

`SitlProcess` starts an `arducopter` binary (ArduPilot's firmware built for Linux, SITL board)
in a fresh working directory, with its MAVLink SERIAL0 sent to one UDP address (a ground
station listening with `udpin:`), and stops it by its pid (the helper kit's `start_process`/`stop_process`, devices/process.py). Every other port it opens is
`base + 10 * instance` (JSON physics on UDP 9002 + 10 * instance): give each one running at
the same time its own instance number.

- `model="quad"`: ArduPilot's own physics; `model="JSON:127.0.0.1"`: it waits for an external
  physics program (sim/sitl_backend.py) on `json_port(instance)`; its RC input comes on
  `rc_port(instance)`.
- `defaults`: parameter files, applied in order (ArduPilot takes a comma-separated list).
- `speedup`: runs its clock N times faster (its own physics); with JSON the physics sets the pace.

The binary is the user's: `groundstation sim --autopilot sitl --sitl PATH`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

from groundstation.devices.process import start_process, stop_process

JSON_BASE_PORT = 9002
RC_BASE_PORT = 5501


def json_port(instance: int) -> int:
    """The UDP port the JSON physics listens on (SITL sends its servo frames there)."""
    return JSON_BASE_PORT + 10 * instance


def rc_port(instance: int) -> int:
    """The UDP port SITL reads its RC input from (16 x uint16 PWM per datagram)."""
    return RC_BASE_PORT + 10 * instance


class SitlProcess:
    """One ArduCopter SITL process.

    Args:
        binary: path of the `arducopter` SITL executable.
        instance: SITL instance number (ports are offset by 10 x instance).
        mavlink_port: UDP port on 127.0.0.1 its SERIAL0 MAVLink is sent to.
        model: "quad" (built-in physics) or "JSON:127.0.0.1" (an external physics program).
        speedup: simulation speed-up factor.
        defaults: parameter files applied at boot, in order.
        extra: more arducopter flags.
    """

    def __init__(self, binary: str | os.PathLike[str], instance: int, mavlink_port: int,
                 model: str = "quad", speedup: float = 1.0,
                 defaults: Sequence[str | os.PathLike[str]] = (), extra: Sequence[str] = ()) -> None:
        self.binary = Path(binary)
        self.instance = int(instance)
        self.mavlink_port = int(mavlink_port)
        self.model = model
        self.speedup = speedup
        self.defaults = [Path(d) for d in defaults]
        self.extra = list(extra)
        self.proc: subprocess.Popen[bytes] | None = None
        self.workdir: Path | None = None
        self.log_path: Path | None = None

    def argv(self) -> list[str]:
        args = [str(self.binary), "--model", self.model, "-I", str(self.instance), "-w",
                "--sim-address", "127.0.0.1", "--serial0", f"udpclient:127.0.0.1:{self.mavlink_port}",
                "--speedup", f"{self.speedup:g}"]
        if self.defaults:
            args += ["--defaults", ",".join(str(d.resolve()) for d in self.defaults)]
        return args + self.extra

    def start(self) -> SitlProcess:
        if not os.access(self.binary, os.X_OK):
            raise FileNotFoundError(f"no executable ArduCopter SITL at {self.binary}")
        for d in self.defaults:
            if not d.is_file():
                raise FileNotFoundError(f"SITL parameter file {d} not found")
        self.workdir = Path(tempfile.mkdtemp(prefix=f"sitl-{self.instance}-"))
        self.log_path = self.workdir / "arducopter.log"
        with open(self.log_path, "wb") as log:
            self.proc = start_process(self.argv(), cwd=self.workdir, stdin=subprocess.DEVNULL,
                                      stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self, tail: int = 2000) -> str:
        """The end of its console output (for error messages)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_bytes()[-tail:].decode(errors="replace")

    def stop(self, timeout_s: float = 5.0) -> None:
        """SIGTERM it (it takes 1-3 s to exit), SIGKILL if it does not; remove its directory."""
        stop_process(self.proc, timeout_s)
        if self.workdir is not None:
            with contextlib.suppress(OSError):
                shutil.rmtree(self.workdir)

    def __enter__(self) -> SitlProcess:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
