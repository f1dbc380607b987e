"""Child processes that do not outlive the process that started them."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys


def die_with_parent() -> None:
    """Ask the kernel for SIGTERM when our parent dies (Linux PR_SET_PDEATHSIG; elsewhere nothing).

    Called in a child (as `subprocess.Popen(preexec_fn=die_with_parent)`, or first thing in it):
    a simulator, SITL or relay process then never stays behind a killed parent, holding its ports.
    The signal comes when the parent's *thread* that forked exits: fork from a long-lived one.
    """
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1


def spawn_module(module: str, args: list[str], pass_fds: tuple[int, ...] = (),
                 stdout: int | None = None) -> subprocess.Popen[bytes]:
    """Start `python -m module args...` with this source tree first on its path.

    The child imports the same code as this process (a source checkout or an installed
    package alike). Call it from a long-lived thread (see `die_with_parent`), which the event
    loop's thread is; it does not block (the fork and exec are quick, nothing is awaited).
    """
    # the folder holding the `groundstation` package (this file: groundstation/devices/process.py)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.Popen([sys.executable, "-m", module, *args], pass_fds=pass_fds, env=env, stdout=stdout)


def renice(delta: int, who: str) -> None:
    """Add `delta` to this process's niceness (negative: scheduled before the rest when woken).

    Needs the permission for a negative delta (root, or CAP_SYS_NICE); without it, a log line
    says so and the process runs at its parent's priority.
    """
    if not delta:
        return
    import logging

    try:
        os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, 0) + delta)
    except OSError as exc:
        logging.getLogger(__name__).info("%s: niceness %+d not applied (%s); running at the parent's priority",
                                         who, delta, exc.strerror)
