"""`groundstation mission run`: exit codes and the safe abort, as a real subprocess."""

from __future__ import annotations

import asyncio
import importlib
import os
import signal
import socket
import sys
import textwrap
from pathlib import Path

from tests import ROOT
from tests.client.test_client import station  # the live stand-in ground station


def write(tmp: Path, name: str, body: str) -> str:
    p = tmp / name
    p.write_text(textwrap.dedent(body), encoding="utf-8")
    return str(p)


async def run(*argv: str, module: str = "groundstation.commands.mission",
              until: str | None = None, send: int | None = None) -> tuple[int, str]:
    """Run the runner; optionally send a signal once `until` appears on its stdout."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", module, *argv, cwd=ROOT, env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
    assert proc.stdout is not None
    out = []
    async def pump() -> None:
        assert proc.stdout is not None
        async for line in proc.stdout:
            text = line.decode(errors="replace")
            out.append(text)
            if until is not None and send is not None and until in text:
                proc.send_signal(send)
    await asyncio.wait_for(pump(), 30)
    return await asyncio.wait_for(proc.wait(), 10), "".join(out)


OK = """
async def main(gs):
    await gs.phase("stiffen")
    await gs.vsl.set("rigid", timeout=5)
    await gs.phase("done")
    return {"sigma": round(await gs.vsl.sigma(), 2)}
"""

FAILS = """
async def main(gs):
    await gs.phase("arms on")
    await gs.teleop.enable()
    await gs.vehicle.set_mode("GUIDED")
    raise RuntimeError("gripper jammed")
"""

REFUSED = """
async def main(gs):
    await gs.vehicle.arm()
"""

HANGS = """
import asyncio
async def main(gs):
    await gs.teleop.enable()
    await gs.vehicle.set_mode("GUIDED")
    print("READY", flush=True)
    await asyncio.sleep(60)
"""


async def test_success_prints_phases_and_report(tmp_path: Path) -> None:
    async with station() as (gs, fake, url):
        code, out = await run("run", write(tmp_path, "ok.py", OK), "--url", url)
    assert code == 0, out
    assert "phase: stiffen" in out and "phase: done" in out
    assert '"sigma": 1.0' in out and "done in" in out
    assert fake.markers == ["phase: stiffen", "phase: done"]


async def test_exception_leaves_the_aircraft_safe(tmp_path: Path) -> None:
    async with station() as (gs, fake, url):
        code, out = await run("run", write(tmp_path, "fails.py", FAILS), "--url", url)
        assert code == 1, out
        assert "ABORTED" in out and "RuntimeError: gripper jammed" in out
        assert "ok: teleop disabled" in out and "ok: vehicle in LOITER" in out
        assert fake.teleop == ["enable", "disable"] and fake.mode == "LOITER"


async def test_refusal_exit_code_and_reason(tmp_path: Path) -> None:
    async with station() as (gs, fake, url):
        fake.prearm_fail = "PreArm: Compass not calibrated"
        code, out = await run("run", write(tmp_path, "refused.py", REFUSED), "--url", url)
    assert code == 1 and "Refused" in out and "Compass not calibrated" in out


async def test_ctrl_c_aborts_safely(tmp_path: Path) -> None:
    async with station() as (gs, fake, url):
        code, out = await run("run", write(tmp_path, "hangs.py", HANGS), "--url", url,
                              until="READY", send=signal.SIGINT)
        assert code == 130, out
        assert "interrupted (SIGINT)" in out and "ok: vehicle in LOITER" in out
        assert fake.teleop[-1] == "disable" and fake.mode == "LOITER"


async def test_bad_script_and_no_station(tmp_path: Path) -> None:
    code, out = await run("run", write(tmp_path, "nomain.py", "def main(gs):\n    pass\n"))
    assert code == 2 and "no `async def main(gs)`" in out
    code, out = await run("run", str(tmp_path / "missing.py"))
    assert code == 2 and "no such mission file" in out
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, out = await run("run", write(tmp_path, "ok.py", OK), "--url", f"http://127.0.0.1:{port}")
    assert code == 3 and "no ground station" in out


async def test_through_the_cli(tmp_path: Path) -> None:
    from groundstation.cli import COMMANDS

    for _, mod in COMMANDS:  # every command module imports (an ImportError fails the test)
        importlib.import_module(mod)
    async with station() as (gs, fake, url):
        code, out = await run("mission", "run", write(tmp_path, "ok.py", OK), "--url", url,
                              module="groundstation")
    assert code == 0, out
