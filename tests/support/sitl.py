"""The ArduCopter SITL binary: `GROUNDSTATION_SITL` (the `arducopter` executable), else
`shared/sitl/arducopter` beside the repository or beside a folder above it (a git worktree).
The `copter.parm` beside the binary is its defaults when present.

`SITL_SKIP` is a module-level skip marker with the reason for the tests that need it;
`sitl_process` builds a `SitlProcess` on an instance number no other test process holds (the
instance fixes SITL's own ports, 5760 + 10 i, so two xdist workers must not share one).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tests import ROOT
from tests.support.ports import free_sitl_instance

__all__ = ["sitl_binary", "BINARY", "SITL_SKIP", "sitl_process", "free_sitl_instance"]


def sitl_binary() -> Path | None:
    """`GROUNDSTATION_SITL`, else `shared/sitl/arducopter` beside the repository (or beside a
    folder above it, for a git worktree); None when there is none."""
    env = os.environ.get("GROUNDSTATION_SITL")
    paths = [Path(env)] if env else [d / "shared" / "sitl" / "arducopter" for d in ROOT.parents]
    for path in paths:
        if path.is_file() and os.access(path, os.X_OK):
            return path
    return None


BINARY = sitl_binary()
SITL_SKIP = pytest.mark.skipif(BINARY is None, reason="no ArduCopter SITL binary (set GROUNDSTATION_SITL)")


def sitl_process(port: int, instance: int | None = None, speedup: float = 10, model: str = "quad",
                 defaults: tuple[Path, ...] | None = None, extra: tuple[str, ...] = ()):  # type: ignore[no-untyped-def]
    """A `SitlProcess` (not started) sending MAVLink to 127.0.0.1:`port`."""
    from groundstation.sim.sitl import SitlProcess

    if BINARY is None:
        pytest.skip("no ArduCopter SITL binary (set GROUNDSTATION_SITL)")
    if defaults is None:
        parm = BINARY.with_name("copter.parm")
        defaults = (parm,) if parm.is_file() else ()
    return SitlProcess(BINARY, free_sitl_instance() if instance is None else instance, port,
                       model=model, speedup=speedup, defaults=defaults, extra=extra)
