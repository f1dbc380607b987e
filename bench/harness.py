"""Shared parts of the product benchmarks: the product launched as a user launches it, the stubs
around it, and the statistics.

- `Product`: `groundstation run` (embedded broker, viser 3D view, recorder, HTTP API) and
  `groundstation sim` (the simulated aircraft: MAVLink at ArduPilot rates, mocap at 100 Hz, the
  VSL at 25 Hz; its own LiCAS simulator and leader off, since the stubs below play them) as
  processes, each in its own process group, on free loopback ports.
- `LoadGen`: one process, one thread, sleeping in `select`: the AC1 leader (ECI mode 1, the
  packet's `timeStamp` carries a sequence number, which the relay passes through), the LiCAS
  follower stub (receives references, checks each is valid, replies with 100 Hz feedback echoing
  the last reference so aligning converges), and optionally a MAVLink tap between the aircraft
  and the ground station. Each leader sample goes to the product AND to a baseline (a minimal
  asyncio relay), in alternating order, so both are measured in the same windows under the same
  load. Latency = receive time - send time on this process's monotonic clock.
- `Clients`: two dashboard `/ws` clients and one viser client, as separate processes reading
  every message (the browsers an operator has open).
- Cleanup: every process started here is killed by process group on exit, Ctrl-C or SIGTERM.

Run as a script, this module is also the children: `relay` (minimal asyncio UDP relay),
`mavfwd` (minimal asyncio MAVLink forwarder), `ws-client`, `flood`.
"""

from __future__ import annotations

import argparse
import atexit
import json
import math
import multiprocessing as mp
import os
import random
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterable
from typing import Any

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

from groundstation.devices.licas.codec import FEEDBACK, FEEDBACK_SIZE, REFERENCE, REFERENCE_SIZE  # noqa: E402

HERE = os.path.abspath(__file__)
POSE = (0.3, 0.1, 0.0, 0.5, 0.3, -0.1, 0.0, 0.5)  # leader pose (rad), well inside the A1 limits
# LiCAS A1 joint limits (docs/teleop.md `[teleop]` defaults, deg); right q2 mirrored
A1_MIN = [math.radians(d) for d in (-90, -20, -90, -150, -90, -90, -90, -150)]
A1_MAX = [math.radians(d) for d in (90, 90, 90, 150, 90, 20, 90, 150)]
LIMIT_EPS = 1e-4  # float32 rounding of a clamped value
PLAY_TIME_MAX = 0.2  # [teleop] play_time_max_s

# `[mavlink.stream_rates]` the ground station asks the aircraft for: "full" is ArduPilot's fast
# rates on a companion/telemetry link (~310 msg/s); "default" the product's own defaults (~80 msg/s)
MAVLINK_RATES = {
    "full": "[mavlink.stream_rates]\nATTITUDE = 200.0\nLOCAL_POSITION_NED = 50.0\n"
            "GLOBAL_POSITION_INT = 50.0\nSYS_STATUS = 10.0\nBATTERY_STATUS = 2.0\n",
    "default": "",
}

clock = time.monotonic  # CLOCK_MONOTONIC: the same clock in every process on Linux


# ------------------------------------------------------------------ small helpers


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port free for both UDP and TCP on 127.0.0.1 (bound then released: a small race)."""
    for _ in range(50):
        s = socket.socket(socket.AF_INET, kind)
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
        s.close()
        other = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == socket.SOCK_DGRAM
                              else socket.SOCK_DGRAM)
        try:
            other.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            other.close()
        return port
    raise RuntimeError("no free port")


def pct(xs: list[float], q: float) -> float:
    """The q-th percentile (nearest rank) of xs; NaN when empty."""
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s) - 1e-9) - 1))]


def summary(lat: list[float]) -> dict[str, float]:
    """p50/p99/p99.9/max of latencies in s, as us."""
    s = sorted(lat)
    n = len(s)
    if not n:
        return {"n": 0, "p50": math.nan, "p99": math.nan, "p99.9": math.nan, "max": math.nan}

    def q(p: float) -> float:
        return s[min(n - 1, max(0, math.ceil(p / 100.0 * n - 1e-9) - 1))] * 1e6

    return {"n": n, "p50": q(50), "p99": q(99), "p99.9": q(99.9), "max": s[-1] * 1e6}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def http(port: int, method: str, path: str, body: Any = None, timeout: float = 10.0) -> tuple[int, Any]:
    """(status, JSON body) of one request to the ground station's API."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            raw = resp.read()
            return resp.status, json.loads(raw) if raw else None
    except urllib.error.HTTPError as exc:
        raw = exc.read()
        try:
            return exc.code, json.loads(raw)
        except ValueError:
            return exc.code, raw.decode(errors="replace")


def wait_for(what: str, cond: Callable[[], Any], timeout: float, every: float = 0.25) -> Any:
    deadline = clock() + timeout
    last_exc: Exception | None = None
    while clock() < deadline:
        try:
            v = cond()
            if v:
                return v
        except Exception as exc:  # noqa: BLE001 - retried until the deadline
            last_exc = exc
        time.sleep(every)
    raise SystemExit(f"bench: timed out after {timeout:.0f} s waiting for {what}"
                     + (f" ({last_exc})" if last_exc else ""))


# ------------------------------------------------------------------ processes


class Procs:
    """Every child process, each in its own session (process group); all killed on exit."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen[Any]]] = []
        self.mp_children: list[Any] = []
        self._done = False
        atexit.register(self.cleanup)
        signal.signal(signal.SIGTERM, self._on_term)

    def _on_term(self, signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    def spawn(self, name: str, argv: list[str], **kw: Any) -> subprocess.Popen[Any]:
        env = dict(os.environ)
        env["PYTHONPATH"] = REPO + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("PYTHONUNBUFFERED", "1")
        p: subprocess.Popen[Any] = subprocess.Popen(argv, start_new_session=True, env=env, cwd=REPO, **kw)
        self.procs.append((name, p))
        return p

    def stop(self, p: subprocess.Popen[Any], sig: int = signal.SIGINT, timeout: float = 8.0) -> int | None:
        """Signal p's process group, wait, then SIGKILL the group and any descendant left."""
        if p.poll() is None:
            desc = descendants(p.pid)
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
            for pid in [p.pid, *desc]:
                try:
                    os.killpg(pid, signal.SIGKILL) if pid == p.pid else os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
            try:
                p.wait(3)
            except subprocess.TimeoutExpired:
                pass
        else:
            try:
                os.killpg(p.pid, signal.SIGKILL)  # a child of it may have outlived it
            except (ProcessLookupError, PermissionError):
                pass
        return p.returncode

    def cleanup(self) -> None:
        if self._done:
            return
        self._done = True
        for c in self.mp_children:
            try:
                c.terminate()
                c.join(3)
            except Exception:  # noqa: BLE001
                pass
        for _name, p in reversed(self.procs):
            self.stop(p, signal.SIGINT, timeout=5.0)


