"""Replay of a recorded log into a ground station with no aircraft: pause, seek and speed.

The replayer publishes every recorded bus message (decoded like `messages.from_dict`) at its
recorded timing, scaled by `speed`, so the dashboard, the 3D view and `/api/state` show the
flight as it happened; link states come from the recorded `link/*` and alarms from the
recorded `alarm` topic (mirrored into `gs.alarms`). Seeking first publishes the last value of
every topic before the target, so the dashboard shows the state at that time at once.

The log is held in memory undecoded (about 300 bytes a message); decoding happens as each
message is published. The derived Foxglove channels (`/tf`, `/pose/*`, `/log`) are not replayed.
"""

from __future__ import annotations

import asyncio
import bisect
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from groundstation.core import messages as m
from groundstation.recording.reader import LogError, LogReader, ProgressFn
from groundstation.recording.recorder import SCHEMA_PREFIX

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)

MAX_SPEED = 100.0


@dataclass
class ReplaySettings:
    """`[replay]` table (set by `groundstation replay`).

    Args:
        file: the `.mcap` log.
        speed: playback speed, 1.0 real time.
        paused: start paused.
        loop: start over at the end.
        start_s: start this many seconds into the log.
    """

    file: str = ""
    speed: float = 1.0
    paused: bool = False
    loop: bool = False
    start_s: float = 0.0


class LoadedLog:
    """A log's bus messages in recording order, undecoded, with a per-topic index.

    Args:
        path: the `.mcap` file.
        progress: called with (bytes read, file size).
        salvage: read a file cut inside a record up to the cut.
        topic_map: for a ROS bag (`.bag`, or a ROS 2 bag folder), its `--topic-map` file.
    """

    def __init__(self, path: str, progress: ProgressFn | None = None, salvage: bool = False,
                 topic_map: str | None = None) -> None:
        self.path = path
        reader: LogReader
        if topic_map is None and not Path(path).is_dir() and Path(path).suffix != ".bag":
            reader = LogReader(path, strict=False, progress=progress, salvage=salvage)
        else:  # a ROS bag: the same records through ros/bag_in.py
            from groundstation.ros.bag_in import open_log

            reader = open_log(path, False, salvage, progress, topic_map)
        self.times: list[int] = []
        self.topics: list[str] = []
        self.data: list[bytes] = []
        self.classes: dict[str, type] = {}
        skipped = 0
        for rec in reader.messages():
            if rec.schema and not rec.schema.startswith(SCHEMA_PREFIX):
                continue  # the derived Foxglove channels
            cls = self.classes.get(rec.topic) or _class_of(rec.topic, rec.schema)
            if cls is None:
                skipped += 1
                continue
            self.classes[rec.topic] = cls
            self.times.append(rec.log_ns)
            self.topics.append(rec.topic)
            self.data.append(rec.data)
        if not self.times:
            raise LogError(f"{reader.truncated or path}: no replayable messages in the log")
        self.truncated = reader.truncated
        self.skipped = skipped
        # bytes fields: base64 since the recorder wrote `bytes_encoding`, hex before
        self.bytes_encoding = reader.metadata.get("groundstation", {}).get("bytes_encoding", "hex")
        self.by_topic: dict[str, list[int]] = {}
        for i, topic in enumerate(self.topics):
            self.by_topic.setdefault(topic, []).append(i)

    def __len__(self) -> int:
        return len(self.times)

    @property
    def start_ns(self) -> int:
        return self.times[0]

    @property
    def duration_s(self) -> float:
        return (self.times[-1] - self.times[0]) / 1e9

    def decode(self, i: int) -> Any:
        return from_dict(self.classes[self.topics[i]], json.loads(self.data[i]), self.bytes_encoding)

    def index_at(self, t_ns: int) -> int:
        """The first message at or after `t_ns`."""
        return bisect.bisect_left(self.times, t_ns)

    def latest_before(self, pos: int) -> list[int]:
        """For each topic, the index of its last message before `pos`, in time order."""
        out = []
        for idx in self.by_topic.values():
            k = bisect.bisect_left(idx, pos)
            if k:
                out.append(idx[k - 1])
        return sorted(out)


from_dict = m.from_dict  # caches each class's type hints: cheap enough per message


def _class_of(topic: str, schema: str) -> type | None:
    cls = m.topic_type(topic)
    if cls is None and schema.startswith(SCHEMA_PREFIX):
        cand = getattr(m, schema[len(SCHEMA_PREFIX):], None)
        if isinstance(cand, type) and dataclasses.is_dataclass(cand):
            cls = cand
    return cls


