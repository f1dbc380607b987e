"""Replay: the recorded topics come back on the bus in order and at their timing; pause, seek
and speed through the HTTP API; link states and alarms from the log."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core import messages as m
from groundstation.core.config import Config
from groundstation.recording.recorder import LogWriter
from groundstation.replay import attach
from groundstation.replay.service import LoadedLog, Replayer, ReplaySettings, from_dict
from tests import ROOT

T0 = 1_765_000_000.0


def write_log(path: Path) -> list[tuple[float, str, float]]:
    """1 s of flight: attitude at 50 Hz, link health at 10 Hz, VSL at 20 Hz, one alarm.
    Returns (offset s, topic, msg.t) in recording order."""
    out = []
    with LogWriter(path) as w:
        for k in range(101):
            dt = k * 0.01
            t = T0 + dt
            ns = int(round(t * 1e9))
            if k % 2 == 0:
                w.write("vehicle/attitude", m.Attitude(t, 0.001 * k, 0.0, 0.5, 0.0, 0.0, 0.0), ns)
                out.append((dt, "vehicle/attitude", t))
            if k % 10 == 0:
                w.write("link/mavlink", m.LinkHealth(t, "mavlink", True, 0.02, 50.0, k), ns)
                out.append((dt, "link/mavlink", t))
            if k % 5 == 0:
                w.write("vsl/state", m.VslState(t, 1.0, k / 100, k, 4000, 25.0, True, None, "c1"), ns)
                out.append((dt, "vsl/state", t))
            if k == 30:
                w.write("alarm", m.Alarm(t, "vsl.fault", "warning", "vsl", "motor stalled"), ns)
                out.append((dt, "alarm", t))
    return out


async def _until(cond, timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.005)


async def _station(path: Path, **settings) -> tuple[GroundStation, Replayer]:
    gs = GroundStation(Config(http="127.0.0.1:0"), services=[])
    rep = attach(gs, ReplaySettings(file=str(path), **settings), LoadedLog(str(path)))
    await gs.start()
    return gs, rep


async def test_replays_topics_in_order_at_their_timing(tmp_path):
    path = tmp_path / "f.mcap"
    expected = write_log(path)
    speed = 2.0
    gs, rep = await _station(path, speed=speed)
    got: list[tuple[float, str, float]] = []
    alarms: list[m.Alarm] = []
    gs.bus.listen(("vehicle/*", "link/*", "vsl/*"), lambda tp, msg: got.append((time.monotonic(), tp, msg.t)))
    gs.bus.listen("alarm", lambda tp, msg: alarms.append(msg))
    try:
        gs.supervisor.start("replay", rep.run, restart=False)
        await _until(lambda: rep.status()["state"] == "ended")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            state = (await c.get("/api/state")).json()
    finally:
        await gs.stop()
    want = [(tp, t) for _, tp, t in expected if tp != "alarm"]
    assert [(tp, t) for _, tp, t in got] == want
    # timing: each message at its recorded offset / speed, within scheduling jitter
    first = got[0][0]
    lateness = [(g - first) - dt / speed for (g, _, _), (dt, _, _) in
                zip(got, [e for e in expected if e[1] != "alarm"], strict=True)]
    # never early (a message before its time is a scheduling bug whatever the load); late only
    # by this shared machine's load. 1 s of log at x2: not all at once, not in real time.
    assert min(lateness) > -0.01, f"early by {-min(lateness):.3f} s"
    assert 0.49 < got[-1][0] - first < 0.95
    # link states and alarms come from the log
    assert state["links"]["mavlink"]["up"] is True and state["links"]["mavlink"]["rx"] == 100
    assert [a["id"] for a in state["alarms"]] == ["vsl.fault"] and alarms[0].text == "motor stalled"
    assert state["vsl"]["sigma"] == pytest.approx(1.0)
    assert state["replay"]["state"] == "ended" and state["replay"]["published"] == len(expected)


async def test_pause_seek_and_speed_from_the_api(tmp_path):
    path = tmp_path / "f.mcap"
    write_log(path)
    gs, rep = await _station(path, paused=True)
    try:
        gs.supervisor.start("replay", rep.run, restart=False)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            await _until(lambda: rep.status().get("state") == "paused")
            r = await c.post("/api/replay/seek", json={"t_s": 0.5})
            assert r.status_code == 200 and r.json()["t_s"] == pytest.approx(0.5)
            # the state at 0.5 s is there at once, although playback is paused
            assert gs.bus.latest("vehicle/attitude").t == pytest.approx(T0 + 0.48)
            assert gs.bus.latest("vsl/state").sigma == pytest.approx(0.45)
            await asyncio.sleep(0.1)
            s = (await c.get("/api/state")).json()["replay"]
            assert s["state"] == "paused" and s["t_s"] == pytest.approx(0.5)
            assert (await c.post("/api/replay/seek", json={"t_s": 5.0})).status_code == 422
            assert (await c.post("/api/replay/speed", json={"speed": 0})).status_code == 422
            assert (await c.post("/api/replay/speed", json={"speed": 500})).status_code == 422
            assert (await c.post("/api/replay/speed", json={"speed": 10})).json()["speed"] == 10
            t_play = time.monotonic()
            assert (await c.post("/api/replay/play")).status_code == 200
            await _until(lambda: rep.status()["state"] == "ended", 5)
            # 0.5 s of log at x10
            assert time.monotonic() - t_play < 0.5
            assert gs.bus.latest("vehicle/attitude").t == pytest.approx(T0 + 1.0)
            r = await c.post("/api/replay/pause")
            assert r.json()["state"] in ("ended", "paused")
    finally:
        await gs.stop()


BODIES = {"/api/replay/seek": {"t_s": 0.5}, "/api/replay/speed": {"speed": 4.0}}


async def test_every_replay_command_needs_the_token(tmp_path):
    path = tmp_path / "f.mcap"
    write_log(path)
    gs = GroundStation(Config(http="127.0.0.1:0", token="k" * 20), services=[])
    rep = attach(gs, ReplaySettings(file=str(path), paused=True))  # loads in its task
    await gs.start()
    try:
        gs.supervisor.start("replay", rep.run, restart=False)
        await _until(lambda: rep.status().get("state") == "paused")
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            spec = (await c.get("/openapi.json")).json()
            routes = sorted(p for p, ops in spec["paths"].items() if p.startswith("/api/replay") and "post" in ops)
            assert routes == ["/api/replay/pause", "/api/replay/play", "/api/replay/seek", "/api/replay/speed"]
            before = (await c.get("/api/replay")).json()
            for route in routes:
                for headers in ({}, {"Authorization": "Bearer wrong-token-0123456789"}, {"Authorization": "k" * 20}):
                    r = await c.post(route, json=BODIES.get(route, {}), headers=headers)
                    assert r.status_code == 401, (route, headers, r.status_code)
            after = (await c.get("/api/replay")).json()
            assert {k: after[k] for k in ("state", "t_s", "speed")} == {k: before[k] for k in ("state", "t_s", "speed")}
            assert (await c.get("/api/replay")).status_code == 200  # reading needs no token
            auth = {"Authorization": "Bearer " + "k" * 20}
            for route in routes:  # and with it every one is accepted
                r = await c.post(route, json=BODIES.get(route, {}), headers=auth)
                assert r.status_code == 200, (route, r.text)
    finally:
        await gs.stop()


def test_cached_decoder_matches_messages_from_dict():
    import json
    import math

    samples = [m.Attitude(1.0, math.nan, 0.2, 0.3, 0.0, 0.0, 0.0), m.MavlinkRaw(1.0, "X", b"\x01\xfe", "out"),
               m.TipState(1.0, (1.0, 2.0, 3.0), (0.1, 0.2)), m.VslState(1.0, 0.1, 0.2, 1, 2, 3.0, True, None, "c"),
               m.CommandResult(True, "accepted", data={"a": [1, 2]}), m.LinkHealth(1.0, "x", True, None, 1.0)]
    for msg in samples:
        d = json.loads(json.dumps(m.to_dict(msg)))
        a, b = from_dict(type(msg), d), m.from_dict(type(msg), d)
        assert repr(a) == repr(b) and type(a) is type(msg)


def test_the_replay_command_serves_the_dashboard_api(tmp_path):
    import re
    import signal
    import subprocess
    import sys

    path = tmp_path / "f.mcap"
    write_log(path)
    root = ROOT
    proc = subprocess.Popen([sys.executable, "-m", "groundstation", "replay", str(path), "--http", "127.0.0.1:0",
                             "--viser", "127.0.0.1:0", "--paused"], stdout=subprocess.PIPE, text=True, cwd=root)
    try:
        assert proc.stdout is not None
        line = ""
        while "replaying" not in line:
            line = proc.stdout.readline()
            assert line, "the replay command ended early"
        url = re.search(r"http://127\.0\.0\.1:\d+/", line)
        assert url is not None
        s = httpx.get(url.group(0) + "api/state", timeout=10).json()
        assert s["replay"]["state"] == "paused" and s["replay"]["messages"] == len(write_log(tmp_path / "g.mcap"))
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_replay_reads_logs_without_the_report() -> None:
    import subprocess
    import sys

    code = ("import sys, groundstation.replay, groundstation.commands.replay; "
            "bad = [m for m in ('groundstation.report', 'groundstation.report.report', 'matplotlib') "
            "if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
