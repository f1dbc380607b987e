"""`groundstation mission run`: exit codes and the safe abort, as a real subprocess, against the
real services: `groundstation run` and `groundstation sim` (aircraft, VSL node, LiCAS, leader)
as two processes, so a mission sees real transitions, real refusals and real state."""

from __future__ import annotations

import asyncio
import importlib
import json
import os
import signal
import socket
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import pytest

from groundstation.report.report import LogReader
from tests import ROOT
from tests.e2e.harness import GsProcess, Ports, Process, sim_args, wait_until


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[GsProcess, Path]]:
    """One ground station and one simulated aircraft for the module (the tests run in order and
    each leaves the aircraft hovering, teleop disabled)."""
    tmp = tmp_path_factory.mktemp("mission")
    p = Ports()
    rec = tmp / "missions.mcap"
    gs = GsProcess(p, tmp, vehicle="msn", extra=["--record", str(rec)]).start()
    sim = Process(sim_args(p, f"mqtt://127.0.0.1:{p.mqtt}", "msn"), tmp / "sim.log").start()
    try:
        wait_until(lambda: (s := gs.state())["vehicle"]["connected"] and all(
            s["links"][k]["up"] for k in ("vsl", "licas", "leader")), 120, "aircraft, VSL, LiCAS and leader")
        yield gs, rec
    finally:
        sim.stop()
        gs.stop()


def markers(rec: Path) -> list[str]:
    # the recording is still being written: read up to where the writer is
    return [json.loads(r.data)["text"] for r in LogReader(rec, salvage=True).messages() if r.topic == "marker"]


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
    await asyncio.wait_for(pump(), 90)
    return await asyncio.wait_for(proc.wait(), 10), "".join(out)


OK = """
async def main(gs):
    await gs.phase("stiffen")
    await gs.vsl.set("rigid", timeout=30)
    sigma = round(await gs.vsl.sigma(), 2)
    await gs.phase("done")
    await gs.vsl.set("flexible", timeout=30)  # as the next test expects it
    return {"sigma": sigma}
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
    await gs.vehicle.set_mode("AUTO")  # the autopilot has no mission: it refuses
"""

HANGS = """
import asyncio
async def main(gs):
    await gs.teleop.enable()
    await gs.vehicle.set_mode("GUIDED")
    print("READY", flush=True)
    await asyncio.sleep(60)
"""


@pytest.mark.slow
async def test_success_prints_phases_and_report(tmp_path: Path, live: tuple[GsProcess, Path]) -> None:
    gs, rec = live
    code, out = await run("run", write(tmp_path, "ok.py", OK), "--url", gs.base)
    assert code == 0, out
    assert "phase: stiffen" in out and "phase: done" in out
    sigma = float(out.split('"sigma":')[1].split()[0].strip(","))
    assert sigma >= 0.9, out  # measured, after the real transition
    assert "done in" in out
    wait_until(lambda: {"phase: stiffen", "phase: done"} <= set(markers(rec)), 30, "the markers recorded")


@pytest.mark.slow
async def test_exception_leaves_the_aircraft_safe(tmp_path: Path, live: tuple[GsProcess, Path]) -> None:
    gs, _ = live
    code, out = await run("run", write(tmp_path, "fails.py", FAILS), "--url", gs.base)
    assert code == 1, out
    assert "ABORTED" in out and "RuntimeError: gripper jammed" in out
    assert "ok: teleop disabled" in out and "ok: vehicle in LOITER" in out
    s = gs.state()
    assert s["teleop"]["state"] == "disabled"
    wait_until(lambda: gs.state()["vehicle"]["mode"] == "LOITER", 10, "LOITER in the heartbeat")


@pytest.mark.slow
async def test_refusal_exit_code_and_reason(tmp_path: Path, live: tuple[GsProcess, Path]) -> None:
    gs, _ = live
    code, out = await run("run", write(tmp_path, "refused.py", REFUSED), "--url", gs.base)
    assert code == 1 and "Refused" in out and "DENIED" in out, out


@pytest.mark.slow
async def test_ctrl_c_aborts_safely(tmp_path: Path, live: tuple[GsProcess, Path]) -> None:
    gs, _ = live
    code, out = await run("run", write(tmp_path, "hangs.py", HANGS), "--url", gs.base,
                          until="READY", send=signal.SIGINT)
    assert code == 130, out
    assert "interrupted (SIGINT)" in out and "ok: vehicle in LOITER" in out
    assert gs.state()["teleop"]["state"] == "disabled"
    wait_until(lambda: gs.state()["vehicle"]["mode"] == "LOITER", 10, "LOITER in the heartbeat")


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


@pytest.mark.slow
async def test_through_the_cli(tmp_path: Path, live: tuple[GsProcess, Path]) -> None:
    from groundstation.cli import COMMANDS

    for _, mod in COMMANDS:  # every command module imports (an ImportError fails the test)
        importlib.import_module(mod)
    gs, _ = live
    code, out = await run("mission", "run", write(tmp_path, "ok.py", OK), "--url", gs.base,
                          module="groundstation")
    assert code == 0, out