def descendants(pid: int) -> list[int]:
    """Every process below pid (from /proc), deepest last."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        children.setdefault(ppid, []).append(int(d))
    out: list[int] = []
    todo = [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def udp_drops(port: int) -> int:
    """The kernel's receive-buffer drops of the UDP sockets bound to `port` (/proc/net/udp)."""
    total = 0
    for path in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(path) as f:
                next(f)
                for line in f:
                    parts = line.split()
                    if len(parts) >= 13 and int(parts[1].rsplit(":", 1)[1], 16) == port:
                        total += int(parts[12])
        except (OSError, ValueError, StopIteration):
            continue
    return total


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return "?"


def helper_name(cmd: str) -> str:
    """A helper process's module (`python -m groundstation.teleop.relay --fd 5 ...` ->
    `teleop.relay`), else the end of its command line."""
    parts = cmd.split()
    if "-m" in parts[:-1]:
        return parts[parts.index("-m") + 1].removeprefix("groundstation.")
    return cmd[-40:]


# ------------------------------------------------------------------ the product


class Product:
    """`groundstation run` + `groundstation sim` on free ports, as a user launches them.

    Args:
        procs: the process registry.
        licas: the follower stub's reference address (the load generator's).
        licas_keepalive: the follower stub's op-code address.
        record: record the flight (`--record DIR`).
        mavlink_out: extra `--mavlink-out` URLs.
        sim_mavlink_port: where the simulated aircraft sends its MAVLink (default: straight to
            the ground station; a tap's port to put one in between).
        extra_config: TOML text appended to the ground station's config file.
    """

    def __init__(self, procs: Procs, licas: tuple[str, int], licas_keepalive: tuple[str, int],
                 record: bool = True, mavlink_out: Iterable[str] = (), sim_mavlink_port: int | None = None,
                 extra_config: str = "", workdir: str | None = None, sim: bool = True) -> None:
        self.procs = procs
        self.workdir = workdir or tempfile.mkdtemp(prefix="gs-bench-")
        self.http_port = free_port(socket.SOCK_STREAM)
        self.viser_port = free_port(socket.SOCK_STREAM)
        self.mqtt_port = free_port(socket.SOCK_STREAM)
        self.mavlink_port = free_port()
        self.leader_port = free_port()
        self.feedback_port = free_port()
        self.licas = licas
        self.licas_keepalive = licas_keepalive
        self.record_dir = os.path.join(self.workdir, "recordings") if record else None
        self.mavlink_out = list(mavlink_out)
        self.sim_mavlink_port = sim_mavlink_port or self.mavlink_port
        self.extra_config = extra_config
        self.with_sim = sim
        self.run_proc: subprocess.Popen[Any] | None = None
        self.sim_proc: subprocess.Popen[Any] | None = None

    def run_argv(self) -> list[str]:
        argv = [sys.executable, "-m", "groundstation", "run",
                "--mavlink", f"udpin:127.0.0.1:{self.mavlink_port}",
                "--leader", f"127.0.0.1:{self.leader_port}",
                "--licas", f"{self.licas[0]}:{self.licas[1]}",
                "--licas-feedback", f"127.0.0.1:{self.feedback_port}",
                "--licas-keepalive", f"{self.licas_keepalive[0]}:{self.licas_keepalive[1]}",
                "--mqtt", f"embedded://127.0.0.1:{self.mqtt_port}",
                "--http", f"127.0.0.1:{self.http_port}",
                "--viser", f"127.0.0.1:{self.viser_port}"]
        if self.record_dir:
            argv += ["--record", self.record_dir]
        for url in self.mavlink_out:
            argv += ["--mavlink-out", url]
        if self.extra_config:
            path = os.path.join(self.workdir, "groundstation.toml")
            with open(path, "w") as f:
                f.write(self.extra_config)
            argv += ["--config", path]
        return argv

    def sim_argv(self) -> list[str]:
        cfg = os.path.join(self.workdir, "sim.toml")
        with open(cfg, "w") as f:
            # the follower and the leader are the bench's stubs: the sim's own are off
            f.write("[sim]\nlicas_sim = false\n")
        dead = free_port()  # the sim's LiCAS is off; its endpoints must still parse
        return [sys.executable, "-m", "groundstation", "sim", "--config", cfg,
                "--mavlink", f"udpout:127.0.0.1:{self.sim_mavlink_port}",
                "--licas", f"127.0.0.1:{dead}", "--licas-keepalive", f"127.0.0.1:{dead}",
                "--licas-feedback", f"127.0.0.1:{dead}", "--leader", "none",
                "--mqtt", f"mqtt://127.0.0.1:{self.mqtt_port}"]

    def start(self, timeout: float = 90.0) -> None:
        self.log_run = open(os.path.join(self.workdir, "groundstation-run.log"), "w")  # noqa: SIM115
        self.run_proc = self.procs.spawn("groundstation run", self.run_argv(), stdout=self.log_run,
                                         stderr=subprocess.STDOUT)
        wait_for("groundstation run's /api/state", lambda: self._alive() and self.state(), timeout)
        log(f"groundstation run up: http {self.http_port}, viser {self.viser_port}, "
            f"mqtt {self.mqtt_port}, leader {self.leader_port}, record {self.record_dir}")
        if self.with_sim:
            self.log_sim = open(os.path.join(self.workdir, "groundstation-sim.log"), "w")  # noqa: SIM115
            self.sim_proc = self.procs.spawn("groundstation sim", self.sim_argv(), stdout=self.log_sim,
                                             stderr=subprocess.STDOUT)

            def flying() -> bool:
                self._alive()
                s = self.state()
                links = s["links"]
                return bool(links["mavlink"]["up"] and links["vsl"]["up"] and links["mocap"]["up"])

            wait_for("the simulated aircraft's MAVLink, VSL and mocap links up", flying, timeout, 0.5)
            log("simulated aircraft up: MAVLink, VSL and mocap links up")

    def _alive(self) -> bool:
        for name, p in (("groundstation run", self.run_proc), ("groundstation sim", self.sim_proc)):
            if p is not None and p.poll() is not None:
                logf = "groundstation-run.log" if "run" in name else "groundstation-sim.log"
                with open(os.path.join(self.workdir, logf)) as f:
                    tail = f.read()[-3000:]
                raise SystemExit(f"bench: {name} exited with {p.returncode}:\n{tail}")
        return True

    def state(self) -> dict[str, Any]:
        code, body = http(self.http_port, "GET", "/api/state", timeout=10)
        if code != 200:
            raise RuntimeError(f"/api/state: {code}")
        return body  # type: ignore[no-any-return]

    def post(self, path: str, body: Any = None) -> tuple[int, Any]:
        return http(self.http_port, "POST", path, body)

    def enable_teleop(self, timeout: float = 30.0) -> None:
        """POST /api/teleop/enable (retried while refused, e.g. no feedback yet), then wait for tracking."""
        def enabled() -> bool:
            code, body = self.post("/api/teleop/enable")
            return code == 200

        wait_for("POST /api/teleop/enable accepted", enabled, timeout, 0.5)
        wait_for("teleop tracking", lambda: self.state()["teleop"]["state"] == "tracking", timeout, 0.1)

    def pids(self) -> dict[int, str]:
        """Every process of the product (run, sim, and their children) -> a short name."""
        out: dict[int, str] = {}
        for name, p in (("run", self.run_proc), ("sim", self.sim_proc)):
            if p is None or p.poll() is not None:
                continue
            out[p.pid] = name
            for d in descendants(p.pid):
                out[d] = f"{name}/child {helper_name(cmdline(d))}"
        return out

    def recording(self) -> str | None:
        """The newest .mcap in the record directory."""
        if not self.record_dir or not os.path.isdir(self.record_dir):
            return None
        files = [os.path.join(self.record_dir, f) for f in os.listdir(self.record_dir) if f.endswith(".mcap")]
        return max(files, key=os.path.getmtime) if files else None

    def stop(self, timeout: float = 30.0) -> dict[str, int | None]:
        """SIGINT (a clean stop: the recording gets its footer), sim first; SIGKILL after timeout
        (exit code -9: the recording then has no footer)."""
        codes: dict[str, int | None] = {}
        for name, p in (("sim", self.sim_proc), ("run", self.run_proc)):
            if p is not None:
                codes[name] = self.procs.stop(p, signal.SIGINT, timeout=timeout)
        return codes


