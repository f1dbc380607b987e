"""Alarms: raised and cleared by services by stable id, acknowledged by the operator.

A service calls `alarms.raise_(id, severity, source, text)` when something is wrong and
`alarms.clear(id)` when it is right again; each change is published on the bus topic `alarm`.
`/api/state` lists the active and the unacknowledged ones.
"""

from __future__ import annotations

import time
from dataclasses import replace
from typing import Literal

from groundstation.core.bus import Bus
from groundstation.core.messages import Alarm, AlarmAck, CommandResult

Severity = Literal["info", "warning", "critical"]


class Alarms:
    """The alarm list of one ground station."""

    def __init__(self, bus: Bus, keep_cleared: int = 50) -> None:
        self._bus = bus
        self._alarms: dict[str, Alarm] = {}
        self._keep_cleared = keep_cleared
        bus.handle("cmd/alarm/ack", self._on_ack)

    def raise_(self, alarm_id: str, severity: Severity, source: str, text: str) -> None:
        """Raise (or update) an alarm. Re-raising the same text is a no-op."""
        old = self._alarms.get(alarm_id)
        if old and old.active and old.text == text and old.severity == severity:
            return
        acked = bool(old and old.active and old.acked and old.severity == severity)
        alarm = Alarm(time.time(), alarm_id, severity, source, text, True, acked)
        self._alarms[alarm_id] = alarm
        self._bus.publish("alarm", alarm)

    def clear(self, alarm_id: str) -> None:
        old = self._alarms.get(alarm_id)
        if old is None or not old.active:
            return
        alarm = replace(old, t=time.time(), active=False)
        self._alarms[alarm_id] = alarm
        self._bus.publish("alarm", alarm)
        self._trim()

    def event(self, alarm_id: str, severity: Severity, source: str, text: str) -> None:
        """A one-off alarm (a STATUSTEXT, a refused command): shown until acknowledged."""
        alarm = Alarm(time.time(), alarm_id, severity, source, text, False, False)
        self._alarms[alarm_id] = alarm
        self._bus.publish("alarm", alarm)
        self._trim()

    def ack(self, alarm_id: str) -> bool:
        old = self._alarms.get(alarm_id)
        if old is None:
            return False
        alarm = replace(old, acked=True)
        self._alarms[alarm_id] = alarm
        self._bus.publish("alarm", alarm)
        return True

    async def _on_ack(self, cmd: AlarmAck) -> CommandResult:
        if cmd.alarm_id == "*":
            for a in list(self._alarms):
                self.ack(a)
            return CommandResult(True, "accepted", "all alarms acknowledged")
        if self.ack(cmd.alarm_id):
            return CommandResult(True, "accepted", f"{cmd.alarm_id} acknowledged", id=cmd.alarm_id)
        return CommandResult(False, "invalid", f"no alarm {cmd.alarm_id!r}")

    def is_active(self, alarm_id: str) -> bool:
        a = self._alarms.get(alarm_id)
        return bool(a and a.active)

    def listed(self) -> list[Alarm]:
        """Active alarms and cleared-but-unacknowledged ones, newest first."""
        shown = [a for a in self._alarms.values() if a.active or not a.acked]
        order = {"critical": 0, "warning": 1, "info": 2}
        return sorted(shown, key=lambda a: (not a.active, order[a.severity], -a.t))

    def _trim(self) -> None:
        done = [a for a in self._alarms.values() if not a.active and a.acked]
        if len(done) > self._keep_cleared:
            for a in sorted(done, key=lambda a: a.t)[: len(done) - self._keep_cleared]:
                del self._alarms[a.id]
