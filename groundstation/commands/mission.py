"""Run a mission script against a ground station: `groundstation mission run SCRIPT.py`.

A mission is a Python file with `async def main(gs)`; `gs` is a connected
`groundstation.client.Client`. The runner prints each `await gs.phase("name")` with a
timestamp, prints what `main` returns (its report), and exits 0 on success. On an exception or
Ctrl-C it leaves the aircraft safe before exiting: teleoperation disabled and the vehicle back
in position hold (LOITER), and it says whether that worked.

Exit codes: 0 done; 1 the mission failed (the reason is printed); 2 the script cannot be
loaded; 3 no ground station at --url; 130 interrupted (Ctrl-C / SIGTERM).

Example mission::

    async def main(gs):
        await gs.phase("stiffen")
        await gs.vsl.set("rigid")
        return {"sigma": await gs.vsl.sigma()}
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import inspect
import json
import signal
import sys
import time
import traceback
from pathlib import Path
from types import ModuleType
from typing import Any

HELP = "run a mission script (async def main(gs)) against a ground station"

EXIT_OK, EXIT_FAILED, EXIT_SCRIPT, EXIT_NO_STATION, EXIT_INTERRUPTED = 0, 1, 2, 3, 130


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    r = sub.add_parser("run", help="run SCRIPT.py's async main(gs)", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("script", metavar="SCRIPT.py", help="the mission file")
    r.add_argument("--url", default="http://127.0.0.1:8000",
                   help="the ground station's HTTP API (default http://127.0.0.1:8000)")
    r.add_argument("--token-file", default=None, metavar="FILE",
                   help="file holding the API bearer token (or set GROUNDSTATION_TOKEN)")
    r.add_argument("--no-safe-abort", action="store_true",
                   help="on failure, do not disable teleop and switch to LOITER (bench tests)")
    r.add_argument("--safe-mode", default="LOITER", metavar="MODE",
                   help="the position-hold mode a failed mission leaves the vehicle in (default LOITER)")


def _say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", flush=True)


def load_script(path: str) -> ModuleType:
    """Import a mission file; ValueError with the reason if it has no `async def main(gs)`.

    Args:
        path: the .py file.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"no such mission file: {path}")
    spec = importlib.util.spec_from_file_location(f"mission_{p.stem}", p)
    if spec is None or spec.loader is None:
        raise ValueError(f"{path} is not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    sys.path.insert(0, str(p.resolve().parent))  # a mission may import its neighbours
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        raise ValueError(f"{path} failed to load: {type(exc).__name__}: {exc}") from exc
    main = getattr(module, "main", None)
    if main is None or not inspect.iscoroutinefunction(main):
        raise ValueError(f"{path} has no `async def main(gs)`")
    return module


async def make_safe(gs: Any, safe_mode: str = "LOITER") -> list[str]:
    """Teleop off, vehicle to position hold; returns a line per action saying how it went.

    Args:
        gs: a connected client.
        safe_mode: the flight mode to leave the vehicle in.
    """
    from groundstation.client import GroundStationError

    report = []
    for what, coro in (("teleop disabled", gs.teleop.disable()),
                       (f"vehicle in {safe_mode}", gs.vehicle.set_mode(safe_mode, timeout=5.0))):
        try:
            await asyncio.wait_for(coro, 8.0)
            report.append(f"ok: {what}")
        except (GroundStationError, TimeoutError) as exc:
            report.append(f"FAILED: {what}: {exc or type(exc).__name__}")
    return report


def _report(value: Any) -> None:
    if value is None:
        return
    if isinstance(value, dict | list):
        print(json.dumps(value, indent=2, default=str), flush=True)
    else:
        print(value, flush=True)


async def run_mission(script: str, url: str, token: str | None, safe_abort: bool = True,
                      safe_mode: str = "LOITER") -> int:
    """Load and run a mission; the exit code.

    Args:
        script: the mission file.
        url: the ground station's base URL.
        token: the bearer token, or None.
        safe_abort: make the aircraft safe after a failure or interruption.
        safe_mode: the mode for that.
    """
    from groundstation.client import GroundStationError, LinkLost, connect

    try:
        module = load_script(script)
    except ValueError as exc:
        _say(f"mission: {exc}")
        return EXIT_SCRIPT
    name = Path(script).name
    task = asyncio.current_task()
    loop = asyncio.get_running_loop()
    interrupted: list[str] = []

    def on_signal(signame: str) -> None:
        if not interrupted and task is not None:
            interrupted.append(signame)
            task.cancel()

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, on_signal, sig.name)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        async with connect(url, token) as gs:
            _say(f"mission {name}: connected to {url}")
            code, why = EXIT_OK, ""
            try:
                result = await module.main(gs)
            except asyncio.CancelledError:
                code, why = EXIT_INTERRUPTED, f"interrupted ({interrupted[0] if interrupted else 'cancelled'})"
                # Clear the cancellation so the safe-abort requests can still run.
                while task is not None and task.uncancel() > 0:
                    pass
            except GroundStationError as exc:
                code, why = EXIT_FAILED, f"{type(exc).__name__}: {exc}"
            except Exception as exc:
                code, why = EXIT_FAILED, f"{type(exc).__name__}: {exc}"
                traceback.print_exc()
            if code == EXIT_OK:
                _report(result)
                _say(f"mission {name}: done in {gs.elapsed_s():.1f} s")
                return EXIT_OK
            _say(f"mission {name}: ABORTED after {gs.elapsed_s():.1f} s: {why}")
            if safe_abort:
                _say("making the aircraft safe: teleop off, vehicle to " + safe_mode)
                for line in await make_safe(gs, safe_mode):
                    _say("  " + line)
            else:
                _say("safe abort skipped (--no-safe-abort): the aircraft is as the mission left it")
            return code
    except LinkLost as exc:
        _say(f"mission {name}: no ground station: {exc}")
        return EXIT_NO_STATION
    except asyncio.CancelledError:
        _say(f"mission {name}: interrupted before it started")
        return EXIT_INTERRUPTED


def _token(args: argparse.Namespace) -> str | None:
    if not args.token_file:
        return None
    try:
        return Path(args.token_file).read_text(encoding="utf-8").strip() or None
    except OSError as exc:
        raise SystemExit(f"mission: cannot read --token-file {args.token_file}: {exc.strerror}") from None


def main(args: argparse.Namespace) -> int:
    import logging

    # httpx logs every request at INFO (20 a second from a sampler): keep the mission's own lines readable.
    logging.getLogger("httpx").setLevel(logging.WARNING)
    return asyncio.run(run_mission(args.script, args.url, _token(args), not args.no_safe_abort,
                                   args.safe_mode))


if __name__ == "__main__":  # `python -m groundstation.commands.mission run SCRIPT.py`
    parser = argparse.ArgumentParser(prog="groundstation mission", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    sys.exit(main(parser.parse_args()))
