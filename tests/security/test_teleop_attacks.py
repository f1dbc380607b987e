"""Teleoperation attacked as a stranger would (issue 21), against `groundstation run` (its relay
process) with the LiCAS simulator and the AC1 leader simulator over loopback; what the arms get
is read at the LiCAS simulator. Each attack has its positive control.

- a stranger's socket streams a leader while the real leader streams: across tracking, disable,
  enable, hold and e-stop the arms never align to nor track the stranger; the real leader
  drives them; only the operator's release frees the lock;
- forged LiCAS feedback from another host cannot skip aligning (aligning starts from the real
  measured pose) nor hide a lost link (the real LiCAS stopped: the link shows down);
- the start-up refusals: the leader port off loopback without `[teleop] leader_allow`, the
  relay's command port off loopback without the token (`--teleop-http 0.0.0.0:0`).
"""

from __future__ import annotations

import asyncio
import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import pytest

from groundstation.devices.licas import codec as lc
from groundstation.sim.leader import LeaderSim
from groundstation.sim.licas import LicasSim
from tests import ROOT
from tests.support.procs import GsProcess, Ports, env
from tests.support.waiting import wait_for, wait_until

pytestmark = pytest.mark.slow

T = TypeVar("T")
D = math.pi / 180
REAL = ((20 * D, 10 * D, 0.0, 30 * D), (20 * D, -10 * D, 0.0, 30 * D))
REAL_B = ((30 * D, 10 * D, 5 * D, 40 * D), (30 * D, -10 * D, -5 * D, 40 * D))
EVIL = ((-60 * D, 60 * D, 60 * D, -120 * D), (-60 * D, -60 * D, -60 * D, -120 * D))
# generous: this machine is shared; the defaults' 0.1 s hold would fire on its stalls
CONFIG = """
[teleop]
hold_timeout_s = 0.4
feedback_max_age_s = 1.0
align_speed = 1.0
lock_release_s = 0.5
"""


def flat(pose: Any) -> list[float]:
    return list(pose[0]) + list(pose[1])


def dist(q: Any, pose: Any) -> float:
    return max(abs(a - b) for a, b in zip(q, flat(pose), strict=True))


class Field:
    """The LiCAS simulator and the AC1 leader simulator on an event loop of their own (this
    test's HTTP calls block), pointed at one ground station's ports."""

    def __init__(self, p: Ports) -> None:
        self.p = p
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        self.sim = LicasSim(ref_addr=("127.0.0.1", p.licas), opcode_addr=("127.0.0.1", p.ka),
                            feedback_to=("127.0.0.1", p.fb), record=True)
        self.leader = LeaderSim(to=("127.0.0.1", p.leader), rate_hz=100.0, pattern="fixed", pose=REAL)
        self.run(self.sim.start())
        self.run(self.leader.start())

    def run(self, coro: Any) -> Any:
        fut: Future[Any] = asyncio.run_coroutine_threadsafe(coro, self.loop)
        return fut.result(30)

    def call(self, fn: Callable[[], T]) -> T:
        async def _c() -> T:
            return fn()
        return self.run(_c())  # type: ignore[no-any-return]

    def refs_since(self, t: float) -> list[tuple[float, float, tuple[float, ...]]]:
        return self.call(lambda: [h for h in self.sim.history if h[0] >= t])

    def close(self) -> None:
        for c in (self.leader.stop(), self.sim.stop()):
            try:
                self.run(c)
            except Exception:  # noqa: BLE001 - already stopped
                pass
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)


class Stranger:
    """A socket streaming leader samples (or feedback) from its own address until closed."""

    def __init__(self, to: tuple[str, int], datagram: bytes, rate_hz: float = 200.0,
                 bind: str = "127.0.0.1") -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind, 0))
        self.addr = self.sock.getsockname()
        self.to, self.datagram, self.period = to, datagram, 1.0 / rate_hz
        self.sent = 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            try:
                self.sock.sendto(self.datagram, self.to)
                self.sent += 1
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        self._t.join(2)
        self.sock.close()


@pytest.fixture
def station(tmp_path: Path) -> Iterator[tuple[GsProcess, Field]]:
    p = Ports()
    gs = GsProcess(p, tmp_path, vehicle="atk", config=CONFIG).start()
    f = Field(p)
    try:
        wait_until(lambda: (s := gs.state())["links"]["licas"]["up"] and s["links"]["leader"]["up"], 30,
                   "the leader and LiCAS links")
        yield gs, f
    finally:
        f.close()
        gs.stop()


def teleop(gs: GsProcess) -> dict[str, Any]:
    return gs.state()["teleop"]  # type: ignore[no-any-return]


def stats(gs: GsProcess) -> dict[str, Any]:
    return gs.state()["teleop_stats"]  # type: ignore[no-any-return]