def read_recording(path: str) -> tuple[bool, str]:
    """Whether `groundstation export --list` (the product's own reader) reads the file."""
    env = dict(os.environ, PYTHONPATH=REPO)
    r = subprocess.run([sys.executable, "-m", "groundstation", "export", "--list", path], env=env,
                       cwd=REPO, capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        return False, (r.stderr or r.stdout).strip()[-500:]
    lines = [ln.split() for ln in r.stdout.splitlines() if ln.strip()]
    total = sum(int(p[0]) for p in lines if p and p[0].isdigit())
    return True, f"{len(lines)} topics, {total} messages"


# ------------------------------------------------------------------ the clients


class Clients:
    """Two dashboard `/ws` clients and one viser client, each its own process."""

    def __init__(self, procs: Procs, product: Product, dashboards: int = 2, viser: int = 1) -> None:
        self.files: list[tuple[str, str]] = []
        for i in range(dashboards):
            self._start(procs, product, f"dashboard{i + 1}", f"ws://127.0.0.1:{product.http_port}/ws",
                        "dashboard")
        for i in range(viser):
            self._start(procs, product, f"viser{i + 1}", f"ws://127.0.0.1:{product.viser_port}", "viser")

    def _start(self, procs: Procs, product: Product, name: str, url: str, kind: str) -> None:
        stats = os.path.join(product.workdir, f"{name}.json")
        procs.spawn(name, [sys.executable, HERE, "ws-client", "--url", url, "--kind", kind, "--stats", stats],
                    stdout=subprocess.DEVNULL)
        self.files.append((name, stats))

    def counts(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for name, path in self.files:
            try:
                with open(path) as f:
                    out[name] = json.load(f)
            except (OSError, ValueError):
                out[name] = None
        return out

    def wait_ready(self, timeout: float = 60.0) -> None:
        wait_for("the dashboard and viser clients' first messages",
                 lambda: all(c and c.get("messages", 0) > 0 for c in self.counts().values()), timeout, 0.5)

    def line(self) -> str:
        parts = []
        for name, c in self.counts().items():
            if c is None:
                parts.append(f"{name} -")
            else:
                parts.append(f"{name} {c['messages']} msgs" + (f" ({c['error']})" if c.get("error") else ""))
        return ", ".join(parts)


def ws_client_main(a: argparse.Namespace) -> None:
    """A websocket client reading every message; writes its counts to --stats every second."""
    import websockets.exceptions
    import websockets.sync.client as wsc

    kw: dict[str, Any] = {"max_size": None, "open_timeout": 30}
    if a.kind == "viser":
        import viser

        kw["subprotocols"] = [f"viser-v{viser.__version__}"]
    n = nbytes = 0
    err = ""
    last = 0.0

    def write() -> None:
        tmp = a.stats + ".tmp"
        with open(tmp, "w") as f:
            json.dump({"messages": n, "bytes": nbytes, "error": err}, f)
        os.replace(tmp, a.stats)

    try:
        with wsc.connect(a.url, **kw) as ws:
            while True:
                try:
                    m = ws.recv(timeout=10)
                except TimeoutError:
                    err = "no message for 10 s"
                    write()
                    continue
                n += 1
                nbytes += len(m)
                now = clock()
                if now - last > 1.0 or n == 1:
                    err = ""
                    write()
                    last = now
    except websockets.exceptions.ConnectionClosed as exc:  # the product stopping
        err = f"closed: {exc}"
        write()
    except Exception as exc:  # noqa: BLE001 - reported through the stats file
        err = f"{type(exc).__name__}: {exc}"
        write()
        raise


# ------------------------------------------------------------------ baselines (children)


def relay_main(a: argparse.Namespace) -> None:
    """The minimal asyncio UDP relay: `send(data)` in `datagram_received` (the baseline).

    It also answers a minimal HTTP/1.1 server (asyncio streams, no framework): `POST /stop`
    stops forwarding before it answers, `POST /start` resumes. That is the commands' baseline
    (bench_commands.py): the floor of an HTTP call reaching a relay on this machine, under
    the same load."""
    import asyncio

    async def main() -> None:
        loop = asyncio.get_running_loop()
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        host, port = a.to.rsplit(":", 1)
        out.connect((host, int(port)))
        out.setblocking(False)
        forwarding = [True]

        class Relay(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                if not forwarding[0]:
                    return
                try:
                    out.send(data)
                except OSError:
                    pass

        async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            try:
                while True:
                    head = await reader.readuntil(b"\r\n\r\n")
                    line = head.split(b"\r\n", 1)[0].split()
                    length = next((int(h.split(b":", 1)[1]) for h in head.split(b"\r\n")
                                   if h.lower().startswith(b"content-length:")), 0)
                    if length:
                        await reader.readexactly(length)
                    path = line[1] if len(line) > 1 else b""
                    if path in (b"/stop", b"/start"):
                        forwarding[0] = path == b"/start"
                        body, status = b'{"ok": true}', b"200 OK"
                    else:
                        body, status = b'{"ok": false}', b"404 Not Found"
                    writer.write(b"HTTP/1.1 " + status + b"\r\nContent-Type: application/json\r\n"
                                 b"Content-Length: " + str(len(body)).encode() + b"\r\n\r\n" + body)
                    await writer.drain()
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, ConnectionError):
                writer.close()

        transport, _ = await loop.create_datagram_endpoint(Relay, local_addr=("127.0.0.1", 0))
        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        print(json.dumps({"port": transport.get_extra_info("sockname")[1],
                          "http": server.sockets[0].getsockname()[1]}), flush=True)
        await asyncio.Event().wait()

    asyncio.run(main())


def spawn_baseline(procs: Procs, kind: str, to: tuple[str, int]) -> dict[str, int]:
    """Start the `relay` or `mavfwd` baseline sending to `to`; its ports (`port`, the relay's `http`)."""
    p = procs.spawn(f"baseline {kind}", [sys.executable, HERE, kind, "--to", f"{to[0]}:{to[1]}"],
                    stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    if not line:
        raise SystemExit(f"bench: the baseline {kind} did not start")
    return {k: int(v) for k, v in json.loads(line).items()}


# ------------------------------------------------------------------ the load generator


def leader_q(t: float) -> list[float]:
    """The leader's joints at t: slow sines (0.05 rad, 0.2 Hz) around POSE."""
    s = 0.05 * math.sin(2 * math.pi * 0.2 * t)
    return [q + s for q in POSE]


def reference_problem(vals: tuple[Any, ...]) -> str | None:
    """Why a reference the follower received is invalid (None if it is fine)."""
    if vals[0] != 1:
        return "mode"
    if not all(math.isfinite(v) for v in vals[1:]):
        return "non_finite"
    if not 0 < vals[1] <= PLAY_TIME_MAX + LIMIT_EPS:
        return "play_time"
    for i in range(8):
        if not A1_MIN[i] - LIMIT_EPS <= vals[8 + i] <= A1_MAX[i] + LIMIT_EPS:
            return f"limit_q{i}"
    return None


class _Target:
    """One system under test: where the leader's samples go, and the follower socket they come to."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.to: tuple[str, int] | None = None
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.setblocking(False)
        self.sent_at: dict[int, float] = {}
        self.refs = 0  # every reference received
        self.invalid: dict[str, int] = {}
        self.invalid_examples: list[str] = []
        self.last_q: list[float] | None = None
        self.arrivals: list[tuple[float, int]] | None = None  # (t, seq) of every reference (trace)
        self.win: dict[str, Any] | None = None
        # totals since `count_from` (the soak): matched, expired (never forwarded), latency histogram
        self.count_from = 1 << 62
        self.matched = 0
        self.expired = 0
        self.hist: dict[int, int] = {}  # latency in us -> count

    def counters(self, seq: int) -> dict[str, Any]:
        sent = max(0, seq - self.count_from)
        pending = sum(1 for s in self.sent_at if s >= self.count_from)
        return {"sent": sent, "matched": self.matched, "expired": self.expired, "pending": pending,
                "hist": dict(self.hist)}


def hist_summary(hist: dict[int, int]) -> dict[str, float]:
    """p50/p99/p99.9/max (us) of a {latency us: count} histogram."""
    n = sum(hist.values())
    if not n:
        return {"n": 0, "p50": math.nan, "p99": math.nan, "p99.9": math.nan, "max": math.nan}
    keys = sorted(hist)
    out: dict[str, float] = {"n": n, "max": float(keys[-1])}
    for name, q in (("p50", 50.0), ("p99", 99.0), ("p99.9", 99.9)):
        rank = max(1, math.ceil(q / 100.0 * n - 1e-9))
        c = 0
        for k in keys:
            c += hist[k]
            if c >= rank:
                out[name] = float(k)
                break
    return out


class LoadGen:
    """Driver of the load-generator process (see module docstring); talks to it over a pipe."""

    def __init__(self, procs: Procs, targets: Iterable[str] = ("product", "baseline"), tap: bool = False) -> None:
        ctx = mp.get_context("fork")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_loadgen_main, args=(child, list(targets), tap), daemon=True)
        self.proc.start()
        procs.mp_children.append(self.proc)
        self.info: dict[str, Any] = self.conn.recv()

    def call(self, *cmd: Any, timeout: float = 60.0) -> Any:
        self.conn.send(cmd)
        if not self.conn.poll(timeout):
            raise SystemExit(f"bench: the load generator did not answer {cmd[0]}")
        r = self.conn.recv()
        if isinstance(r, dict) and "error" in r:
            raise SystemExit(f"bench: load generator: {r['error']}")
        return r

    def addr(self, key: str) -> tuple[str, int]:
        return ("127.0.0.1", int(self.info[key]))


def _loadgen_main(conn: Any, names: list[str], tap: bool) -> None:
    try:
        _LoadGenLoop(conn, names, tap).run()
    except (KeyboardInterrupt, EOFError, BrokenPipeError):
        pass


class _LoadGenLoop:
    def __init__(self, conn: Any, names: list[str], tap: bool) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent ends us
        self.conn = conn
        self.targets = {n: _Target(n) for n in names}
        self.order = list(self.targets.values())
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)  # a flooder may share it
        self.tx.bind(("127.0.0.1", 0))
        self.fb = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ka = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ka.bind(("127.0.0.1", 0))
        self.ka.setblocking(False)
        self.keepalives = 0
        self.feedback_to: tuple[str, int] | None = None
        self.feedback_sent = 0
        self.rate = 0.0
        self.seq = 1
        self.next_send = math.inf
        self.next_fb = math.inf
        self.t0 = clock()
        self.pending_end: tuple[float, str] | None = None
        info: dict[str, Any] = {f"{n}_follower": t.rx.getsockname()[1] for n, t in self.targets.items()}
        info["keepalive"] = self.ka.getsockname()[1]
        info["leader_source"] = self.tx.getsockname()[1]
        self.tap: _Tap | None = _Tap() if tap else None
        if self.tap:
            info.update(self.tap.info())
        conn.send(info)

    # -------------------------------------------------------------- control

    def handle(self, cmd: tuple[Any, ...]) -> Any:
        op = cmd[0]
        if op == "targets":  # {name: port}
            for n, port in cmd[1].items():
                self.targets[n].to = ("127.0.0.1", int(port))
            return True
        if op == "tap_dest":  # {"product": port, "baseline": port}
            assert self.tap is not None
            self.tap.dest = {n: ("127.0.0.1", int(port)) for n, port in cmd[1].items()}
            return True
        if op == "feedback_to":
            self.feedback_to = ("127.0.0.1", int(cmd[1]))
            self.next_fb = clock()
            return True
        if op == "rate":
            self.rate = float(cmd[1])
            self.next_send = clock() if self.rate > 0 else math.inf
            return True
        if op == "window":  # start a measurement window; trace: keep every (seq, t) too
            trace = bool(cmd[1]) if len(cmd) > 1 else False
            for t in self.targets.values():
                if t.to is None:
                    continue
                t.win = {"first": self.seq, "last": None, "lat": [], "got": set(), "sent_t": {},
                         "trace": trace, "invalid0": sum(t.invalid.values()), "refs0": t.refs}
                t.arrivals = [] if trace else None
            if self.tap:
                self.tap.start_window()
            return True
        if op == "end":  # close after a drain; the answer comes from the loop
            for t in self.targets.values():
                if t.win is not None:
                    t.win["last"] = self.seq - 1
            self.pending_end = (clock() + float(cmd[1] if len(cmd) > 1 else 0.3), "end")
            return None
        if op == "peek":
            out: dict[str, Any] = {"seq": self.seq, "feedback_sent": self.feedback_sent,
                                   "keepalives": self.keepalives}
            for n, t in self.targets.items():
                w = t.win
                out[n] = {"refs": t.refs, "invalid": dict(t.invalid)}
                if w is not None:
                    lat = w["lat"]
                    out[n].update(sent=self.seq - w["first"], got=len(w["got"]),
                                  p99=pct(lat[-20000:], 99) * 1e6 if lat else math.nan)
            if self.tap:
                out["tap"] = self.tap.peek()
            return out
        if op == "count_from":  # totals from the next sample on
            for t in self.targets.values():
                t.count_from, t.matched, t.expired, t.hist = self.seq, 0, 0, {}
            return True
        if op == "counters":
            return {n: t.counters(self.seq) for n, t in self.targets.items() if t.to is not None}
        if op == "invalid_examples":
            return {n: t.invalid_examples for n, t in self.targets.items()}
        return {"error": f"unknown command {op!r}"}

    def finish_window(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for n, t in self.targets.items():
            w = t.win
            if w is None:
                continue
            first, last = w["first"], w["last"]
            sent = max(0, last - first + 1)
            missing = [s for s in range(first, last + 1) if s not in w["got"]]
            r: dict[str, Any] = {"sent": sent, "lat": w["lat"], "dropped": len(missing),
                                 "missing_first": missing[:20], "refs": t.refs - w["refs0"],
                                 "invalid": sum(t.invalid.values()) - w["invalid0"]}
            if w["trace"]:
                r["sent_t"] = w["sent_t"]
                r["got"] = sorted(w["got"])
                r["arrivals"] = t.arrivals
            out[n] = r
            t.win = None
            t.arrivals = None
        if self.tap:
            out["tap"] = self.tap.end_window()
        return out

    # -------------------------------------------------------------- the loop

    def run(self) -> None:
        pack = REFERENCE.pack
        conn = self.conn
        rsocks = [t.rx for t in self.order] + [self.ka]
        if self.tap:
            rsocks += self.tap.socks()
        by_sock = {t.rx: t for t in self.order}
        while True:
            now = clock()
            if now >= self.next_send:
                seq = self.seq
                self.seq += 1
                q = leader_q(now - self.t0)
                data = pack(1, 1.0 / self.rate, 0, 0, 0, 0, 0, 0, *q, float(seq))
                order = self.order if seq % 2 else self.order[::-1]
                for t in order:
                    if t.to is None:
                        continue
                    ts = clock()
                    t.sent_at[seq] = ts
                    if t.win is not None and t.win["trace"]:
                        t.win["sent_t"][seq] = ts
                    try:
                        self.tx.sendto(data, t.to)
                    except OSError:
                        pass
                self.next_send += 1.0 / self.rate
                if self.next_send < now - 0.05:  # we were not scheduled for 50 ms: no burst
                    self.next_send = now
                if seq % 2000 == 0:  # forget samples never forwarded (counted in windows)
                    for t in self.order:
                        for s in [s for s in t.sent_at if s < seq - 5000]:
                            del t.sent_at[s]
                            if s >= t.count_from:
                                t.expired += 1
            if now >= self.next_fb and self.feedback_to is not None:
                fq = self.targets["product"].last_q if "product" in self.targets else None
                q = fq if fq is not None else list(POSE)
                try:
                    self.fb.sendto(FEEDBACK.pack(self.feedback_sent & 0xFF, *([0.0] * 6), *q, *([0.0] * 24)),
                                   self.feedback_to)
                except OSError:
                    pass
                self.feedback_sent += 1
                self.next_fb += 0.01
                if self.next_fb < now - 0.05:
                    self.next_fb = now
            if self.pending_end is not None and now >= self.pending_end[0]:
                self.pending_end = None
                conn.send(self.finish_window())
            wake = min(self.next_send, self.next_fb,
                       self.pending_end[0] if self.pending_end else math.inf, now + 0.05)
            timeout = max(0.0, wake - clock())
            r, _, _ = select.select([*rsocks, conn], [], [], timeout)
            for s in r:
                if s is conn:
                    while conn.poll():
                        ans = self.handle(conn.recv())
                        if ans is not None:
                            conn.send(ans)
                elif s is self.ka:
                    while True:
                        try:
                            self.ka.recv(64)
                            self.keepalives += 1
                        except BlockingIOError:
                            break
                elif s in by_sock:
                    self._drain(by_sock[s])
                elif self.tap:
                    self.tap.on_readable(s)

    def _drain(self, t: _Target) -> None:
        unpack = REFERENCE.unpack
        while True:
            try:
                data = t.rx.recv(2048)
            except BlockingIOError:
                return
            t_rx = clock()
            t.refs += 1
            if len(data) != REFERENCE_SIZE:
                self._invalid(t, "size", repr(data[:16]))
                continue
            vals = unpack(data)
            why = reference_problem(vals)
            if why is not None:
                self._invalid(t, why, repr(vals))
                continue
            t.last_q = list(vals[8:16])
            ts = vals[16]
            seq = int(ts) if 1 <= ts < 2**24 and ts == int(ts) else -1
            if t.arrivals is not None:
                t.arrivals.append((t_rx, seq))
            t_tx = t.sent_at.pop(seq, None)  # pop: an aligning duplicate counts once
            if t_tx is None:
                continue
            if seq >= t.count_from:
                t.matched += 1
                us = int((t_rx - t_tx) * 1e6)
                t.hist[us] = t.hist.get(us, 0) + 1
            w = t.win
            if w is not None and seq >= w["first"] and (w["last"] is None or seq <= w["last"]):
                w["lat"].append(t_rx - t_tx)
                w["got"].add(seq)

    def _invalid(self, t: _Target, why: str, example: str) -> None:
        t.invalid[why] = t.invalid.get(why, 0) + 1
        if len(t.invalid_examples) < 10:
            t.invalid_examples.append(f"{why}: {example}")


class _Tap:
    """Between the aircraft and the forwarders: each aircraft datagram goes to the product's MAVLink
    port and to the baseline forwarder (alternating order); the ground station's replies go back to
    the aircraft. The forwarded copies come back on `out_product` / `out_baseline`."""

    def __init__(self) -> None:
        def sock() -> socket.socket:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            return s

        self.from_aircraft = sock()
        self.to_product = sock()
        self.to_baseline = sock()
        self.out = {"product": sock(), "baseline": sock()}
        self.aircraft: tuple[str, int] | None = None
        self.dest: dict[str, tuple[str, int]] = {}
        self.sent: dict[str, dict[bytes, tuple[float, int]]] = {"product": {}, "baseline": {}}
        self.win: dict[str, dict[str, Any]] | None = None
        self.win_id = 0
        self.n = 0
        self.replies = 0

    def info(self) -> dict[str, int]:
        return {"tap_in": self.from_aircraft.getsockname()[1],
                "mav_out_product": self.out["product"].getsockname()[1],
                "mav_out_baseline": self.out["baseline"].getsockname()[1]}

    def socks(self) -> list[socket.socket]:
        return [self.from_aircraft, self.to_product, self.to_baseline, *self.out.values()]

    def start_window(self) -> None:
        self.win_id += 1
        self.win = {n: {"lat": [], "sent": 0, "got": 0} for n in self.out}

    def end_window(self) -> dict[str, Any]:
        w = self.win or {}
        self.win = None
        for d in w.values():
            # sent in the window and not forwarded within the drain
            d["dropped"] = d["sent"] - d["got"]
        return w

    def peek(self) -> dict[str, Any]:
        out: dict[str, Any] = {"from_aircraft": self.n, "replies": self.replies}
        if self.win:
            for n, d in self.win.items():
                out[n] = {"sent": d["sent"], "got": d["got"],
                          "p99": pct(d["lat"][-20000:], 99) * 1e6 if d["lat"] else math.nan}
        return out

    def on_readable(self, s: socket.socket) -> None:
        while True:
            try:
                data, addr = s.recvfrom(4096)
            except BlockingIOError:
                return
            t_rx = clock()
            if s is self.from_aircraft:
                self.aircraft = addr
                self.n += 1
                pairs = [("product", self.to_product), ("baseline", self.to_baseline)]
                for name, out in (pairs if self.n % 2 else pairs[::-1]):
                    to = self.dest.get(name)
                    if to is None:
                        continue
                    self.sent[name][data] = (clock(), self.win_id if self.win is not None else 0)
                    if self.win is not None:
                        self.win[name]["sent"] += 1
                    try:
                        out.sendto(data, to)
                    except OSError:
                        pass
                if self.n % 5000 == 0:
                    for d in self.sent.values():
                        cut = t_rx - 2.0
                        for k in [k for k, v in d.items() if v[0] < cut]:
                            del d[k]
            elif s is self.to_product:  # the ground station's commands, stream requests, heartbeats
                self.replies += 1
                if self.aircraft is not None:
                    try:
                        self.from_aircraft.sendto(data, self.aircraft)
                    except OSError:
                        pass
            elif s is self.to_baseline:
                pass
            else:
                name = "product" if s is self.out["product"] else "baseline"
                entry = self.sent[name].pop(data, None)
                if entry is not None and self.win is not None and entry[1] == self.win_id:
                    self.win[name]["lat"].append(t_rx - entry[0])
                    self.win[name]["got"] += 1


def mavfwd_main(a: argparse.Namespace) -> None:
    """The minimal asyncio MAVLink forwarder: every datagram `send` to the output (the baseline)."""
    relay_main(a)


# ------------------------------------------------------------------ flooder (child)


def flood_datagrams(kind: str, n: int, seed: int) -> Iterable[bytes]:
    """n random and mutated datagrams for `kind` (leader, feedback, mavlink), half of each."""
    rng = random.Random(seed)
    if kind == "leader":
        base = [REFERENCE.pack(1, 0.001, 0, 0, 0, 0, 0, 0, *POSE, -7.0)]
    elif kind == "feedback":
        base = [FEEDBACK.pack(1, *([0.0] * 6), *POSE, *([0.0] * 24))]
    else:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        base = [bytes(mav.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)),
                bytes(mav.heartbeat_encode(2, 3, 209, 5, 4).pack(mav)),
                bytes(mav.global_position_int_encode(1, 1, 2, 3, 4, 5, 6, 7, 8).pack(mav))]
    specials = [struct.pack("<f", v) for v in (math.nan, math.inf, -math.inf, 3.0e38, -3.0e38, 1e6, -1e6)]
    size = REFERENCE_SIZE if kind == "leader" else FEEDBACK_SIZE if kind == "feedback" else 0
    for i in range(n):
        r = rng.random()
        if i % 2 == 0:  # random
            ln = size if (r < 0.3 and size) else rng.randrange(0, 300)
            yield rng.randbytes(ln)
            continue
        b = bytearray(rng.choice(base))
        if r < 0.4:  # flip bytes
            for _ in range(rng.randrange(1, 5)):
                b[rng.randrange(len(b))] = rng.randrange(256)
        elif r < 0.8 and len(b) >= 5:  # a float field replaced by a special or huge value
            off = 1 + 4 * rng.randrange((len(b) - 1) // 4)
            b[off:off + 4] = rng.choice(specials)
        elif r < 0.9:  # truncated or extended
            b = b[:rng.randrange(len(b))] if rng.random() < 0.5 else b + rng.randbytes(rng.randrange(1, 40))
        else:  # a mode byte / header changed
            b[0] = rng.randrange(256)
        yield bytes(b)


def flood_main(a: argparse.Namespace) -> None:
    """Send --count datagrams (random and mutated) to --to, as fast as possible, within --max-time.

    `--source-port P` sends every other datagram from port P (SO_REUSEPORT: the locked leader's
    own address), the rest from a foreign port."""
    host, port = a.to.rsplit(":", 1)
    to = (host, int(port))
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM)]
    if a.source_port:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.bind(("127.0.0.1", a.source_port))
        socks.append(s)
    t0 = clock()
    sent = errors = 0
    for i, d in enumerate(flood_datagrams(a.kind, a.count, a.seed)):
        try:
            socks[i % len(socks)].sendto(d, to)
            sent += 1
        except OSError:
            errors += 1
        if i % 1000 == 0 and clock() - t0 > a.max_time:
            break
    dt = clock() - t0
    print(json.dumps({"sent": sent, "errors": errors, "seconds": dt}), flush=True)


# ------------------------------------------------------------------ a whole flight


class Flight:
    """The load generator, the baseline, the product and its clients, started in that order.

    Args:
        record: the recorder on.
        baseline: "relay" (the teleop baseline), "mavfwd" (with a MAVLink tap) or None.
        dashboards, viser: how many clients of each.
    """

    def __init__(self, record: bool = True, baseline: str | None = "relay", dashboards: int = 2,
                 viser: int = 1, extra_config: str = "", sim: bool = True, mavlink_rates: str = "full") -> None:
        self.procs = Procs()
        tap = baseline == "mavfwd"
        self.gen = LoadGen(self.procs, tap=tap)
        self.baseline_port: int | None = None
        self.baseline_http: int | None = None  # the relay baseline's stop/start API (bench_commands.py)
        mavlink_out: list[str] = []
        if baseline == "relay":
            ports = spawn_baseline(self.procs, "relay", self.gen.addr("baseline_follower"))
            self.baseline_port, self.baseline_http = ports["port"], ports["http"]
        elif baseline == "mavfwd":
            self.baseline_port = spawn_baseline(self.procs, "mavfwd", self.gen.addr("mav_out_baseline"))["port"]
            mavlink_out = [f"udpout:127.0.0.1:{self.gen.info['mav_out_product']}"]
        self.product = Product(self.procs, licas=self.gen.addr("product_follower"),
                               licas_keepalive=self.gen.addr("keepalive"), record=record,
                               mavlink_out=mavlink_out,
                               sim_mavlink_port=int(self.gen.info["tap_in"]) if tap else None,
                               extra_config=MAVLINK_RATES[mavlink_rates] + extra_config, sim=sim)
        if tap:
            self.gen.call("tap_dest", {"product": self.product.mavlink_port, "baseline": self.baseline_port})
        self.product.start()
        self.clients = Clients(self.procs, self.product, dashboards, viser)
        self.clients.wait_ready()
        log(f"clients connected: {self.clients.line()}")
        targets = {"product": self.product.leader_port}
        if baseline == "relay":
            targets["baseline"] = self.baseline_port  # type: ignore[assignment]
        self.gen.call("targets", targets)
        self.gen.call("feedback_to", self.product.feedback_port)

    def start_teleop(self, rate_hz: float) -> None:
        """Leader streaming at rate_hz, teleop enabled through the API, tracking."""
        self.gen.call("rate", rate_hz)
        self.product.enable_teleop()
        log("teleop tracking (enabled through POST /api/teleop/enable)")

    def measure(self, seconds: float, label: str, progress_s: float = 5.0, trace: bool = False,
                on_tick: Callable[[float], None] | None = None) -> dict[str, Any]:
        """One measurement window of `seconds`, with a progress line every progress_s."""
        self.gen.call("window", trace)
        t0 = clock()
        next_p = t0 + progress_s
        while True:
            now = clock()
            if now - t0 >= seconds:
                break
            if on_tick is not None:
                on_tick(now - t0)
            if now >= next_p:
                p = self.gen.call("peek")
                parts = [f"{label} {now - t0:5.0f}/{seconds:.0f} s"]
                for n in ("product", "baseline"):
                    if n in p and "sent" in p[n]:
                        parts.append(f"{n} {p[n]['got']}/{p[n]['sent']} p99 {fmt(p[n]['p99'])} us")
                if "tap" in p:
                    for n in ("product", "baseline"):
                        if n in p["tap"]:
                            d = p["tap"][n]
                            parts.append(f"mavlink {n} {d['got']}/{d['sent']} p99 {fmt(d['p99'])} us")
                log(", ".join(parts))
                next_p += progress_s
            time.sleep(min(0.2, max(0.0, t0 + seconds - clock())))
        return self.gen.call("end", 1.0)  # type: ignore[no-any-return]  # a late sample is not a drop

    def close(self, keep: bool = False) -> None:
        """Stop every process; remove the work directory (recording, logs) unless keep."""
        self.procs.cleanup()
        if keep:
            log(f"kept {self.product.workdir} (logs, recording)")
        else:
            shutil.rmtree(self.product.workdir, ignore_errors=True)


def add_flight_args(ap: argparse.ArgumentParser) -> None:
    """The flags every product bench shares."""
    ap.add_argument("--mavlink-rates", choices=sorted(MAVLINK_RATES), default="full",
                    help="stream rates the ground station asks the simulated aircraft for: full "
                         "(ArduPilot's fast rates, ~310 msg/s; default) or default (the product's, ~80 msg/s)")
    ap.add_argument("--keep", action="store_true", help="keep the work directory (logs, recording)")
    ap.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                    help="a setting for the ground station's config file, TOML value syntax, e.g. "
                         "--set mqtt.embedded_broker='\"thread\"' to compare with the default (repeatable)")


def settings_toml(items: list[str]) -> str:
    """`--set TABLE.KEY=VALUE` items as TOML tables (the value in TOML syntax)."""
    tables: dict[str, list[str]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        table, dot, name = key.strip().rpartition(".")
        if not sep or not dot or not table or not name:
            raise SystemExit(f"--set {item!r}: expected TABLE.KEY=VALUE, e.g. mqtt.embedded_broker=\"thread\"")
        tables.setdefault(table, []).append(f"{name} = {value.strip()}")
    return "".join(f"\n[{t}]\n" + "\n".join(lines) + "\n" for t, lines in tables.items())


def teleop_stats(state: dict[str, Any]) -> dict[str, Any]:
    return state.get("teleop_stats") or {}


def restarts(state: dict[str, Any]) -> dict[str, int]:
    """Tasks of /api/state that restarted, name -> restarts."""
    return {t.get("name", "?"): int(t.get("restarts", 0)) for t in state.get("tasks", [])
            if t.get("restarts", 0)}


def main_loop_line(state: dict[str, Any]) -> str:
    """The product's main loop as `/api/state` reports it: the lag probe, and the relay's
    "main silent" holds (each one stopped the arms until the operator enabled again)."""
    lp = state.get("loop") or {}
    ts = state.get("teleop_stats") or {}

    def f(key: str, digits: int = 1) -> str:
        v = lp.get(key)
        return "-" if v is None else fmt(float(v), digits)

    return (f"main loop lag p99 {f('p99_ms')} ms, worst {f('worst_ms')} ms "
            f"(last {f('window_s', 0)} s), max ever {f('max_ever_ms')} ms; "
            f"relay holds for a silent main: {ts.get('main_lost', '?')}")


# ------------------------------------------------------------------ tables


def ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(a) and math.isfinite(b) else math.nan


def fmt(v: float, digits: int = 0) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def latency_table(rows: list[tuple[str, str, dict[str, float], int, int]], base_name: str = "baseline") -> str:
    """rows: (group, system, summary, sent, dropped); ratios to the group's `base_name` row."""
    head = (f"{'':>8} {'system':>9} {'sent':>7} {'n':>7} {'p50 us':>8} {'p99 us':>8} {'p99.9 us':>9} {'max us':>8} "
            f"{'drops':>6} {'p50 x':>6} {'p99 x':>6} {'p99.9 x':>7} {'max x':>6}")
    lines = [head]
    bases = {g: s for g, n, s, _, _ in rows if n == base_name}
    for g, n, s, sent, dropped in rows:
        b = bases.get(g)
        rs = ["" if n == base_name or b is None else fmt(ratio(s[k], b[k]), 2) for k in ("p50", "p99", "p99.9", "max")]
        lines.append(f"{g:>8} {n:>9} {sent:>7} {s['n']:>7} {fmt(s['p50']):>8} {fmt(s['p99']):>8} {fmt(s['p99.9']):>9} "
                     f"{fmt(s['max']):>8} {dropped:>6} {rs[0]:>6} {rs[1]:>6} {rs[2]:>7} {rs[3]:>6}")
    return "\n".join(lines)


def check(label: str, ok: bool, detail: str) -> str:
    return f"  [{'PASS' if ok else 'FAIL'}] {label}: {detail}"


# ------------------------------------------------------------------ children entry point


def main() -> None:
    ap = argparse.ArgumentParser(description="bench harness children (used by the bench scripts)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("relay")
    p.add_argument("--to", required=True)
    p = sub.add_parser("mavfwd")
    p.add_argument("--to", required=True)
    p = sub.add_parser("ws-client")
    p.add_argument("--url", required=True)
    p.add_argument("--kind", choices=["dashboard", "viser"], required=True)
    p.add_argument("--stats", required=True)
    p = sub.add_parser("flood")
    p.add_argument("--kind", choices=["leader", "feedback", "mavlink"], required=True)
    p.add_argument("--to", required=True)
    p.add_argument("--count", type=int, default=10**6)
    p.add_argument("--max-time", type=float, default=120.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--source-port", type=int, default=0)
    a = ap.parse_args()
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    {"relay": relay_main, "mavfwd": mavfwd_main, "ws-client": ws_client_main, "flood": flood_main}[a.cmd](a)


if __name__ == "__main__":
    main()
