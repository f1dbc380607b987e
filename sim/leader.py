"""The simulated LiCAS AC1 leader: the operator's puppet arms, streaming ECI mode-1 references.

Patterns: `"cycle"` (reach, grasp, lift, release, return; 10 s), `"sines"` (sums of slow sines
well inside the A1 limits), `"fixed"` (hold `pose`, settable at run time) or a CSV replay
(`csv=PATH`, columns `t,qL1..qL4,qR1..qR4`, rad, a header line allowed, looped). Joint vectors
follow the convention of `sim/licas.py`.

    leader = LeaderSim(to=("127.0.0.1", port), rate_hz=100, pattern="cycle")
    await leader.start(); ...; leader.pause(); ...; await leader.stop()
"""

from __future__ import annotations

import asyncio
import csv
import math
import time
from collections.abc import Iterable
from pathlib import Path

from groundstation.devices.licas.codec import MODE_JOINT_POSITION, pack_reference
from groundstation.devices.udp import open_sender, send_quietly

Pose = tuple[tuple[float, float, float, float], tuple[float, float, float, float]]
D = math.pi / 180.0

# (time s, left q1..q4, right q1..q4), deg; right q2 mirrored
# Timed so no joint moves faster than ~0.45 rad/s: an operator's pace, and slower than the
# relay's 0.5 rad/s alignment, so re-aligning after a hold catches up with the leader.
_CYCLE: list[tuple[float, tuple[float, ...], tuple[float, ...]]] = [
    (0.0, (0, 5, 0, 10), (0, -5, 0, 10)),        # rest
    (3.5, (50, 12, 0, 40), (50, -12, 0, 40)),    # reach
    (5.5, (50, -5, 0, 45), (50, 5, 0, 45)),      # grasp (inwards)
    (8.0, (70, -5, 0, 55), (70, 5, 0, 55)),      # lift
    (10.0, (60, 15, 0, 40), (60, -15, 0, 40)),   # release (outwards)
    (14.0, (0, 5, 0, 10), (0, -5, 0, 10)),       # back to rest
]


def _smooth(a: float) -> float:
    return 0.5 - 0.5 * math.cos(math.pi * min(max(a, 0.0), 1.0))


def load_csv(path: str | Path) -> list[tuple[float, ...]]:
    """Rows (t, qL1..qL4, qR1..qR4) of a replay file, t increasing.

    Raises:
        ValueError: naming the line that is wrong.
    """
    rows: list[tuple[float, ...]] = []
    with open(path, newline="", encoding="utf-8") as f:
        for n, row in enumerate(csv.reader(f), start=1):
            if not row or row[0].lstrip().startswith("#"):
                continue
            try:
                vals = tuple(float(x) for x in row)
            except ValueError:
                if n == 1:
                    continue  # the header
                raise ValueError(f"{path}:{n}: not numbers: {row!r}") from None
            if len(vals) != 9 or not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{path}:{n}: expected 9 finite values t,qL1..qL4,qR1..qR4")
            if rows and vals[0] <= rows[-1][0]:
                raise ValueError(f"{path}:{n}: t must increase")
            rows.append(vals)
    if len(rows) < 2:
        raise ValueError(f"{path}: needs at least 2 rows")
    return rows


