"""Link health: one `LinkMonitor` per external link (mavlink, leader, licas, vsl, mqtt, mocap).

A link's owner calls `monitor.rx()` on every valid message and `monitor.reject()` on every
rejected one; `LinkWatch` checks all monitors at 10 Hz, publishes `link/<name>` on the bus,
and raises the `<name>.lost` alarm the moment a link that was up goes silent for its timeout
(and clears it when data comes back).

Quiet start: the start-up grace period is for links that have not come up yet. From the
station's start until `grace_s` has passed, a link that has never been up is published as
`connecting` (LinkHealth.connecting) and raises no alarm: devices and processes that are still
starting are not failures. A link that has been up and is then lost raises its alarm at once,
inside the grace or after it (it shows down, not connecting). After the grace an expected link
that was never heard alarms. A link's grace also ends once it has been up for `settle_s`
without a break (`link_in_grace`, which motion capture's per-body alarms use).

Debounce: a monitor with `debounce_s` > 0 (motion capture's, from `[mocap].dropout_debounce_s`)
shows down at once but raises its alarm only once it has stayed down that long; a shorter
dropout is counted (`dropouts`, `short_dropouts`) and leaves nothing to acknowledge.
Settings: the `[links]` table (`LinkSettings`).
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections import deque
from dataclasses import dataclass

from groundstation.core.alarms import Alarms, Severity
from groundstation.core.bus import Bus
from groundstation.core.messages import LinkHealth
from groundstation.devices.tables import NonNegative


@dataclass
class LinkSettings:
    """The `[links]` table: the links' start-up grace period (shown as connecting, no alarm).

    Args:
        grace_s: the start-up grace period: no alarm for a link that has not come up yet, this
            long after the start (a link that was up and is lost alarms at once).
        settle_s: a link up this long without a break has ended its own grace (`link_in_grace`).
    """

    grace_s: NonNegative = 10.0
    settle_s: NonNegative = 3.0


class LinkMonitor:
    """Counts, rate and age of one link's messages.

    Args:
        name: the link's name in `/api/state` (`links.<name>`).
        timeout_s: silence after which the link is down.
        severity: of the alarm raised when it goes down.
        expected: whether silence from the start is an alarm (the autopilot link is; an
            optional leader is not until it has been heard once).
        debounce_s: a loss is an alarm only once it has lasted this long (0: at once).
    """

    def __init__(
        self, name: str, timeout_s: float, severity: Severity = "warning", expected: bool = False,
        debounce_s: float = 0.0,
    ) -> None:
        self.name = name
        self.timeout_s = timeout_s
        self.debounce_s = debounce_s
        self.down_since: float | None = None  # monotonic, while down after having been up
        self.dropouts = 0  # losses after having been up
        self.short_dropouts = 0  # of which back within debounce_s: no alarm
        self.severity: Severity = severity
        self.expected = expected
        self.rx_count = 0
        self.rejected = 0
        self.last_rx: float | None = None  # monotonic
        self.detail = ""
        self.forced_down: str | None = None  # an owner's explicit "down, because ..."
        self._stamps: deque[float] = deque(maxlen=2000)
        self.was_up = False
        self.up_since: float | None = None  # monotonic, while up
        self.settled = False  # its start-up grace period is over (see LinkWatch)

    def rx(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        self.rx_count += 1
        self.last_rx = now
        self._stamps.append(now)

    def reject(self, n: int = 1) -> None:
        self.rejected += n

    def set_down(self, reason: str | None) -> None:
        """Force the link down with a reason (socket error, broker gone), or None to release."""
        self.forced_down = reason

    def age_s(self, now: float | None = None) -> float | None:
        if self.last_rx is None:
            return None
        return (time.monotonic() if now is None else now) - self.last_rx

    def up(self, now: float | None = None) -> bool:
        if self.forced_down is not None:
            return False
        age = self.age_s(now)
        return age is not None and age <= self.timeout_s

    def rate_hz(self, now: float | None = None, window_s: float = 2.0) -> float:
        now = time.monotonic() if now is None else now
        n = 0
        for s in reversed(self._stamps):
            if now - s > window_s:
                break
            n += 1
        return n / window_s

    def health(self, now: float | None = None) -> LinkHealth:
        now = time.monotonic() if now is None else now
        detail = self.forced_down or self.detail
        return LinkHealth(
            time.time(), self.name, self.up(now), self.age_s(now), self.rate_hz(now),
            self.rx_count, self.rejected, detail,
        )


class LinkWatch:
    """Publishes every monitor's health and turns silence into alarms."""

    def __init__(self, bus: Bus, alarms: Alarms, period_s: float = 0.1,
                 settings: LinkSettings | None = None) -> None:
        self._bus = bus
        self._alarms = alarms
        self._period_s = period_s
        s = settings or LinkSettings()  # validated as the config file's table is built
        self.grace_s = s.grace_s
        self.settle_s = s.settle_s
        self.monitors: dict[str, LinkMonitor] = {}
        self._started: float | None = None

    def add(self, monitor: LinkMonitor) -> LinkMonitor:
        if monitor.name in self.monitors:
            raise ValueError(f"link {monitor.name!r} is already monitored")
        self.monitors[monitor.name] = monitor
        return monitor

    def in_grace(self, now: float | None = None) -> bool:
        """Whether the station is still in its start-up grace period (False before the watch runs)."""
        if self._started is None:
            return False
        return (time.monotonic() if now is None else now) - self._started < self.grace_s

    def link_in_grace(self, name: str, now: float | None = None) -> bool:
        """Whether the link `name` is still in its own start-up grace period."""
        m = self.monitors.get(name)
        return m is not None and not m.settled and self.in_grace(now)

    def poll(self) -> None:
        """One round: publish every monitor's health, raise and clear the link alarms."""
        now = time.monotonic()
        if self._started is None:
            self._started = now
        starting = self.in_grace(now)
        for m in self.monitors.values():
            h = m.health(now)
            if h.up:
                if m.up_since is None:
                    m.up_since = now
                if now - m.up_since >= self.settle_s:
                    m.settled = True
                if m.down_since is not None:
                    m.down_since = None
                    if not self._alarms.is_active(f"{m.name}.lost"):
                        m.short_dropouts += 1
            else:
                m.up_since = None
                if m.was_up and m.down_since is None:
                    m.down_since = now
                    m.dropouts += 1
            if not starting:
                m.settled = True
            # the grace is for links that have not come up yet: one that was up is lost at once
            connecting = not h.up and not m.settled and not m.was_up
            if connecting:
                h = dataclasses.replace(h, connecting=True)
            self._bus.publish(f"link/{m.name}", h)
            alarm_id = f"{m.name}.lost"
            if h.up:
                m.was_up = True
                self._alarms.clear(alarm_id)
            elif connecting:
                continue  # still starting: shown as connecting, not an alarm
            elif m.was_up and m.down_since is not None and now - m.down_since < m.debounce_s:
                continue  # a dropout shorter than the debounce: counted, not an alarm
            elif m.was_up or (m.expected and (m.forced_down or now - self._started > m.timeout_s)):
                # an expected link gets its timeout to show up before "never heard" is an alarm:
                # otherwise every start-up leaves a cleared alarm for the operator to acknowledge
                # the text stays the same while the link stays down (the age is in the link's
                # state), so the alarm keeps the time it was first raised and is not re-sent
                why = m.forced_down or (
                    f"no data for more than {m.timeout_s:g} s" if h.age_s is not None else "never heard"
                )
                self._alarms.raise_(alarm_id, m.severity, m.name, f"{m.name} link down: {why}")

    async def run(self) -> None:
        while True:
            self.poll()
            await asyncio.sleep(self._period_s)
