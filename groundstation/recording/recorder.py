"""MCAP recording of everything on the bus, flushed every `flush_s`, with markers and rotation.

Data flow: a synchronous bus listener stamps each message with the ground station's clock
(`log_time`, ns) and appends it to an unbounded thread-safe queue (two cheap operations on the
publish path). A writer thread drains the queue in batches, encodes each message with
`messages.to_dict` as JSON, and writes it with the `mcap` package in zstd chunks. Every
`flush_s` the current chunk is finished and the file is flushed, so a `kill -9` loses at most
that much; a crashed file is read back by `report.iter_log`, which stops at the damage.

Channels (see docs/recording.md):

- one per bus topic, named with a leading slash (`/vehicle/attitude`; the live sink keeps the bus
  name), `message_encoding="json"`, schema `groundstation.<Class>` (JSON Schema from
  `messages.json_schema`); `mavlink/raw` is its own channel with the raw packet as base64 (hex before the
  `bytes_encoding` metadata key existed: `messages.decode_bytes` reads both);
- derived for Foxglove Studio: `/tf` (`foxglove.FrameTransform` map->base_link, map->vsl_tip:
  REP-105 names), `/pose/uav`, `/pose/tip` (`foxglove.PoseInFrame` in frame `map`), `/log`
  (`foxglove.Log` from STATUSTEXT, alarms and markers), `/location` (`foxglove.LocationFix`
  from GLOBAL_POSITION_INT, for the Map panel) and `/scene` (`foxglove.SceneUpdate`,
  `foxglove_scene.py`: the UAV, the VSL bent by alpha and coloured by sigma, the arms, at
  `scene_hz`, built here in the writer thread).

The writer thread wakes on a timer (every 20 ms) rather than per message, and sleeps briefly
every few messages, so the relay on the event loop runs uncontended between batches and waits
little for the GIL during one (a busy thread otherwise holds it for the whole 5 ms switch
interval: docs/benchmarks.md). `bench/bench_recorder.py` measures what is left.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
import math
import operator
import os
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from mcap.writer import CompressionType, Writer

from groundstation.core import messages as m
from groundstation.devices.frames import quat_from_euler
from groundstation.recording.chunk_index import spill
from groundstation.recording.foxglove_scene import SCENE_TOPIC, SCENE_UPDATE_SCHEMA, SceneBuilder
from groundstation.recording.tlog import TlogWriter, tlog_beside

if TYPE_CHECKING:
    pass

log = logging.getLogger(__name__)

PROFILE = "groundstation"
SCHEMA_PREFIX = "groundstation."
# REP-105 frame ids (docs/recording.md: until issue 24 `world`, `uav`, `tip`)
FRAME_MAP = "map"
FRAME_OF = {"uav": "base_link", "tip": "vsl_tip"}
FOXGLOVE_CHANNELS = ("/tf", "/pose/uav", "/pose/tip", "/log", "/location", SCENE_TOPIC)


@dataclass
class RecordSettings:
    """`[record]` table of the config file.

    Args:
        max_bytes: start a new file when the current one reaches this size (0: never).
        max_s: start a new file after this many seconds (0: never).
        flush_s: finish the chunk and flush the file this often; a crash loses at most this.
        chunk_bytes: a chunk is also finished when it reaches this uncompressed size.
        fsync: also fsync on every flush (survives a power cut, costs disk time in the thread).
        max_queue: messages waiting for the writer beyond which new ones are counted as dropped
            (a guard against a stalled disk eating the memory; never reached in normal use).
        foxglove: also write the derived Foxglove channels (`/tf`, `/pose/*`, `/log`, `/location`,
            `/scene`).
        scene_hz: `/scene` (`foxglove.SceneUpdate`: UAV, bent VSL coloured by sigma, arms)
            updates per second of recorded time; 0: none.
        directory: where `POST /api/record/start` with no path records (auto-named files).
        tlog: also write a `.tlog` beside each `.mcap` (the same name): every MAVLink packet
            received from the vehicle, in MAVProxy's format (`tlog.py`), flushed, cut and closed
            with its `.mcap`.
    """

    max_bytes: int = 0
    max_s: float = 0.0
    flush_s: float = 0.5
    chunk_bytes: int = 256 * 1024
    fsync: bool = False
    max_queue: int = 2_000_000
    foxglove: bool = True
    directory: str = "recordings"
    scene_hz: float = 10.0
    tlog: bool = True


# ------------------------------------------------------------------ Foxglove well-known schemas

_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VEC3 = {"type": "object", "title": "foxglove.Vector3",
         "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "title": "foxglove.Quaternion",
         "properties": {k: {"type": "number"} for k in "xyzw"}}
FOXGLOVE_SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform", "description": "A transform between two frames",
        "type": "object",
        "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                       "child_frame_id": {"type": "string"}, "translation": _VEC3,
                       "rotation": _QUAT},
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose in a named frame",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "pose": {"type": "object", "title": "foxglove.Pose",
                                "properties": {"position": _VEC3, "orientation": _QUAT}}},
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "description": "A log message", "type": "object",
        "properties": {"timestamp": _TIME,
                       "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5],
                                 "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
                       "message": {"type": "string"}, "name": {"type": "string"},
                       "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}},
    },
}
FOXGLOVE_SCHEMAS["foxglove.LocationFix"] = {
    # foxglove/schemas' LocationFix (what the Map panel draws), without the optional `color`
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string", "description": "Frame for the sensor"},
        "latitude": {"type": "number", "description": "Latitude in degrees"},
        "longitude": {"type": "number", "description": "Longitude in degrees"},
        "altitude": {"type": "number", "description": "Altitude in meters"},
        "position_covariance": {"type": "array", "items": {"type": "number"}, "minItems": 9, "maxItems": 9,
                                "description": "Position covariance (m^2), ENU, row-major"},
        "position_covariance_type": {
            "title": "foxglove.PositionCovarianceType",
            "description": "Type of position covariance",
            "oneOf": [{"title": "UNKNOWN", "const": 0}, {"title": "APPROXIMATED", "const": 1},
                      {"title": "DIAGONAL_KNOWN", "const": 2}, {"title": "KNOWN", "const": 3}]},
    },
}
FOXGLOVE_SCHEMAS["foxglove.SceneUpdate"] = SCENE_UPDATE_SCHEMA
_FOX_TOPIC_SCHEMA = {"/tf": "foxglove.FrameTransform", "/pose/uav": "foxglove.PoseInFrame",
                     "/pose/tip": "foxglove.PoseInFrame", "/log": "foxglove.Log",
                     "/location": "foxglove.LocationFix", SCENE_TOPIC: "foxglove.SceneUpdate"}
_NO_COVARIANCE = [0.0] * 9
# MAV_SEVERITY 0..7 and our alarm severities -> foxglove.Log level
_MAV_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}
_ALARM_LEVEL = {"info": 2, "warning": 3, "critical": 4}


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _finite3(v: Any) -> bool:
    try:
        return len(v) == 3 and all(math.isfinite(float(x)) for x in v)
    except (TypeError, ValueError):
        return False


# ------------------------------------------------------------------ the file format

_FIELDS: dict[type, tuple[tuple[str, ...], Callable[[Any], Any]]] = {}
# one encoder, built once: `json.dumps(..., separators=...)` builds a new one on every call
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False, check_circular=False).encode


def _encode(msg: Any) -> bytes:
    """`json(messages.to_dict(msg))`, with a C-speed path for the common case.

    Field values are read with one `attrgetter`; a message with a non-finite float or bytes
    (which the fast path refuses) goes through `to_dict`, so the output is the same.
    """
    cls = type(msg)
    spec = _FIELDS.get(cls)
    if spec is None:
        names = tuple(f.name for f in dataclasses.fields(msg))
        spec = (names, operator.attrgetter(*names) if len(names) > 1 else (lambda o, n=names[0]: (getattr(o, n),)))
        _FIELDS[cls] = spec
    names, getter = spec
    try:
        return _JSON(dict(zip(names, getter(msg), strict=True))).encode()
    except (TypeError, ValueError):
        return _JSON(m.to_dict(msg)).encode()


class LogWriter:
    """One MCAP file being written; channels and schemas derived from the message classes.

    Not thread-safe: one thread (the recorder's writer, or a script synthesising a log) owns it.

    Args:
        path: the `.mcap` file to create (truncated if it exists).
        chunk_bytes: uncompressed size at which a chunk is finished.
        metadata: key/values stored as the file's `groundstation` metadata record.
        foxglove: write the derived Foxglove channels too.
        fsync: fsync the file on every `flush`.
        scene_hz: `/scene` updates per second of recorded time (0: none; needs `foxglove`).
        sink: write through this instead of an MCAP file at `path` (an object with the `mcap`
            Writer's `start`, `add_metadata`, `register_schema`, `register_channel`,
            `add_message`, `flush`, `finish`: the live Foxglove server's `foxglove_live.Sink`).
        tlog: also write the received `mavlink/raw` packets to this `.tlog` file (`tlog.py`),
            flushed and closed with the MCAP file.
        bus_prefix: put before a bus topic for its channel's name; default "/" for a file and
            "" for a `sink` (the live server keeps the bus names).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        chunk_bytes: int = 256 * 1024,
        metadata: dict[str, str] | None = None,
        foxglove: bool = True,
        fsync: bool = False,
        scene_hz: float = 10.0,
        sink: Any = None,
        tlog: str | os.PathLike[str] | None = None,
        bus_prefix: str | None = None,
    ) -> None:
        self.path = Path(path)
        # a file's channels are the bus topics with a leading slash (`/vehicle/attitude`, as
        # `/tf` and `/log`; files before had none: the readers take both, `reader.bus_topic`);
        # the live Foxglove sink keeps the bus names
        self.bus_prefix = ("/" if sink is None else "") if bus_prefix is None else bus_prefix
        self.tlog = TlogWriter(tlog, fsync) if tlog is not None else None
        self._f: IO[bytes] | _NullFile
        if sink is None:
            f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
            self._f = f
            self._w: Any = Writer(f, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
            # one index per chunk until finish(): on disk, or a long flight grows the process
            self._index = spill(self._w, self.path.parent)
        else:
            self._f, self._w = _NullFile(), sink
            self._index = None
        self._w.start(profile=PROFILE, library="groundstation")
        meta = {k: str(v) for k, v in (metadata or {}).items()}
        # readers decode bytes fields by this (a file without it is from before: hex)
        meta.setdefault("bytes_encoding", m.BYTES_ENCODING)
        self._w.add_metadata("groundstation", meta)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._foxglove = foxglove
        self._fsync = fsync
        self._attitude_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self._tip_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
        self.scene = SceneBuilder(scene_hz if foxglove else 0.0)
        self.messages = 0
        self.skipped = 0  # values that are not message dataclasses and not JSON
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self.closed = False

    # -------------------------------------------------------------- channels

    def _schema_id(self, name: str, schema: dict[str, Any]) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._schemas[name] = sid
        return sid

    def _channel_id(self, topic: str, schema_name: str, schema: dict[str, Any] | None,
                    encoding: str = "json", channel: str | None = None) -> int:
        key = (topic, schema_name)
        cid = self._channels.get(key)
        if cid is None:
            sid = self._schema_id(schema_name, schema) if schema is not None else 0
            meta = {"class": schema_name.removeprefix(SCHEMA_PREFIX)} if schema_name else {}
            cid = self._w.register_channel(topic if channel is None else channel, encoding, sid, meta)
            self._channels[key] = cid
        return cid

    # -------------------------------------------------------------- writing

    def write(self, topic: str, msg: Any, log_ns: int, live: bool = True) -> bool:
        """Write one bus message (a `messages` dataclass) recorded at `log_ns` (Unix ns).

        Returns False (and counts it in `skipped`) for a value that cannot be encoded.

        Args:
            topic: the bus topic; the MCAP channel's is `bus_prefix + topic` (`/vehicle/attitude`).
            msg: the message; a non-dataclass is written schema-less if it is JSON, else skipped.
            log_ns: when the ground station saw it, nanoseconds since the Unix epoch.
            live: False for a topic's last value repeated at the start of a file (the state
                then), which the `.tlog` leaves out: it holds each received packet once.
        """
        if self.tlog is not None and live and topic == "mavlink/raw" and isinstance(msg, m.MavlinkRaw) \
                and msg.direction == "in":
            self.tlog.write(log_ns // 1000, msg.data)
        if dataclasses.is_dataclass(msg) and not isinstance(msg, type):
            cls = type(msg)
            name = SCHEMA_PREFIX + cls.__name__
            cid = self._channels.get((topic, name))
            if cid is None:
                cid = self._channel_id(topic, name, m.json_schema(cls), channel=self.bus_prefix + topic)
            try:
                data = _encode(msg)
            except (TypeError, ValueError):  # a field JSON cannot hold (a numpy array, ...)
                self.skipped += 1
                return False
            t = getattr(msg, "t", None)
        else:
            try:
                data = _JSON(msg).encode()
            except (TypeError, ValueError):
                self.skipped += 1
                return False
            cid = self._channel_id(topic, "", None, channel=self.bus_prefix + topic)
            t = None
        pub_ns = int(t * 1e9) if isinstance(t, float) and math.isfinite(t) and t > 0 else log_ns
        self._w.add_message(cid, log_ns, data, pub_ns, self.messages & 0xFFFFFFFF)
        self.messages += 1
        if self.first_ns is None:
            self.first_ns = log_ns
        self.last_ns = log_ns
        if self._foxglove:
            self._derive(topic, msg, log_ns)
        if isinstance(msg, m.AutopilotClock):
            self._clock_metadata(msg)
        return True

    def _clock_metadata(self, c: m.AutopilotClock) -> None:
        """The autopilot's boot clock (vehicle/timesync.py) as metadata `autopilot_clock`: at the
        1st, 2nd, 4th, 8th ... estimate and then every 64th (a reader keeps the last)."""
        n = c.samples
        if n <= 0 or not (n & (n - 1) == 0 or n % 64 == 0) or not hasattr(self._w, "add_metadata"):
            return
        self._w.add_metadata("autopilot_clock", {
            "boot_unix_s": repr(c.boot_unix_s), "rtt_ms": repr(c.rtt_ms), "samples": str(n),
            "system_boot_unix_s": repr(c.system_boot_unix_s), "t": repr(c.t)})

    def _fox(self, topic: str, value: dict[str, Any], log_ns: int) -> None:
        name = _FOX_TOPIC_SCHEMA[topic]
        cid = self._channels.get((topic, name))
        if cid is None:
            cid = self._channel_id(topic, name, FOXGLOVE_SCHEMAS[name])
        self._w.add_message(cid, log_ns, _JSON(value).encode(), log_ns)

    def _pose(self, name: str, p: Any, q: tuple[float, float, float, float], log_ns: int) -> None:
        pos = {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}
        rot = {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}
        self._fox("/tf", {"timestamp": _stamp(log_ns), "parent_frame_id": FRAME_MAP,
                          "child_frame_id": FRAME_OF[name], "translation": pos, "rotation": rot}, log_ns)
        self._fox(f"/pose/{name}", {"timestamp": _stamp(log_ns), "frame_id": FRAME_MAP,
                                     "pose": {"position": pos, "orientation": rot}}, log_ns)

    def _derive(self, topic: str, msg: Any, log_ns: int) -> None:
        """The Foxglove views of a message, so a log opens usefully in Foxglove's 3D panel."""
        if topic in SceneBuilder.TOPICS:
            self.scene.feed(topic, msg)
            if self.scene.due(log_ns):
                self._fox(SCENE_TOPIC, self.scene.build(log_ns), log_ns)
        if isinstance(msg, m.Attitude):
            if all(math.isfinite(a) for a in (msg.roll, msg.pitch, msg.yaw)):
                self._attitude_q = quat_from_euler(msg.roll, msg.pitch, msg.yaw)
        elif isinstance(msg, m.VehiclePose) and _finite3(msg.position):
            self._pose("uav", msg.position, self._attitude_q, log_ns)
        elif isinstance(msg, m.MocapPose) and topic == "mocap/tip":
            if len(msg.q) == 4 and all(math.isfinite(x) for x in msg.q):
                self._tip_q = (msg.q[0], msg.q[1], msg.q[2], msg.q[3])
        elif isinstance(msg, m.TipState) and _finite3(msg.position):
            self._pose("tip", msg.position, self._tip_q, log_ns)
        elif isinstance(msg, m.GlobalPosition):
            # the Map panel's track: the autopilot's fused position (GLOBAL_POSITION_INT; its
            # altitude above mean sea level), no covariance in that message
            if all(math.isfinite(x) for x in (msg.lat_deg, msg.lon_deg, msg.alt_m)) \
                    and -90.0 <= msg.lat_deg <= 90.0 and -180.0 <= msg.lon_deg <= 180.0:
                self._fox("/location", {"timestamp": _stamp(log_ns), "frame_id": FRAME_OF["uav"],
                                        "latitude": msg.lat_deg, "longitude": msg.lon_deg,
                                        "altitude": msg.alt_m, "position_covariance": _NO_COVARIANCE,
                                        "position_covariance_type": 0}, log_ns)
        elif isinstance(msg, m.StatusText):
            self._fox("/log", {"timestamp": _stamp(log_ns), "level": _MAV_LEVEL.get(msg.severity, 0),
                               "message": msg.text, "name": "autopilot", "file": "", "line": 0}, log_ns)
        elif isinstance(msg, m.Alarm):
            state = "active" if msg.active else "cleared"
            self._fox("/log", {"timestamp": _stamp(log_ns), "level": _ALARM_LEVEL.get(msg.severity, 0),
                               "message": f"[{msg.id} {state}] {msg.text}", "name": f"alarm/{msg.source}",
                               "file": "", "line": 0}, log_ns)
        elif isinstance(msg, m.Marker):
            self._fox("/log", {"timestamp": _stamp(log_ns), "level": 2, "message": msg.text,
                               "name": "marker", "file": "", "line": 0}, log_ns)

    def flush(self) -> None:
        """Finish the chunk in progress and push everything to the OS (and disk if `fsync`)."""
        self._w.flush()
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())
        if self.tlog is not None:
            self.tlog.flush()

    @property
    def bytes(self) -> int:
        """Bytes in the file so far (the chunk in progress not included)."""
        return self._f.tell()

    def close(self) -> None:
        """Write the summary and footer and close the file."""
        if self.closed:
            return
        self.closed = True
        try:
            self._w.finish()
            self._f.flush()
            if self._fsync:
                os.fsync(self._f.fileno())
        finally:
            self._f.close()
            if self._index is not None:
                self._index.close()
            if self.tlog is not None:
                self.tlog.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _NullFile:
    """The file of a LogWriter that writes to a sink, not to disk."""

    def flush(self) -> None:
        pass

    def tell(self) -> int:
        return 0

    def close(self) -> None:
        pass

    def fileno(self) -> int:
        raise OSError("no file")


# ------------------------------------------------------------------ the writer thread


_STOP = object()


class _WriterThread(threading.Thread):
    """Drains the recorder's queue into LogWriters, flushing and rotating."""

    # Every YIELD_EVERY messages the thread sleeps YIELD_S: a real sleep, because a
    # `time.sleep(0)` lets this thread take the GIL straight back before the event loop's
    # thread has woken up, which then waits the whole 5 ms switch interval.
    YIELD_EVERY = 4
    YIELD_S = 0.0001
    BATCH_S = 0.02  # how often the thread wakes to drain the queue

    def __init__(self, rec: Recorder, first_path: Path) -> None:
        # not a daemon: at exit the interpreter waits for the file's summary to be written
        super().__init__(name="recorder-writer", daemon=False)
        self.rec = rec
        self.path = first_path
        self.opened: Future[None] = Future()
        self.done: Future[None] = Future()
        self.writer: LogWriter | None = None
        self.latest: dict[str, tuple[int, Any]] = {}

    def _open(self, path: Path) -> None:
        rec = self.rec
        meta = dict(rec.metadata, started=datetime.now(UTC).isoformat(), part=str(len(rec.files) + 1))
        tlog = tlog_beside(path) if rec.settings.tlog else None
        self.writer = LogWriter(path, rec.settings.chunk_bytes, meta, rec.settings.foxglove,
                                rec.settings.fsync, rec.settings.scene_hz, tlog=tlog)
        self.opened_at = time.monotonic()
        rec.files.append(str(path))
        rec.file = str(path)
        if tlog is not None:
            rec.tlogs.append(str(tlog))

    def _rotate(self) -> None:
        assert self.writer is not None
        self.writer.close()
        self.rec.bytes_closed += self.writer.path.stat().st_size
        self.rec.skipped += self.writer.skipped
        self._open(self.rec._next_path(self.writer.path))
        # each part stands alone: it starts with the last value of every topic
        now = time.time_ns()
        for topic, (_, msg) in self.latest.items():
            self.writer.write(topic, msg, now, live=False)

    def run(self) -> None:
        rec = self.rec
        s = rec.settings
        try:
            self._open(self.path)
        except OSError as exc:
            if not self.opened.done():
                self.opened.set_exception(exc)
            _resolve_future(self.done)
            return
        _resolve_future(self.opened)
        assert self.writer is not None
        q = rec._queue
        last_flush = time.monotonic()
        n = 0
        try:
            stop = False
            while not stop:
                # wake on a timer, not per message: a thread woken by every publish grabs the
                # GIL whenever the loop's thread makes a syscall (the relay's sendto), and the
                # loop then waits for it; in batches the loop runs uncontended in between
                time.sleep(self.BATCH_S)
                while True:
                    try:
                        item = q.get_nowait()
                    except queue.Empty:
                        break
                    if item is _STOP:
                        stop = True
                        break
                    log_ns, topic, msg = item[:3]
                    try:
                        if self.writer.write(topic, msg, log_ns, len(item) == 3):
                            rec.written += 1
                            self.latest[topic] = (log_ns, msg)
                    except OSError:
                        raise
                    except Exception as exc:  # one odd message must not end the recording
                        rec.skipped += 1
                        if rec.skipped == 1:
                            log.warning("recorder: cannot encode %s (%s); skipped", topic, exc)
                    rec.processed += 1
                    n += 1
                    if n % self.YIELD_EVERY == 0:
                        time.sleep(self.YIELD_S)  # let the event loop thread take the GIL
                    if n % 256 == 0 and time.monotonic() - last_flush >= s.flush_s:
                        break  # a long backlog must not hold back the flush
                now = time.monotonic()
                if now - last_flush >= s.flush_s:
                    self.writer.flush()
                    last_flush = now
                    rec.bytes_current = self.writer.bytes
                    if (s.max_bytes and self.writer.bytes >= s.max_bytes) or (
                        s.max_s and now - self.opened_at >= s.max_s
                    ):
                        self._rotate()
            # the stop sentinel comes after everything enqueued before stop(): nothing is lost
        except Exception as exc:
            rec.error = f"{type(exc).__name__}: {exc}"
            log.exception("recorder: writing %s failed", rec.file)
        finally:
            try:
                if not self.writer.closed:
                    self.writer.close()
                    rec.bytes_closed += self.writer.path.stat().st_size
                    rec.skipped += self.writer.skipped
            except Exception as exc:
                rec.error = rec.error or f"closing {rec.file}: {type(exc).__name__}: {exc}"
            rec.bytes_current = 0
            _resolve_future(self.done)


# ------------------------------------------------------------------ the service


class RecordError(Exception):
    """A recording cannot start or stop; the message says why."""


class Recorder:
    """Records every bus topic to MCAP from the moment `start` is awaited until `stop`.

    Args:
        bus: the ground station's bus.
        settings: the `[record]` table.
        metadata: stored in every file (vehicle id, ...).
    """

    def __init__(self, bus: Any, settings: RecordSettings | None = None,
                 metadata: dict[str, str] | None = None) -> None:
        self.bus = bus
        self.settings = settings or RecordSettings()
        self.metadata = dict(metadata or {})
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._thread: _WriterThread | None = None
        self._undo: Callable[[], None] | None = None
        self._lock = asyncio.Lock()
        self.file: str | None = None
        self.files: list[str] = []
        self.tlogs: list[str] = []  # the `.tlog` beside each of `files` (`[record] tlog`)
        self.enqueued = 0
        self.processed = 0  # taken off the queue (written or skipped)
        self.written = 0
        self.dropped = 0
        self.skipped = 0
        self.bytes_closed = 0
        self.bytes_current = 0
        self.error: str | None = None
        self.started_t: float | None = None
        self.stopped_t: float | None = None

    @property
    def recording(self) -> bool:
        return self._thread is not None and not self._thread.done.done()

    # -------------------------------------------------------------- publish path

    def _on_publish(self, topic: str, msg: Any) -> None:
        # the only recorder code on the publish path: a clock read and a queue append
        if self.enqueued - self.processed >= self.settings.max_queue:
            self.dropped += 1
            return
        self._queue.put((time.time_ns(), topic, msg))
        self.enqueued += 1

    # -------------------------------------------------------------- paths

    def _resolve(self, path: str | None) -> Path:
        target = Path(path or self.settings.directory).expanduser().absolute()
        if target.suffix.lower() == ".mcap":
            target.parent.mkdir(parents=True, exist_ok=True)
            return _unused(target)
        if target.exists() and not target.is_dir():
            raise RecordError(f"record: {str(target)!r} exists and is not a directory; "
                              "give a directory or a FILE.mcap")
        target.mkdir(parents=True, exist_ok=True)
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        vehicle = self.metadata.get("vehicle", "gs")
        return _unused(target / f"{vehicle}-{stamp}.mcap")

    def _next_path(self, current: Path) -> Path:
        """The next part's name: `NAME-001.mcap`, `NAME-002.mcap`, ... next to the first."""
        first = Path(self.files[0])
        return _unused(first.with_name(f"{first.stem}-{len(self.files):03d}.mcap"))

    # -------------------------------------------------------------- control

    async def start(self, path: str | None = None) -> dict[str, Any]:
        """Open a file and record from now on.

        Args:
            path: a `.mcap` file (an existing one is never overwritten: `-1`, `-2` is appended)
                or a directory for auto-named files; default the `[record] directory`.
        """
        async with self._lock:
            if self.recording:
                raise RecordError(f"already recording to {self.file}")
            try:
                target = self._resolve(path)
            except OSError as exc:
                raise RecordError(f"record: cannot create {path!r}: {exc.strerror}") from None
            self._queue = queue.SimpleQueue()
            self.enqueued = self.processed = self.written = self.dropped = self.skipped = 0
            self.bytes_closed = self.bytes_current = 0
            self.files = []
            self.tlogs = []
            self.error = None
            thread = _WriterThread(self, target)
            thread.start()
            try:
                await asyncio.wrap_future(thread.opened)
            except OSError as exc:
                raise RecordError(f"record: cannot open {str(target)!r}: {exc.strerror}") from None
            self._thread = thread
            self.started_t = time.time()
            self.stopped_t = None
            # the state at the start (retained VSL state, link health, last alarm, ...) first,
            # marked as such (a 4-tuple): the .tlog takes only packets received from now on
            for topic in self.bus.topics():
                self._queue.put((time.time_ns(), topic, self.bus.latest(topic), False))
                self.enqueued += 1
            self._undo = self.bus.listen("*", self._on_publish)
            log.info("recording to %s", target)
            return self.status()

    async def stop(self) -> dict[str, Any]:
        """Stop recording: write what is queued, the summary and the footer, close the file."""
        async with self._lock:
            thread = self._thread
            if thread is None:
                raise RecordError("not recording")
            self._detach()
            self._queue.put(_STOP)
            # shielded: a cancelled stop must not cancel the thread's future under it
            await asyncio.shield(asyncio.wrap_future(thread.done))
            thread.join()
            self._thread = None
            self.stopped_t = time.time()
            log.info("recording stopped: %s (%d messages)", ", ".join(self.files), self.written)
            return self.status()

    def _detach(self) -> None:
        if self._undo is not None:
            self._undo()
            self._undo = None

    def poll(self) -> None:
        """Called periodically on the loop: a writer that died stops feeding its queue."""
        if self._thread is not None and self._thread.done.done() and self._undo is not None:
            self._detach()

    def status(self) -> dict[str, Any]:
        """`GET /api/record` and the `record` section of `/api/state`."""
        thread = self._thread
        end = self.stopped_t if not self.recording else time.time()
        return {
            "recording": self.recording,
            "file": self.file,
            "files": list(self.files),
            "tlogs": list(self.tlogs),
            "bytes": self.bytes_closed + self.bytes_current,
            "messages": self.written,
            "queued": max(0, self.enqueued - self.processed) if thread else 0,
            "dropped": self.dropped,
            "skipped": self.skipped + (thread.writer.skipped if self.recording and thread and thread.writer
                                       else 0),
            "started_t": self.started_t,
            "duration_s": (end - self.started_t) if self.started_t and end else 0.0,
            "error": self.error,
        }

    async def on_marker(self, cmd: m.MarkerCommand) -> m.CommandResult:
        """`cmd/marker`: publish an operator marker (it is recorded like every message)."""
        text = cmd.text if isinstance(cmd.text, str) else ""
        text = " ".join(text.split())  # no control characters or newlines in a log line
        if not text:
            return m.CommandResult(False, "invalid", "marker text is empty")
        if len(text) > 500:
            return m.CommandResult(False, "invalid", f"marker text is {len(text)} characters; at most 500")
        marker = m.Marker(time.time(), text)
        self.bus.publish("marker", marker)
        detail = f"marker {text!r}" + ("" if self.recording else " (not recording)")
        return m.CommandResult(True, "accepted", detail, data={"t": marker.t, "text": text,
                                                               "recording": self.recording})


def _resolve_future(fut: Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


def _unused(path: Path) -> Path:
    """`path`, or `path` with `-1`, `-2`, ... appended to its stem if it (or its `.tlog`)
    exists already."""
    def free(p: Path) -> bool:
        return not p.exists() and not tlog_beside(p).exists()

    if free(path):
        return path
    for i in range(1, 10_000):
        candidate = path.with_name(f"{path.stem}-{i}{path.suffix}")
        if free(candidate):
            return candidate
    raise RecordError(f"record: no free file name next to {str(path)!r}")