class Replayer:
    """Plays a `LoadedLog` onto a bus.

    Args:
        bus: where the messages are published.
        settings: speed, paused, loop, start.
        on_alarm: called with each recorded `Alarm` instead of publishing it (mirrors it into
            the ground station's alarm list, which publishes it).
    """

    def __init__(self, bus: Any, settings: ReplaySettings | None = None,
                 on_alarm: Callable[[m.Alarm], None] | None = None) -> None:
        self.bus = bus
        self.settings = settings or ReplaySettings()
        self.on_alarm = on_alarm
        self.log: LoadedLog | None = None
        self.error: str | None = None
        self.speed = _check_speed(self.settings.speed)
        self.paused = self.settings.paused
        self.pos = 0
        self.published = 0
        self.failed = 0
        self._anchor_wall = 0.0
        self._anchor_ns = 0
        self._wake = asyncio.Event()

    # -------------------------------------------------------------- time

    def _now_ns(self) -> int:
        """The log time playback is at now."""
        if self.log is None:
            return 0
        if self.paused or self.pos >= len(self.log):
            return self._anchor_ns
        return self._anchor_ns + int((time.monotonic() - self._anchor_wall) * self.speed * 1e9)

    def _anchor(self, t_ns: int) -> None:
        self._anchor_ns = t_ns
        self._anchor_wall = time.monotonic()
        self._wake.set()

    # -------------------------------------------------------------- controls

    def play(self) -> None:
        """Resume (from the start if the log has ended)."""
        if self.log is not None and self.pos >= len(self.log):
            self.seek(0.0)
        if self.paused:
            self.paused = False
            self._anchor(self._anchor_ns)  # resume where it was paused

    def pause(self) -> None:
        """Stop the clock where it is."""
        self._anchor(self._now_ns())
        self.paused = True

    def set_speed(self, speed: float) -> None:
        """Change the speed, keeping the current position.

        Args:
            speed: 0 < speed <= 100.
        """
        speed = _check_speed(speed)
        self._anchor(self._now_ns())
        self.speed = speed

    def seek(self, t_s: float) -> None:
        """Jump to `t_s` seconds from the start of the log; the state at that time is published.

        Args:
            t_s: 0 .. duration.
        """
        if self.log is None:
            raise ValueError("the log is still loading")
        if not 0.0 <= t_s <= self.log.duration_s + 1e-9:
            raise ValueError(f"t_s {t_s:g} is outside the log (0 .. {self.log.duration_s:.3f} s)")
        t_ns = self.log.start_ns + int(round(t_s * 1e9))
        self.pos = self.log.index_at(t_ns)
        for i in self.log.latest_before(self.pos):
            self._publish(i)
        self._anchor(t_ns)

    # -------------------------------------------------------------- playing

    def _publish(self, i: int) -> None:
        assert self.log is not None
        try:
            msg = self.log.decode(i)
        except Exception:  # a record that does not fit its class: count it, keep playing
            self.failed += 1
            return
        topic = self.log.topics[i]
        if topic == "alarm" and self.on_alarm is not None and isinstance(msg, m.Alarm):
            self.on_alarm(msg)
        else:
            self.bus.publish(topic, msg)
        self.published += 1

    async def run(self) -> None:
        """The playback task (one per replayer)."""
        if self.log is None:
            path = self.settings.file
            try:
                self.log = await asyncio.to_thread(LoadedLog, path)
            except LogError as exc:
                self.error = str(exc)
                log.error("replay: %s", exc)
                return
        lg = self.log
        if self.settings.start_s:
            self.seek(min(max(0.0, self.settings.start_s), lg.duration_s))
        else:
            self._anchor(lg.start_ns)
        while True:
            self._wake.clear()
            if self.paused or self.pos >= len(lg):
                if self.pos >= len(lg) and self.settings.loop and not self.paused:
                    self.seek(0.0)
                    continue
                await self._wake.wait()
                continue
            now_ns = self._now_ns()
            due = lg.times[self.pos]
            if due > now_ns:
                delay = (due - now_ns) / 1e9 / self.speed
                try:
                    await asyncio.wait_for(self._wake.wait(), min(delay, 1.0))
                except TimeoutError:
                    pass
                continue
            # everything due by now, in order, then give the loop back
            end = bisect.bisect_right(lg.times, now_ns, self.pos, min(len(lg), self.pos + 2000))
            for i in range(self.pos, max(end, self.pos + 1)):
                self._publish(i)
            self.pos = max(end, self.pos + 1)
            if self.pos >= len(lg):
                self._anchor_ns = lg.times[-1]
            await asyncio.sleep(0)

    def status(self) -> dict[str, Any]:
        """`GET /api/replay` and the `replay` section of `/api/state`."""
        lg = self.log
        if lg is None:
            return {"file": self.settings.file, "state": "failed" if self.error else "loading",
                    "error": self.error, "speed": self.speed}
        now = min(max(self._now_ns(), lg.start_ns), lg.times[-1])
        ended = self.pos >= len(lg)
        t_s = (now - lg.start_ns) / 1e9
        return {
            "file": lg.path,
            "state": "ended" if ended else "paused" if self.paused else "playing",
            "speed": self.speed,
            "t_s": t_s,
            "t_unix": now / 1e9,
            "duration_s": lg.duration_s,
            "progress": t_s / lg.duration_s if lg.duration_s > 0 else 1.0,
            "messages": len(lg),
            "position": self.pos,
            "published": self.published,
            "failed": self.failed,
            "skipped": lg.skipped,
            "truncated": lg.truncated,
            "loop": self.settings.loop,
            "error": self.error,
        }


def _check_speed(speed: float) -> float:
    if not isinstance(speed, int | float) or not 0.0 < float(speed) <= MAX_SPEED:
        raise ValueError(f"speed {speed!r} must be > 0 and <= {MAX_SPEED:g}")
    return float(speed)
