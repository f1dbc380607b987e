"""The autopilot's STATUSTEXTs by severity: alarms, the dashboard's log, the recording.

Listens to `vehicle/statustext` (whole texts: the vehicle service reassembles chunks) and sorts
them by MAV_SEVERITY:

- EMERGENCY, ALERT, CRITICAL (0-2): an alarm event of severity "critical"; ERROR, WARNING (3-4):
  "warning". One alarm id per distinct text (`autopilot.statustext.<crc32>`), so a repeating
  text does not flood the list.
- NOTICE, INFO (5-6): the dashboard's log panel only (`/api/state` `autopilot_log`), never the
  alarm list: "EKF3 IMU0 is using GPS" is news, not something to act on.
- DEBUG (7): only in the recording.

ArduPilot's pre-arm failures ("PreArm: ...", repeated every 30 s while they hold) are alarms
that hold only while the autopilot says so: active from the first, cleared and put away (no
acknowledgement waiting) once the text has not come again for `PREARM_HOLD_S` or the vehicle
arms. A booting autopilot thus lists what is wrong now, not what was wrong a minute ago.

Every level is recorded: the recorder writes `vehicle/statustext` as it is, and its Foxglove
`/log` channel with the matching `foxglove.Log` level (recording/recorder.py). The log panel
shows the alarm-level texts too, so its story has no holes.
"""

from __future__ import annotations

import time
import zlib
from collections import deque
from typing import TYPE_CHECKING, Any

from groundstation.core.messages import Heartbeat, StatusText

if TYPE_CHECKING:
    from groundstation.core.station import Station

# MAV_SEVERITY names (common.xml)
SEVERITY_NAMES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")
ALARM_MAX = 4  # WARNING and worse are alarms
LOG_MAX = 6  # INFO and worse go to the log panel; DEBUG only to the recording
PREARM_HOLD_S = 35.0  # ArduPilot repeats a pre-arm failure every 30 s while it holds


def alarm_severity(sev: int) -> str | None:
    """MAV_SEVERITY -> the alarm's severity, or None for a text that is not an alarm."""
    if sev <= 2:
        return "critical"
    if sev <= ALARM_MAX:
        return "warning"
    return None


class StatusLog:
    """Routes `vehicle/statustext` to the alarms and keeps the log panel's last `keep` texts."""

    def __init__(self, gs: Station, keep: int = 30) -> None:
        self.gs = gs
        self.entries: deque[dict[str, Any]] = deque(maxlen=keep)
        self.seq = 0  # texts logged so far: the page redraws only when it changes
        self.counts = [0] * 8  # texts heard per severity, DEBUG included
        self.prearm: dict[str, float] = {}  # alarm id -> when its text last came (monotonic)

    def install(self) -> None:
        self.gs.bus.listen("vehicle/statustext", self._on_text)
        self.gs.bus.listen("vehicle/heartbeat", self._on_heartbeat)
        self.gs.add_state("autopilot_log", self.state)

    def _on_text(self, topic: str, msg: Any) -> None:
        if not isinstance(msg, StatusText):
            return
        sev = min(7, max(0, int(msg.severity)))
        self.counts[sev] += 1
        alarm = alarm_severity(sev)
        if alarm is not None:
            crc = f"{zlib.crc32(msg.text.encode()) & 0xffffffff:08x}"
            if msg.text.startswith("PreArm:"):
                key = f"autopilot.prearm.{crc}"
                self.prearm[key] = time.monotonic()
                self.gs.alarms.raise_(key, alarm, "autopilot", msg.text)  # type: ignore[arg-type]
            else:
                self.gs.alarms.event(f"autopilot.statustext.{crc}", alarm, "autopilot",  # type: ignore[arg-type]
                                     msg.text)
        if sev <= LOG_MAX:
            self.seq += 1
            self.entries.append({"seq": self.seq, "t": msg.t, "severity": sev,
                                 "level": SEVERITY_NAMES[sev], "text": msg.text})

    def _on_heartbeat(self, topic: str, msg: Any) -> None:
        if isinstance(msg, Heartbeat) and self.prearm:
            self.expire(time.monotonic(), armed=bool(msg.armed))

    def expire(self, now: float, armed: bool = False) -> None:
        """Put away the pre-arm alarms the autopilot no longer repeats (or all, once armed)."""
        for key, seen in list(self.prearm.items()):
            if armed or now - seen > PREARM_HOLD_S:
                del self.prearm[key]
                self.gs.alarms.clear(key)
                self.gs.alarms.ack(key)  # it held while the autopilot said so; nothing to act on now

    def state(self) -> dict[str, Any]:
        """`/api/state` `autopilot_log`: the last texts, oldest first, and the counts per level."""
        return {"seq": self.seq, "entries": list(self.entries),
                "counts": dict(zip(SEVERITY_NAMES, self.counts, strict=True))}
