"""The autopilot's boot clock on ours: TIMESYNC probes and SYSTEM_TIME (published as `vehicle/clock`).

A probe is TIMESYNC `tc1 = 0`, `ts1 =` our Unix time in ns; ArduPilot answers `tc1 =` its boot
clock in ns (`micros64() * 1000`), `ts1` echoed. With the answer received at `r`, the boot
epoch on our clock is `(ts1 + r) / 2 - tc1`, good to within half the round trip `r - ts1`; the
estimate kept is the one from the shortest round trip of the last `WINDOW` answers (a queued
datagram only makes a probe look slower). SYSTEM_TIME gives the autopilot's own idea
(`time_unix_usec - time_boot_ms`, its GPS clock; 0 without one). The recorder writes the
estimate in the recording's metadata (`autopilot_clock`); `groundstation export --clock` shows
it, and a dataflash log's `TimeUS` (boot microseconds) goes on our clock by
`boot_unix_s + TimeUS / 1e6` (`export --autopilot-time` does this for the recorded packets,
`recording/autopilot_time.py`; a `.tlog` holds the answers too: `export FLIGHT.tlog --clock`).
With several links, `redundant.py` keeps its own probes (per-link
latency, monotonic `ts1`); an answer to ours passes through it to here.
"""

from __future__ import annotations

import math
import time
from collections import deque
from typing import Any

from groundstation.core.messages import AutopilotClock

WINDOW = 16  # answers the best round trip is chosen from
MAX_PENDING = 8
MAX_RTT_NS = 2_000_000_000  # an answer slower than 2 s is no clock


class BootClock:
    """Probes and answers -> `AutopilotClock`."""

    def __init__(self) -> None:
        self._pending: deque[int] = deque(maxlen=MAX_PENDING)
        self._answers: deque[tuple[int, int]] = deque(maxlen=WINDOW)  # (rtt ns, boot epoch ns)
        self.samples = 0
        self.system_boot_unix_s = math.nan

    def probe(self, mav: Any, now_ns: int | None = None) -> Any:
        """The next TIMESYNC request (encoded with `mav`), remembered to match its answer."""
        ts1 = time.time_ns() if now_ns is None else now_ns
        self._pending.append(ts1)
        return mav.timesync_encode(0, ts1)

    def on_timesync(self, m: Any, now_ns: int | None = None) -> AutopilotClock | None:
        """An answer to one of our probes -> the new estimate; anything else None."""
        tc1, ts1 = int(m.tc1), int(m.ts1)
        if tc1 <= 0 or ts1 not in self._pending:
            return None  # the autopilot's own request (tc1 0), or another's probe
        self._pending.remove(ts1)
        now = time.time_ns() if now_ns is None else now_ns
        rtt = now - ts1
        if not 0 <= rtt <= MAX_RTT_NS:
            return None
        self._answers.append((rtt, (ts1 + now) // 2 - tc1))
        self.samples += 1
        return self.state(now)

    def on_system_time(self, m: Any) -> None:
        if int(m.time_unix_usec) > 0:
            self.system_boot_unix_s = int(m.time_unix_usec) / 1e6 - int(m.time_boot_ms) / 1e3

    def state(self, now_ns: int | None = None) -> AutopilotClock | None:
        if not self._answers:
            return None
        rtt, epoch = min(self._answers)
        now = time.time_ns() if now_ns is None else now_ns
        return AutopilotClock(now / 1e9, epoch / 1e9, rtt / 1e6, self.samples, self.system_boot_unix_s)
