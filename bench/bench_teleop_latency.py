"""Leader -> follower latency through the teleop relay, beside two baselines, at 100/500/1000 Hz.

Three systems carry the same ECI mode-1 stream from a simulated leader to a simulated follower:

- direct: the leader's socket sends straight to the follower's (the kernel's loopback floor);
- relay: a minimal asyncio `DatagramProtocol` relay (`sock.send(data)` in `datagram_received`),
  in its own process;
- groundstation: a `GroundStation` with the teleop service in tracking state (validation,
  source gate, limits, speed limit, re-encode, send, then the bus publishing), in its own process.
  It also receives 100 Hz LiCAS feedback (decoded, published at 50 Hz) and runs its keep-alive,
  link watch and HTTP server, as in flight; `--with-sim-mavlink` adds a MAVLink stream (a vehicle's
  mix at full ArduPilot rates) into the same ground station from a third process.

The load generator (leader sender + follower receiver + feedback sender) is this process, one
thread, sleeping in `select` between sends (no spin-wait, no GIL hand-off between threads). Each
packet's `timeStamp` is its sequence number, which the relay passes through; latency is the
receive time minus the send time on this process's clock. Drops: sent but never received.

Runs are interleaved (direct, relay, groundstation for each rate, `--reps` times) so load changes
on this shared machine hit all three alike; the table gives the median over repetitions of each
run's percentiles, and the ratios to the minimal relay measured in the same run.

    python bench/bench_teleop_latency.py                    # ~40 s: 3 s per system and rate
    python bench/bench_teleop_latency.py --duration 60      # the full figure (~10 min)
    python bench/bench_teleop_latency.py --with-sim-mavlink
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import select
import socket
import statistics
import struct
import subprocess
import sys
import time
from typing import Any

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from devices.licas.codec import FEEDBACK, REFERENCE  # noqa: E402

POSE = (0.3, 0.1, 0.0, 0.5, 0.3, -0.1, 0.0, 0.5)
TS_OFFSET = 61  # timeStamp: the last float of the 65-byte reference


# ------------------------------------------------------------------ systems under test (children)


async def serve_relay(follower: tuple[str, int]) -> None:
    """The minimal asyncio UDP relay: the baseline any relay in Python pays."""
    loop = asyncio.get_running_loop()
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out.connect(follower)
    out.setblocking(False)

    class Relay(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: Any) -> None:
            try:
                out.send(data)
            except OSError:
                pass

    transport, _ = await loop.create_datagram_endpoint(Relay, local_addr=("127.0.0.1", 0))
    print(json.dumps({"leader_port": transport.get_extra_info("sockname")[1]}), flush=True)
    await asyncio.Event().wait()


async def serve_gs(follower: tuple[str, int], keepalive: tuple[str, int], mavlink_port: int | None,
                   dashboard: bool = False) -> None:
    """A ground station with the teleop service, enabled as soon as feedback arrives."""
    from groundstation.app import GroundStation
    from groundstation.core import config as config
    from groundstation.core.messages import TeleopCommand

    services = ["groundstation.teleop"]
    overrides: dict[str, Any] = {
        "leader": "127.0.0.1:0", "licas_feedback": "127.0.0.1:0",
        "licas": f"{follower[0]}:{follower[1]}", "licas_keepalive": f"{keepalive[0]}:{keepalive[1]}",
        "http": "127.0.0.1:0",
    }
    if dashboard:
        services.append("groundstation.dashboard")  # builds and sends 25 Hz frames to the client
    if mavlink_port is not None:
        services.insert(0, "groundstation.vehicle")
        overrides["mavlink"] = f"udpin:127.0.0.1:{mavlink_port}"
    cfg = config.load(env={}, overrides=overrides)
    gs = GroundStation(cfg, services=services)
    await gs.start()
    if os.environ.get("BENCH_GC_FREEZE"):
        import gc

        gc.freeze()
    tel = gs.services["teleop"]
    print(json.dumps({"leader_port": tel.leader_port, "feedback_port": tel.feedback_port,
                      "http_port": gs.http_port}), flush=True)
    if os.environ.get("BENCH_LAG"):
        gs.supervisor.start("bench.lag", _lag_monitor)
    while True:
        if tel.state in ("disabled", "estop") and tel.feedback_fresh():
            await gs.bus.request("cmd/teleop", TeleopCommand("enable", source="bench"))
        await asyncio.sleep(0.05)


async def _lag_monitor() -> None:
    """Diagnostics: loop stalls > 5 ms, with the CPU time this process got during each."""
    while True:
        w0, c0 = time.perf_counter(), time.process_time()
        await asyncio.sleep(0.001)
        w, c = time.perf_counter() - w0, time.process_time() - c0
        if w > 0.005:
            print(f"stall {w * 1e3:.1f} ms, cpu {c * 1e3:.1f} ms", file=sys.stderr, flush=True)


def serve_dashboard_client(http_port: int, seconds: float) -> None:
    """A dashboard's WebSocket client reading every frame, as an operator's browser does."""
    import websockets.sync.client as wsc

    t0 = time.perf_counter()
    frames = 0
    with wsc.connect(f"ws://127.0.0.1:{http_port}/ws", max_size=None) as ws:
        while time.perf_counter() - t0 < seconds:
            ws.recv(timeout=5)
            frames += 1
    print(json.dumps({"dashboard_frames": frames}), file=sys.stderr, flush=True)


def serve_mavlink(port: int, seconds: float) -> None:
    """A vehicle's MAVLink mix at full ArduPilot rates (ATTITUDE 200 Hz, positions 50 Hz, ...)."""
    from pymavlink.dialects.v20 import ardupilotmega as mavlink

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t0 = time.perf_counter()
    i = 0
    while time.perf_counter() - t0 < seconds:
        t_ms = i * 5
        msgs = [mav.attitude_encode(t_ms, 0.01, -0.02, 1.0, 0.1, 0.2, 0.3)]
        if i % 4 == 0:
            msgs.append(mav.local_position_ned_encode(t_ms, 1.0, 2.0, -2.0, 0.1, 0.2, 0.0))
            msgs.append(mav.global_position_int_encode(t_ms, 557855000, 125211000, 12000, 2000, 1, 2, 3, 9000))
        if i % 200 == 0:
            msgs.append(mav.heartbeat_encode(2, 3, 209, 5, 4))
        if i % 20 == 0:
            msgs.append(mav.sys_status_encode(0, 0, 0, 250, 24500, 2200, 80, 0, 0, 0, 0, 0, 0))
        for m in msgs:
            sock.sendto(m.pack(mav), ("127.0.0.1", port))
        i += 1
        time.sleep(max(0.0, t0 + i * 0.005 - time.perf_counter()))


