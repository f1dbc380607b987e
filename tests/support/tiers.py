"""The `slow` tier's guard (hooks re-exported by tests/conftest.py).

A test that starts `groundstation run`/`demo`/`sim`, SITL, RabbitMQ, Chromium (Playwright's
driver) or pip belongs to the `slow` tier (pyproject.toml's markers). Every child process goes
through subprocess.Popen (asyncio's too): one that is slow, started by a test without the
marker, is a warning in the summary, and a failure under `./scripts/test --fast`
(GS_TEST_TIER=fast), where the test would break the tier's time budget.
"""

from __future__ import annotations

import os as _os
import subprocess as _subprocess
import warnings as _warnings
from pathlib import PurePath as _PurePath
from typing import Any as _Any

import pytest as _pytest

_current: list[_pytest.Item] = []
_real_popen_init = _subprocess.Popen.__init__

# tests/teleop/* (engineer C's files) start `groundstation run` per test: marked from here
_SLOW_FILES = ("tests/teleop/test_teleop_process.py", "tests/teleop/test_relay_process.py")


def _slow_kind(args: _Any) -> str | None:
    """What slow thing `args` (Popen's first argument) starts, or None."""
    if isinstance(args, str | bytes | _os.PathLike):
        argv = [_os.fsdecode(args)]
    else:
        argv = [_os.fsdecode(a) for a in args]
    names = [_PurePath(a).name for a in argv]
    for i, a in enumerate(argv):
        if a == "groundstation" or names[i] == "groundstation" and i == 0:
            rest = [x for x in argv[i + 1:] if not x.startswith("-")]
            if rest and rest[0] in ("run", "demo", "sim"):
                return f"groundstation {rest[0]}"
    if any(n == "arducopter" or n.startswith("arducopter") for n in names):
        return "ArduCopter SITL"
    if any("rabbitmq" in a for a in argv):
        return "RabbitMQ"
    if any("chromium" in n or n == "run-driver" for n in names) or "run-driver" in argv:
        return "Chromium (Playwright)"
    if any(n.startswith(("mavproxy", "mavsdk_server")) for n in names):
        return "a real peer (MAVProxy, mavsdk_server)"
    if "pip" in names or ("-m" in argv and argv[argv.index("-m") + 1:argv.index("-m") + 2] == ["pip"]):
        return "pip"
    return None


def _guarded_popen_init(self: _Any, args: _Any, *a: _Any, **kw: _Any) -> None:
    if _current:
        item = _current[-1]
        kind = _slow_kind(args)
        if kind is not None and item.get_closest_marker("slow") is None:
            msg = (f"{item.nodeid} starts {kind} but is not marked @pytest.mark.slow "
                   f"(pyproject.toml's markers)")
            if _os.environ.get("GS_TEST_TIER") == "fast":
                _pytest.fail(msg, pytrace=False)
            _warnings.warn(msg, _pytest.PytestWarning, stacklevel=2)
    _real_popen_init(self, args, *a, **kw)


_subprocess.Popen.__init__ = _guarded_popen_init  # type: ignore[method-assign]


# pytest-xdist (`--dist loadgroup`): the files that load both cores (floods, fuzzers, the API
# fuzzer, the parallel example flights) share one group, so no two of them run at once; each
# takes a worker while the other worker runs the rest.
_CPU_GROUP = "cpu-bound"
_CPU_FILES = ("tests/e2e/test_floods.py", "tests/e2e/test_mqtt_fuzz.py", "tests/api/test_schemathesis.py",
              "tests/e2e/test_examples.py")


def _module_scoped(item: _pytest.Item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope in ("module", "package", "class")
               for defs in info.name2fixturedefs.values())


def pytest_collection_modifyitems(config: _pytest.Config, items: list[_pytest.Item]) -> None:
    for item in items:
        path = item.nodeid.split("::")[0]
        if path in _SLOW_FILES:
            item.add_marker(_pytest.mark.slow)
        if item.get_closest_marker("xdist_group") is not None:
            continue
        if path in _CPU_FILES:
            item.add_marker(_pytest.mark.xdist_group(_CPU_GROUP))
        elif _module_scoped(item):
            # a module's shared fixture (one ground station, one demo, one wheel) is set up once,
            # in one worker: its tests go together
            item.add_marker(_pytest.mark.xdist_group(path))


@_pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: _pytest.Item, nextitem: _pytest.Item | None) -> _Any:
    _current.append(item)
    try:
        return (yield)
    finally:
        _current.pop()


def pytest_xdist_auto_num_workers(config: _pytest.Config) -> int:
    """`-n auto`: one worker per core. A third worker on the 2-core machine finished the suite
    a few minutes sooner (most of it waits on real-time peers), but the simulators flying the
    example missions then fell behind real time now and then (a 7.8 s VSL transition measured
    at 24 s): a suite that fails on load is worse than a slower one. `GS_TEST_WORKERS`
    (scripts/test) sets the number instead."""
    return _os.cpu_count() or 1

