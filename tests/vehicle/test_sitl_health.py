"""The top bar's health against the real ArduCopter SITL: the ground station's SET_MESSAGE_INTERVAL
requests for EKF_STATUS_REPORT and GPS_RAW_INT are accepted, and the EKF, GPS and sensor health
reach `/api/state`. Skipped (one line) when no SITL binary is found: `GROUNDSTATION_SITL` names
the `arducopter` binary (its `start` script beside it)."""

from __future__ import annotations

import asyncio
import os
import socket
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config
from tests import ROOT

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def _sitl() -> Path | None:
    env = os.environ.get("GROUNDSTATION_SITL")
    binary = Path(env) if env else ROOT.parent / "shared" / "sitl" / "arducopter"
    return binary if binary.is_file() and (binary.parent / "start").is_file() else None


def _free_instance() -> int:
    """A SITL instance number whose TCP ports (5760 + 10 i ..) are free here."""
    for i in range(41, 99):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", 5760 + 10 * i))
                return i
            except OSError:
                continue
    raise RuntimeError("no free SITL instance")


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_real_arducopter_ekf_gps_and_sensor_health_reach_the_state() -> None:
    sitl = _sitl()
    if sitl is None:
        pytest.skip("no ArduCopter SITL (set GROUNDSTATION_SITL to the arducopter binary)")
    port = _free_udp_port()
    gs = GroundStation(Config(mavlink=f"udpin:127.0.0.1:{port}", http="127.0.0.1:0",
                              sections={"battery": {"cells": 3}}),  # SITL's pack is a 3S
                       services=["groundstation.vehicle"])
    await gs.start()
    proc = await asyncio.create_subprocess_exec(
        str(sitl.parent / "start"), str(_free_instance()), str(port), "--speedup", "5",
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL)
    state: dict[str, Any] = {}
    try:
        deadline = time.monotonic() + 120
        async with httpx.AsyncClient() as c:
            while time.monotonic() < deadline:
                state = (await c.get(f"http://127.0.0.1:{gs.http_port}/api/state")).json()
                v = state["vehicle"]
                if v["ekf"] and v["ekf"]["healthy"] and v["gps"] and v["gps"]["fix_type"] >= 3 and v["sensors"]:
                    break
                assert proc.returncode is None, "SITL exited"
                await asyncio.sleep(0.5)
    finally:
        proc.terminate()  # our own child, by its handle
        try:
            await asyncio.wait_for(proc.wait(), 10)
        except TimeoutError:
            proc.kill()
            await proc.wait()
        await gs.stop()
    v = state["vehicle"]
    streams = state["mavlink"]["streams"]
    assert streams["EKF_STATUS_REPORT"] == "2 Hz" and streams["GPS_RAW_INT"] == "2 Hz", streams
    assert v["ekf"]["healthy"] and max(v["ekf"]["velocity_variance"], v["ekf"]["pos_horiz_variance"]) < 0.5
    assert v["gps"]["fix_type"] >= 3 and v["gps"]["satellites"] >= 6
    assert v["sensors"]["present"] and v["sensors"]["unhealthy"] == [], v["sensors"]
    assert state["battery"]["level"] == "ok"  # 12.6 V on 3 cells
