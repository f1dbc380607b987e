"""Child processes that do not outlive the process that started them."""

from __future__ import annotations

import contextlib
import signal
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
