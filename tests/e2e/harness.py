"""Real processes and real sockets for the fault and flood tests (tests/e2e/test_faults.py,
tests/e2e/test_floods.py, tests/teleop/test_teleop_process.py).

Everything here talks to the product only through its public ports: the CLI (`groundstation
run`, `sim`, `vsl-node`), HTTP, UDP (the ECI wire formats) and MQTT, so the tests survive
internal refactors (the relay moving into its own process, for one).

- `GsProcess`: `groundstation run` on ephemeral ports, killable with -9 and restartable on the
  same ports; its output goes to a file (a pipe nobody reads would block it).
- `Follower`: a stub of the LiCAS control program: receives the ECI references (and records
  each with its arrival time), answers with feedback that echoes the last reference (so
  aligning converges), counts the keep-alives and op-codes.
- `Leader`: a stub of the AC1 leader streaming mode-1 references from one socket.
- `check_reference`: what a valid reference to the arms is (size, mode, finite, joint limits).
"""

from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time
from typing import Any

from groundstation.devices.licas.codec import FEEDBACK, OPCODE, REFERENCE, pack_reference
from tests.support.ports import free_tcp_port as free_port  # noqa: F401 - re-exported
from tests.support.ports import free_udp_port  # noqa: F401 - re-exported
from tests.support.procs import GsProcess, Ports, Process, env, http, sim_args  # noqa: F401 - re-exported
from tests.support.waiting import wait_for as wait_until  # noqa: F401 - the old name: waits for a truthy value

# LiCAS A1 defaults (docs/interfaces.md): q1..q4 left then right, rad
LO = [math.radians(x) for x in (-90, -20, -90, -150, -90, -90, -90, -150)]
HI = [math.radians(x) for x in (90, 90, 90, 150, 90, 20, 90, 150)]
MAX_SPEED = 6.0  # rad/s


def check_reference(data: bytes) -> str | None:
    """Why `data` is not a valid joint-position reference for the arms (None if it is)."""
    if len(data) != REFERENCE.size:
        return f"size {len(data)}"
    v = REFERENCE.unpack(data)
    if v[0] != 1:
        return f"mode {v[0]}"
    if not all(math.isfinite(x) for x in v[1:]):
        return "non-finite"
    q = v[8:16]
    for i, (x, lo, hi) in enumerate(zip(q, LO, HI, strict=True)):
        if not lo - 1e-5 <= x <= hi + 1e-5:
            return f"joint {i} = {x:.4f} outside [{lo:.4f}, {hi:.4f}]"
    if not 0 < v[1] <= 1.0:
        return f"playTime {v[1]}"
    return None