# ------------------------------------------------------------------ load generator


class LoadGen:
    """Leader sender, follower receiver and feedback sender, in one thread."""

    def __init__(self) -> None:
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.rx.bind(("127.0.0.1", 0))
        self.rx.setblocking(False)
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.tx.bind(("127.0.0.1", 0))
        self.fb = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ka = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # keep-alives land here, unread
        self.ka.bind(("127.0.0.1", 0))
        self.feedback = FEEDBACK.pack(1, *([0.0] * 6), *POSE, *([0.0] * 24))
        self.feedback_to: tuple[str, int] | None = None
        self.seq = 1

    @property
    def follower(self) -> tuple[str, int]:
        return self.rx.getsockname()

    def run(self, to: tuple[str, int], rate_hz: float, duration_s: float, drain_s: float = 0.2
            ) -> tuple[list[float], int, int]:
        """Stream for `duration_s`; (latencies s, sent, dropped)."""
        period = 1.0 / rate_hz
        n = int(duration_s * rate_hz)
        first = self.seq
        self.seq += n + 1
        sent_at: dict[int, float] = {}
        lat: list[float] = []
        t0 = time.perf_counter()
        next_fb = t0
        k = 0
        end = None
        pack = REFERENCE.pack
        while True:
            now = time.perf_counter()
            if k < n and now >= t0 + k * period:
                seq = first + k
                data = pack(1, period, 0, 0, 0, 0, 0, 0, *POSE, float(seq))
                sent_at[seq] = time.perf_counter()
                self.tx.sendto(data, to)
                k += 1
                if k == n:
                    end = time.perf_counter() + drain_s
            if self.feedback_to is not None and now >= next_fb:
                self.fb.sendto(self.feedback, self.feedback_to)
                next_fb += 0.01
            if end is not None and now >= end:
                break
            wake = t0 + k * period if k < n else end
            assert wake is not None
            timeout = max(0.0, min(wake, next_fb) - time.perf_counter())
            r, _, _ = select.select([self.rx], [], [], timeout)
            if r:
                while True:
                    try:
                        data = self.rx.recv(2048)
                    except BlockingIOError:
                        break
                    t_rx = time.perf_counter()
                    if len(data) != 65:
                        continue
                    seq = int(struct.unpack_from("<f", data, TS_OFFSET)[0])
                    t_tx = sent_at.pop(seq, None)  # pop: an aligning duplicate counts once
                    if t_tx is not None:
                        lat.append(t_rx - t_tx)
        return lat, n, len(sent_at)

    def warm(self, to: tuple[str, int], rate_hz: float, seconds: float = 0.6) -> None:
        self.run(to, rate_hz, seconds, drain_s=0.05)


