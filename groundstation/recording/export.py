"""Logs out: CSV of chosen topics, MAVLink `.tlog`, and repair of an interrupted recording.

`groundstation export` is the command line's front door; every function reads through
`recording.reader.LogReader`, so a truncated log is read as far as it goes and said so.
"""

from __future__ import annotations

import csv
import fnmatch
import os
import sys
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from groundstation.core.messages import decode_bytes
from groundstation.recording.autopilot_time import COLUMN, AutopilotTime, PacketDecoder, boot_seconds
from groundstation.recording.reader import LogError, LogReader
from groundstation.recording.tlog import TlogWriter


def open_log(path: str | os.PathLike[str], strict: bool = False, salvage: bool = False,
             topic_map: str | None = None) -> LogReader:
    """Our MCAP's reader, or a ROS bag's (`ros/bag_in.py`: the same records) for a `.bag` or a
    ROS 2 bag folder."""
    if topic_map is None and not Path(path).is_dir() and Path(path).suffix != ".bag":
        return LogReader(path, strict, salvage=salvage)
    from groundstation.ros.bag_in import open_log as open_any

    reader: LogReader = open_any(path, strict, salvage, topic_map=topic_map)
    return reader


def topic_counts(path: str | os.PathLike[str], strict: bool = False, salvage: bool = False,
                 topic_map: str | None = None) -> dict[str, int]:
    """Messages per topic in a log, by the names in the file (`/vehicle/attitude`, or
    `vehicle/attitude` in a recording from before the leading slash)."""
    counts: dict[str, int] = {}
    for rec in open_log(path, strict, salvage, topic_map).messages():
        name = rec.channel or rec.topic
        counts[name] = counts.get(name, 0) + 1
    return dict(sorted(counts.items()))


def flatten(value: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """`{"p": [1, 2], "a": {"b": 3}}` -> `{"p[0]": 1, "p[1]": 2, "a.b": 3}`."""
    out = {} if out is None else out
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            flatten(v, f"{prefix}[{i}]", out)
    else:
        out[prefix] = value
    return out


def to_csv(path: str | os.PathLike[str], topics: list[str], out: str, strict: bool = False,
           salvage: bool = False, topic_map: str | None = None,
           autopilot_time: bool = False) -> tuple[int, str | None]:
    """Write the messages of `topics` (names or globs) as CSV; returns (rows, truncation warning).

    Columns: `log_time` (Unix s), `topic`, then the union of the flattened fields in first-seen
    order; with `autopilot_time` (an MCAP recording only) a `t_autopilot_wall` column after
    `log_time`: the autopilot's own stamp of the message on our clock (`autopilot_time.py`),
    empty for a message without one.
    """
    at = AutopilotTime.from_log(path, strict, salvage) if autopilot_time else None
    reader = open_log(path, strict, salvage, topic_map)
    rows: list[tuple[float, str, dict[str, Any]]] = []
    columns: dict[str, None] = {}
    for rec in reader.messages():
        name = rec.channel or rec.topic
        # a bus topic is matched by either name (`vehicle/attitude`, `/vehicle/attitude`)
        forms = {name, rec.topic} | (set() if rec.topic.startswith("/") else {"/" + rec.topic})
        if not any(f == t or fnmatch.fnmatchcase(f, t) for t in topics for f in forms):
            continue
        try:
            flat = flatten(rec.json())
        except ValueError:
            raise LogError(f"{path}: message on {rec.topic} at {rec.log_ns / 1e9:.3f} is not JSON") from None
        for k in flat:
            columns.setdefault(k, None)
        if at is not None:
            d = rec.json()
            wall = at.for_record(rec.topic, d) if isinstance(d, dict) else None
            flat[COLUMN] = "" if wall is None else f"{wall:.6f}"
        rows.append((rec.log_ns / 1e9, name, flat))
    if not rows:
        raise LogError(f"{path}: no messages on {', '.join(topics)} (see --list)")
    fh = sys.stdout if out == "-" else open(out, "w", newline="", encoding="utf-8")  # noqa: SIM115
    try:
        w = csv.writer(fh)
        extra = [COLUMN] if at is not None else []
        w.writerow(["log_time", *extra, "topic", *columns])
        for t, topic, flat in rows:
            w.writerow([f"{t:.6f}", *(flat[c] for c in extra), topic,
                        *("" if flat.get(c) is None else flat[c] for c in columns)])
    finally:
        if fh is not sys.stdout:
            fh.close()
    return len(rows), reader.truncated


def to_tlog(path: str | os.PathLike[str], out: str, strict: bool = False, salvage: bool = False,
            autopilot_time: bool = False) -> int:
    """Write `mavlink/raw` (received packets) as a .tlog: each packet after its big-endian u64
    timestamp in microseconds, the format MAVProxy writes and QGC/MAVExplorer read (`tlog.py`,
    the same writer as the recorder's live `.tlog`).

    The stamp is the packet's receive time; with `autopilot_time`, a packet that carries the
    autopilot's own stamp (`time_boot_ms`, a boot-relative `time_usec`) is stamped with it on
    our clock instead (`autopilot_time.py`), so its tlog time is when the autopilot sampled it;
    the file keeps the order of reception."""
    n = 0
    at = AutopilotTime.from_log(path, strict, salvage) if autopilot_time else None
    dec = PacketDecoder() if autopilot_time else None
    with TlogWriter(out) as fh:
        reader = LogReader(path, strict, salvage=salvage)
        for rec in reader.messages(["mavlink/raw"]):
            # the metadata record comes before any message: base64 since it names it, hex before
            encoding = reader.metadata.get("groundstation", {}).get("bytes_encoding", "hex")
            try:
                d = rec.json()
            except ValueError:
                continue
            if not isinstance(d, dict) or d.get("direction", "in") != "in" or not isinstance(d.get("data"), str):
                continue
            try:
                packet = decode_bytes(d["data"], encoding)
            except ValueError:
                continue
            t_us = rec.log_ns // 1000
            if at is not None and dec is not None and d.get("msg_type") in dec.types:
                m = dec.decode(packet)
                b = boot_seconds(m) if m is not None else None
                if b is not None:
                    t_us = round(at.wall(b, rec.log_ns / 1e9) * 1e6)
            fh.write(t_us, packet)
            n += 1
    return n



def repair(path: str | os.PathLike[str], out: str | os.PathLike[str]) -> tuple[int, str | None]:
    """Rewrite a log (typically an interrupted recording) as a complete MCAP file with a summary,
    so the `mcap` package's readers, Foxglove and PlotJuggler open it.

    Args:
        path: the damaged or unfinished log.
        out: the new file (not `path`).

    Returns:
        (messages written, where the original stopped or None).
    """
    if Path(out).resolve() == Path(path).resolve():
        raise LogError(f"{out}: the repaired file must be a new file")
    reader = LogReader(path, salvage=True)
    n = 0
    with open(out, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="groundstation", library="groundstation")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for channel, schema, message in reader.raw():
            if schema is not None and schema.id not in schema_ids:
                schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channel_ids:
                channel_ids[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding,
                    schema_ids.get(channel.schema_id, 0), dict(channel.metadata))
            w.add_message(channel_ids[channel.id], message.log_time, message.data,
                          message.publish_time, message.sequence)
            n += 1
        for name, meta in reader.metadata.items():
            w.add_metadata(name, dict(meta, repaired_from=str(path)))
        w.finish()
    return n, reader.truncated