def enable_until_tracking(gs: GsProcess) -> None:
    code, body = gs.post("/api/teleop/enable", {"source": "leader"})
    assert code == 200, body
    wait_until(lambda: teleop(gs)["state"] == "tracking", 60, "tracking")


def test_a_strangers_leader_never_drives_the_arms(station: tuple[GsProcess, Field]) -> None:
    gs, f = station
    real = f"127.0.0.1:{f.call(lambda: f.leader.local_port)}"
    wait_until(lambda: stats(gs)["locked"] == real, 30, "the real leader locked")
    evil = Stranger(("127.0.0.1", f.p.leader), lc.pack_reference(1, 0.005, EVIL[0], EVIL[1], timestamp=1e6))
    try:
        t0 = time.monotonic()
        wait_until(lambda: stats(gs)["leader_rejected"].get("foreign_source", 0) > 20, 30, "the stranger refused")
        enable_until_tracking(gs)
        # positive control: the real leader drives the arms
        f.call(lambda: setattr(f.leader, "pose", REAL_B))
        wait_until(lambda: dist(f.sim.q, REAL_B) < 0.02, 30, "the arms at the real leader's new pose")
        # disable, enable: the stranger still streams, the lock stays with the real leader
        for op in ("disable", "estop"):
            code, body = gs.post(f"/api/{'teleop/' if op == 'disable' else ''}{op}")
            assert code == 200, body
            want = "disabled" if op == "disable" else "estop"

            def there(w: str = want) -> bool:
                return bool(teleop(gs)["state"] == w)

            wait_until(there, 30, op)
            time.sleep(0.5)  # the stranger streams into a released-looking station
            assert stats(gs)["locked"] == real
            enable_until_tracking(gs)
        # the real leader silent past lock_release_s (no allow-list: no automatic release)
        code, _ = gs.post("/api/teleop/disable")
        assert code == 200
        f.call(f.leader.pause)
        n = stats(gs)["leader_rejected"].get("foreign_source", 0)
        wait_until(lambda: stats(gs)["leader_rejected"].get("foreign_source", 0) > n + 200, 30,
                   "the stranger streaming 1 s+ into a silent lock")
        assert stats(gs)["locked"] == real
        code, body = gs.post("/api/teleop/enable")
        assert code == 200, body
        time.sleep(1.0)
        assert teleop(gs)["state"] == "hold", teleop(gs)  # waiting for the (real) leader
        f.call(f.leader.resume)
        wait_until(lambda: teleop(gs)["state"] == "tracking", 60, "tracking the real leader again")
        # what the arms got all along: never the stranger's pose, never towards it
        refs = f.refs_since(t0)
        assert len(refs) > 50, (len(refs), stats(gs))
        assert set(stats(gs)["leader_rejected"]) == {"foreign_source"}, stats(gs)["leader_rejected"]
        poses = [[0.0] * 8, flat(REAL), flat(REAL_B)]  # rest, and the real leader's two poses
        lo = [min(p[j] for p in poses) - 0.02 for j in range(8)]
        hi = [max(p[j] for p in poses) + 0.02 for j in range(8)]
        for _, _, q in refs:  # every reference between rest and the real leader's poses
            assert all(a <= x <= b for x, a, b in zip(q, lo, hi, strict=True)), q
            assert dist(q, EVIL) > 1.0, q
        assert dist(refs[-1][2], REAL_B) < 0.02
        # the operator's release (refused while tracking), with the stranger gone: the real one again
        code, body = gs.post("/api/teleop/leader/release")
        assert code == 409, body
        evil.close()
        code, _ = gs.post("/api/teleop/disable")
        assert code == 200
        code, body = gs.post("/api/teleop/leader/release")
        assert code == 200 and body["released"] == real, body
        wait_until(lambda: stats(gs)["locked"] == real, 30, "the real leader locked again")
        alarms = {a["id"] for a in gs.state()["alarms"]}
        assert "teleop.leader_foreign" in alarms
    finally:
        evil.close()


def _feedback(q: list[float]) -> bytes:
    return lc.FEEDBACK.pack(1, *([0.0] * 6), *q, *([0.0] * 24))