def cpu_cost(n: int = 20000, rounds: int = 5) -> None:
    """In-process cost of one leader datagram: our callback against the minimal relay's."""
    import gc

    from groundstation.app import GroundStation
    from groundstation.core import config as config
    from groundstation.core.messages import TeleopCommand

    async def run() -> tuple[list[float], list[float]]:
        sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sink.bind(("127.0.0.1", 0))
        to = f"127.0.0.1:{sink.getsockname()[1]}"
        cfg = config.load(env={}, overrides={"leader": "127.0.0.1:0", "licas_feedback": "127.0.0.1:0",
                                             "licas": to, "licas_keepalive": to, "http": "127.0.0.1:0"})
        gs = GroundStation(cfg, services=["groundstation.teleop"])
        await gs.start()
        tel = gs.services["teleop"]
        tel.on_feedback_datagram(FEEDBACK.pack(1, *([0.0] * 6), *POSE, *([0.0] * 24)), ("127.0.0.1", 1))
        pkt = REFERENCE.pack(1, 0.001, 0, 0, 0, 0, 0, 0, *POSE, 1.0)
        addr = ("127.0.0.1", 5)
        tel.on_leader_datagram(pkt, addr)
        await gs.bus.request("cmd/teleop", TeleopCommand("enable"))
        await asyncio.sleep(0.05)
        assert tel.state == "tracking", tel.state
        sub = gs.bus.subscribe("teleop/*")  # one consumer, as the dashboard has
        out = tel.ref_sock
        ours, base = [], []
        for _ in range(rounds):
            gc.collect()
            t0 = time.perf_counter()
            for _ in range(n):
                out.send(pkt)  # the minimal relay's datagram_received: one send
            base.append((time.perf_counter() - t0) / n)
            t0 = time.perf_counter()
            for _ in range(n):
                tel.on_leader_datagram(pkt, addr)
            ours.append((time.perf_counter() - t0) / n)
            sub.drain()
        await gs.stop()
        sink.close()
        return ours, base

    ours, base = asyncio.run(run())
    o, b = statistics.median(ours) * 1e6, statistics.median(base) * 1e6
    print(f"CPU per leader datagram (in process, median of {rounds} x {n}): ours {o:.1f} us "
          f"(validate, gate, limits, pack, send, then 2 bus publishes), minimal relay's send {b:.1f} us, "
          f"ratio {o / b:.1f}; socket read and loop wake-up excluded on both sides")


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return math.nan
    s = sorted(xs)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))]