class LeaderSim:
    """The AC1 leader.

    Args:
        to: where the stream goes (the ground station's leader port).
        rate_hz: packets per second.
        pattern: "cycle", "sines" or "fixed" (ignored with `csv`).
        csv: a replay file (t,qL1..qL4,qR1..qR4).
        local: address to send from (port 0: ephemeral; read `local_port`).
        pose: the "fixed" pose ((qL1..4), (qR1..4)), rad.
        csv_path: the same as `csv` (the name `sim/world.py` uses).
    """

    def __init__(
        self,
        to: tuple[str, int] = ("127.0.0.1", 25000),
        rate_hz: float = 100.0,
        pattern: str = "cycle",
        csv: str | Path | None = None,
        local: tuple[str, int] = ("127.0.0.1", 0),
        pose: Pose = ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)),
        csv_path: str | Path | None = None,
    ) -> None:
        csv = csv if csv is not None else csv_path
        if pattern not in ("cycle", "sines", "fixed"):
            raise ValueError(f"pattern {pattern!r}: use cycle, sines or fixed")
        if not (math.isfinite(rate_hz) and 0 < rate_hz <= 5000):
            raise ValueError("rate_hz must be in (0, 5000]")
        self.to = to
        self.rate_hz = rate_hz
        self.pattern = pattern
        self.rows = load_csv(csv) if csv is not None else None
        self.local = local
        self.pose = pose
        self.sent = 0
        self.paused = False
        self._sock = None
        self._task: asyncio.Task[None] | None = None
        self._t0 = 0.0

    @property
    def local_port(self) -> int:
        """The port the stream is sent from (after `start`)."""
        if self._sock is None:
            raise RuntimeError("LeaderSim is not started")
        return int(self._sock.getsockname()[1])

    def pose_at(self, t: float) -> Pose:
        """The leader's pose `t` s after start, rad."""
        if self.rows is not None:
            return self._replay(t)
        if self.pattern == "fixed":
            return self.pose
        if self.pattern == "sines":
            amp = (25, 15, 20, 30)
            cen = (30, 25, 0, 45)
            ql = tuple(D * (cen[j] + amp[j] * (0.7 * math.sin(0.4 * t + j) + 0.3 * math.sin(0.9 * t + 2 * j)))
                       for j in range(4))
            qr = tuple(D * ((cen[j] if j != 1 else -cen[j]) + amp[j] * (
                0.7 * math.sin(0.4 * t + j + 1.0) + 0.3 * math.sin(0.9 * t + 2 * j + 0.5))) for j in range(4))
            return ql, qr  # type: ignore[return-value]
        period = _CYCLE[-1][0]
        tc = t % period
        for (ta, la, ra), (tb, lb, rb) in zip(_CYCLE, _CYCLE[1:], strict=False):
            if ta <= tc <= tb:
                a = _smooth((tc - ta) / (tb - ta))
                ql = tuple(D * (x + a * (y - x)) for x, y in zip(la, lb, strict=True))
                qr = tuple(D * (x + a * (y - x)) for x, y in zip(ra, rb, strict=True))
                return ql, qr  # type: ignore[return-value]
        return self._cycle_rest()

    @staticmethod
    def _cycle_rest() -> Pose:
        _, la, ra = _CYCLE[0]
        return tuple(D * x for x in la), tuple(D * x for x in ra)  # type: ignore[return-value]

    def _replay(self, t: float) -> Pose:
        rows = self.rows
        assert rows is not None
        t0, t1 = rows[0][0], rows[-1][0]
        tc = t0 + (t % (t1 - t0))
        lo, hi = 0, len(rows) - 1
        while hi - lo > 1:  # bisect: the segment holding tc
            mid = (lo + hi) // 2
            if rows[mid][0] <= tc:
                lo = mid
            else:
                hi = mid
        a, b = rows[lo], rows[hi]
        w = (tc - a[0]) / (b[0] - a[0])
        q = [x + w * (y - x) for x, y in zip(a[1:], b[1:], strict=True)]
        return (q[0], q[1], q[2], q[3]), (q[4], q[5], q[6], q[7])

    def datagram(self, t: float) -> bytes:
        """The 65-byte ECI mode-1 packet of time `t` (timeStamp = t)."""
        ql, qr = self.pose_at(t)
        return pack_reference(MODE_JOINT_POSITION, 1.0 / self.rate_hz, ql, qr, timestamp=t)

    def pause(self) -> None:
        """Go silent (the operator let go, a cable fell out) until `resume`."""
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    async def start(self) -> None:
        """Open the socket and start streaming."""
        self._sock = open_sender(self.to, self.local)  # type: ignore[assignment]
        self._t0 = time.monotonic()
        self._task = asyncio.get_running_loop().create_task(self._run(), name="leader-sim")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
            self._task = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    async def __aenter__(self) -> LeaderSim:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.rate_hz
        next_t = loop.time()
        while True:
            if not self.paused and self._sock is not None:
                if send_quietly(self._sock, self.datagram(time.monotonic() - self._t0)):
                    self.sent += 1
            next_t += period
            delay = next_t - loop.time()
            if delay < -10 * period:  # stalled: restart the schedule rather than burst
                next_t = loop.time()
            await asyncio.sleep(max(delay, 0.0))


def poses_within(pose: Pose, lo: Iterable[float], hi: Iterable[float]) -> bool:
    """True if both arms' joints lie within [lo, hi] (8 values each, rad)."""
    q = list(pose[0]) + list(pose[1])
    return all(a <= x <= b for x, a, b in zip(q, lo, hi, strict=True))