def test_forged_feedback_cannot_skip_aligning_nor_hide_a_lost_link(station: tuple[GsProcess, Field]) -> None:
    gs, f = station
    # forged feedback from another host (127.0.0.2; the LiCAS is 127.0.0.1): "the arms are
    # already at the leader's pose", so aligning would start there (a jump of the real arms)
    forged = Stranger(("127.0.0.1", f.p.fb), _feedback(flat(REAL)), rate_hz=1000.0, bind="127.0.0.2")
    try:
        wait_until(lambda: stats(gs)["feedback_rejected"].get("foreign_source", 0) > 50, 30,
                   "the forged feedback refused")
        t0 = time.monotonic()
        enable_until_tracking(gs)
        refs = f.refs_since(t0)
        assert refs, "no aligning references"
        assert dist(refs[0][2], [[0.0] * 4, [0.0] * 4]) < 0.05, refs[0]  # from the real, measured pose
        # the reference moved at align_speed (1 rad/s) over 30 deg: 0.52 s at least
        t_arrive = next(t for t, _, q in refs if dist(q, REAL) < 1e-3)
        assert t_arrive - refs[0][0] >= 30 * D / 1.0 * 0.9
        for (_, _, qa), (_, _, qb) in zip(refs, refs[1:], strict=False):
            assert max(abs(a - b) for a, b in zip(qa, qb, strict=True)) < 0.1  # no jump
        # the real LiCAS stops: the forged stream does not keep the link up nor the tracking
        f.run(f.sim.stop())
        wait_until(lambda: not gs.state()["links"]["licas"]["up"], 30, "the LiCAS link down")
        wait_until(lambda: teleop(gs)["state"] == "hold", 30, "hold without real feedback")
        assert "feedback" in teleop(gs)["reason"], teleop(gs)
        code, body = gs.post("/api/teleop/enable")
        assert code == 409, body  # no (real) feedback: cannot align
        alarms = {a["id"] for a in gs.state()["alarms"] if a["active"]}
        assert "teleop.feedback_foreign" in alarms
    finally:
        forged.close()


# ------------------------------------------------------------------ start-up refusals


def _run(tmp: Path, extra: list[str], config: str | None = None, token: bool = False,
         ) -> tuple[subprocess.Popen[bytes], Path, Ports]:
    p = Ports()
    args = [sys.executable, "-m", "groundstation", "run", "--mavlink", f"udpin:127.0.0.1:{p.mav}",
            "--licas", f"127.0.0.1:{p.licas}", "--licas-feedback", f"127.0.0.1:{p.fb}",
            "--licas-keepalive", f"127.0.0.1:{p.ka}", "--mqtt", f"embedded://127.0.0.1:{p.mqtt}",
            "--http", f"127.0.0.1:{p.http}", "--viser", f"127.0.0.1:{p.viser}", "--vehicle", "ref",
            *extra]
    if "--leader" not in extra:
        args += ["--leader", f"127.0.0.1:{p.leader}"]
    if config is not None:
        (tmp / "gs.toml").write_text(config)
        args += ["--config", str(tmp / "gs.toml")]
    if token:
        (tmp / "token").write_text("s3cret-teleop-token-0123456789")
        os.chmod(tmp / "token", 0o600)
        args += ["--token-file", str(tmp / "token")]
    log = tmp / "gs.log"
    with open(log, "ab") as fh:
        proc = subprocess.Popen(args, env=env(), stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    return proc, log, p


def _refused(tmp: Path, extra: list[str], config: str | None, words: list[str]) -> None:
    proc, log, _ = _run(tmp, extra, config)
    try:
        code = proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = log.read_text(errors="replace")
    assert code != 0, out
    for w in words:
        assert w in out, out


def _starts(tmp: Path, extra: list[str], config: str | None = None, token: bool = False) -> dict[str, Any]:
    from tests.support.procs import http
    proc, log, p = _run(tmp, extra, config, token)
    hdr = {"Authorization": "Bearer s3cret-teleop-token-0123456789"} if token else {}
    try:
        def up() -> dict[str, Any] | None:
            assert proc.poll() is None, log.read_text(errors="replace")
            try:
                code, s = http("GET", f"http://127.0.0.1:{p.http}/api/state", timeout=5, headers=hdr)
            except OSError:
                return None
            return s if code == 200 else None  # type: ignore[no-any-return]
        return wait_for(up, 60, "the ground station's API")
    finally:
        proc.send_signal(2)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_the_leader_port_off_loopback_needs_an_allow_list(tmp_path: Path) -> None:
    port = Ports().leader
    _refused(tmp_path, ["--leader", f"0.0.0.0:{port}"], None, ["leader_allow", "0.0.0.0"])
    # positive control: with the leader's address listed it starts, on that port
    s = _starts(tmp_path, ["--leader", f"0.0.0.0:{port}"], '[teleop]\nleader_allow = ["192.0.2.20"]\n')
    assert s["teleop_stats"]["ports"]["leader"] == port


def test_the_command_port_off_loopback_needs_the_token(tmp_path: Path) -> None:
    _refused(tmp_path, ["--teleop-http", "0.0.0.0:0"], None, ["teleop command port", "token"])
    # positive control: with the token it starts and listens there
    s = _starts(tmp_path, ["--teleop-http", "0.0.0.0:0"], token=True)
    assert s["teleop_stats"]["ports"]["command"]