def spawn(args: list[str]) -> tuple[subprocess.Popen[str], dict[str, Any]]:
    p = subprocess.Popen([sys.executable, os.path.abspath(__file__), *args], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None
    line = p.stdout.readline()
    if not line:
        raise SystemExit(f"child {args} did not start")
    return p, json.loads(line)


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return int(port)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=3.0, help="seconds per system and rate (60: full figure)")
    ap.add_argument("--reps", type=int, default=1, help="interleaved repetitions")
    ap.add_argument("--rates", default="100,500,1000", help="leader rates, Hz")
    ap.add_argument("--with-sim-mavlink", action="store_true",
                    help="also stream a vehicle's MAVLink (full rates) into the ground station")
    ap.add_argument("--with-dashboard", action="store_true",
                    help="the ground station also serves the dashboard, with one WebSocket client reading it")
    ap.add_argument("--serve", choices=["relay", "gs", "mavlink", "dashboard"], help=argparse.SUPPRESS)
    ap.add_argument("--http-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--follower", help=argparse.SUPPRESS)
    ap.add_argument("--keepalive", help=argparse.SUPPRESS)
    ap.add_argument("--mavlink-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=3600.0, help=argparse.SUPPRESS)
    a = ap.parse_args()

    if a.serve == "mavlink":
        serve_mavlink(a.mavlink_port, a.seconds)
        return
    if a.serve == "dashboard":
        serve_dashboard_client(a.http_port, a.seconds)
        return
    if a.serve:
        host, port = a.follower.rsplit(":", 1)
        follower = (host, int(port))
        if a.serve == "relay":
            asyncio.run(serve_relay(follower))
        else:
            kh, kp = a.keepalive.rsplit(":", 1)
            asyncio.run(serve_gs(follower, (kh, int(kp)), a.mavlink_port, a.with_dashboard))
        return

    gen = LoadGen()
    fol = f"127.0.0.1:{gen.follower[1]}"
    children: list[subprocess.Popen[str]] = []
    try:
        relay_p, relay = spawn(["--serve", "relay", "--follower", fol])
        children.append(relay_p)
        gs_args = ["--serve", "gs", "--follower", fol, "--keepalive", f"127.0.0.1:{gen.ka.getsockname()[1]}"]
        mav_port = None
        if a.with_sim_mavlink:
            mav_port = free_port()
            gs_args += ["--mavlink-port", str(mav_port)]
        if a.with_dashboard:
            gs_args.append("--with-dashboard")
        gs_p, gs = spawn(gs_args)
        children.append(gs_p)
        if a.with_dashboard:
            children.append(subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", "dashboard",
                                              "--http-port", str(gs["http_port"])], text=True))
        if mav_port is not None:
            children.append(subprocess.Popen([sys.executable, os.path.abspath(__file__), "--serve", "mavlink",
                                              "--mavlink-port", str(mav_port)], text=True))
        gen.feedback_to = ("127.0.0.1", gs["feedback_port"])
        systems = {
            "direct": gen.follower,
            "relay": ("127.0.0.1", relay["leader_port"]),
            "groundstation": ("127.0.0.1", gs["leader_port"]),
        }
        gen.warm(systems["groundstation"], 100, 1.5)  # feedback, enable, align
        rates = [float(r) for r in a.rates.split(",")]
        results: dict[tuple[float, str], list[tuple[list[float], int, int]]] = {}
        print(f"leader -> follower over loopback, {a.duration:g} s per run, {a.reps} rep(s); "
              f"shared 2-core machine: expect noise{' ; with MAVLink load' if mav_port else ''}"
              f"{' ; with a dashboard client' if a.with_dashboard else ''}",
              flush=True)
        for _ in range(a.reps):
            for rate in rates:
                for name, to in systems.items():
                    gen.warm(to, rate)
                    results.setdefault((rate, name), []).append(gen.run(to, rate, a.duration))
        print(f"{'rate':>6} {'system':>14} {'p50 us':>8} {'p99 us':>8} {'p99.9 us':>9} {'max us':>8} "
              f"{'drops':>6} {'sent':>7} {'p50/relay':>9} {'p99/relay':>9}")
        for rate in rates:
            base: dict[str, float] = {}
            for name in systems:
                runs = results[(rate, name)]
                p50 = statistics.median(pct(r[0], 50) for r in runs) * 1e6
                p99 = statistics.median(pct(r[0], 99) for r in runs) * 1e6
                p999 = statistics.median(pct(r[0], 99.9) for r in runs) * 1e6
                mx = max(max(r[0], default=math.nan) for r in runs) * 1e6
                drops = sum(r[2] for r in runs)
                sent = sum(r[1] for r in runs)
                if name == "relay":
                    base = {"p50": p50, "p99": p99}
                r50 = f"{p50 / base['p50']:.2f}" if base else "-"
                r99 = f"{p99 / base['p99']:.2f}" if base else "-"
                print(f"{rate:>6.0f} {name:>14} {p50:>8.0f} {p99:>8.0f} {p999:>9.0f} {mx:>8.0f} "
                      f"{drops:>6} {sent:>7} {r50:>9} {r99:>9}", flush=True)
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{gs['http_port']}/api/state", timeout=5) as resp:
            snap = json.loads(resp.read())
        st = snap["teleop_stats"]
        # the leader pauses between runs (the other systems' turns): one hold per ground station run
        # is expected; more mean a stall > 100 ms during a run (samples until the re-alignment are
        # not forwarded: they are the drops above)
        stalls = st["holds"] - (len(rates) * a.reps + 1)
        print(f"ground station: forwarded {st['forwarded']}, aligning refs {st['aligning_refs']}, "
              f"holds within runs {stalls}, "
              f"rejected {st['leader_rejected']}, send errors {st['send_errors']}; MAVLink link rx "
              f"{snap['links']['mavlink']['rx']} ({snap['links']['mavlink']['rate_hz']:.0f} Hz)")
        cpu_cost()
    finally:
        for p in children:
            p.terminate()
        for p in children:
            try:
                p.wait(timeout=3)
            except subprocess.TimeoutExpired:
                p.kill()


if __name__ == "__main__":
    main()