class Follower:
    """The LiCAS control program's side: references in, feedback out (echoing the reference).

    Args:
        p: the ports (binds `p.licas` and `p.ka`; sends feedback to `p.fb`).
        feedback_hz: feedback rate; `feedback = False` stops it (feedback lost).
    """

    def __init__(self, p: Ports, feedback_hz: float = 200.0, q0: list[float] | None = None) -> None:
        self.p = p
        self.refs: list[tuple[float, bytes]] = []  # (monotonic arrival, datagram)
        self.opcodes: list[tuple[float, int]] = []
        self.q = list(q0 or [0.0] * 8)
        self.feedback = True
        self.feedback_hz = feedback_hz
        self._stop = threading.Event()
        self.ref_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ref_sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.ref_sock.bind(("127.0.0.1", p.licas))
        self.ka_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ka_sock.bind(("127.0.0.1", p.ka))
        self.fb_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (self.ref_sock, self.ka_sock):
            s.settimeout(0.1)
        self._threads = [threading.Thread(target=f, daemon=True)
                         for f in (self._rx_refs, self._rx_ops, self._tx_feedback)]
        for t in self._threads:
            t.start()

    def _rx_refs(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.ref_sock.recv(2048)
            except (TimeoutError, OSError):
                continue
            self.refs.append((time.monotonic(), data))
            if check_reference(data) is None:
                self.q = list(REFERENCE.unpack(data)[8:16])

    def _rx_ops(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.ka_sock.recv(64)
            except (TimeoutError, OSError):
                continue
            if len(data) == OPCODE.size:
                self.opcodes.append((time.monotonic(), OPCODE.unpack(data)[1]))

    def _tx_feedback(self) -> None:
        n = 0
        period = 1.0 / self.feedback_hz
        while not self._stop.is_set():
            if self.feedback:
                n += 1
                q = self.q
                floats = [0.0] * 6 + list(q) + [0.0] * 24
                try:
                    self.fb_sock.sendto(FEEDBACK.pack(n & 0xFF, *floats), ("127.0.0.1", self.p.fb))
                except OSError:
                    pass
            time.sleep(period)

    def refs_since(self, t: float) -> list[bytes]:
        return [d for ts, d in list(self.refs) if ts >= t]

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2)
        for s in (self.ref_sock, self.ka_sock, self.fb_sock):
            s.close()


class Leader:
    """An AC1 leader stub streaming mode-1 references at `rate_hz` from one socket."""

    def __init__(self, p: Ports, rate_hz: float = 200.0, q: list[float] | None = None) -> None:
        self.p = p
        self.q = list(q or [0.1, 0.2, 0.1, 0.3, -0.1, -0.2, -0.1, 0.3])
        self.rate_hz = rate_hz
        self.sending = True
        self.sent = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = self.sock.getsockname()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def datagram(self) -> bytes:
        q = self.q
        return pack_reference(1, 0.005, tuple(q[:4]), tuple(q[4:]), time.time())

    def send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, ("127.0.0.1", self.p.leader))
        except OSError:
            pass

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            if self.sending:
                self.send(self.datagram())
                self.sent += 1
            next_t += period
            d = next_t - time.monotonic()
            if d > 0:
                time.sleep(d)
            else:
                next_t = time.monotonic()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.sock.close()


def enable_and_track(gs: GsProcess, timeout_s: float = 30.0) -> dict[str, Any]:
    """Enable teleop (leader source) and wait for tracking."""
    code, body = gs.post("/api/teleop/enable", {"source": "leader"})
    assert code in (200, 202), (code, body)
    return wait_until(lambda: (s := gs.state())["teleop"]["state"] == "tracking" and s, timeout_s,
                      "teleop tracking")  # type: ignore[no-any-return]


def float_ok(x: Any) -> bool:
    return x is None or isinstance(x, bool | str) or (isinstance(x, int | float) and math.isfinite(x))


def all_finite(obj: Any) -> bool:
    """No NaN/inf anywhere in a JSON value (the HTTP layer would fail to send one anyway)."""
    if isinstance(obj, dict):
        return all(all_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(all_finite(v) for v in obj)
    return float_ok(obj)


def f32(x: float) -> bytes:
    return struct.pack("<f", x)


class MqttWatch:
    """A paho client in its own thread recording every message under `patterns`; it
    reconnects by itself (paho's loop), so it also watches a broker restart."""

    def __init__(self, host: str, port: int, patterns: list[str]) -> None:
        import paho.mqtt.client as mqtt

        self.msgs: list[tuple[float, str, bytes, bool]] = []
        self.connects = 0
        self._patterns = patterns
        self.c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"watch-{os.getpid()}-{id(self):x}")
        self.c.on_connect = self._on_connect
        self.c.on_message = lambda c, u, m: self.msgs.append((time.monotonic(), m.topic, bytes(m.payload),
                                                              bool(m.retain)))
        self.c.reconnect_delay_set(0.1, 0.5)
        self.c.connect_async(host, port, keepalive=5)
        self.c.loop_start()

    def _on_connect(self, c: Any, u: Any, flags: Any, rc: Any, props: Any = None) -> None:
        self.connects += 1
        for p in self._patterns:
            c.subscribe(p, qos=1)

    def since(self, t: float, topic: str) -> list[bytes]:
        return [m[2] for m in list(self.msgs) if m[0] >= t and m[1] == topic]

    def close(self) -> None:
        self.c.loop_stop()
        self.c.disconnect()
