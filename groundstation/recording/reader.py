"""Reading recorded logs, tolerant to a crash: the MCAP reader every log user shares.

`LogReader` reads an MCAP file record by record with the `mcap` package's record parsers,
validating each chunk's CRC. A file whose recording was killed has no summary or footer: the
reader yields everything in it and says where it stopped (`truncated`). A file cut inside a
record (a partial copy, a full disk) raises `LogError` unless `salvage`; damage in the middle
(bad magic, a CRC mismatch, a record that does not parse) always does, with the byte offset.
Used by replay, the report, export and repair; `Progress` is the command line's progress bar.
"""

from __future__ import annotations

import io
import json
import os
import struct
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
_KNOWN_OPCODES = {int(o) for o in Opcode}


def bus_topic(channel: str, schema: str = "") -> str:
    """The bus topic of a recorded channel: `/vehicle/attitude` (recordings since the rename) and
    `vehicle/attitude` (before) are both `vehicle/attitude`; a Foxglove view (`/tf`, `/log`,
    `/pose/uav`, `/scene`, `/location`: a `foxglove.*` schema) keeps its name."""
    if channel.startswith("/") and not schema.startswith("foxglove."):
        return channel[1:]
    return channel


class LogError(Exception):
    """A log cannot be read; the message says what is wrong and where (byte offset)."""


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One message of a log, undecoded."""

    topic: str
    log_ns: int
    publish_ns: int
    data: bytes
    schema: str  # "groundstation.Attitude", "foxglove.Log", or "" (schema-less)
    encoding: str  # "json"
    channel: str = ""  # the name in the file: `/vehicle/attitude` (or `vehicle/attitude` before)

    def json(self) -> Any:
        return json.loads(self.data)


ProgressFn = Callable[[int, int], None]


class LogReader:
    """Sequential, crash-tolerant reader of one MCAP log.

    Args:
        path: the `.mcap` file.
        strict: make a file without a footer (a recording that was killed) an error too.
        progress: called with (bytes read, file size) after each record.
        salvage: a file cut inside a record (truncated by a copy, a full disk) is an error
            unless this is set; then everything before the cut is read.
    """

    def __init__(self, path: str | os.PathLike[str], strict: bool = False,
                 progress: ProgressFn | None = None, salvage: bool = False) -> None:
        self.path = Path(path)
        self.strict = strict
        self.salvage = salvage
        self.progress = progress
        self.truncated: str | None = None  # set when the file ends early
        self.complete = False  # a footer was read
        self.metadata: dict[str, dict[str, str]] = {}
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        try:
            self.size = self.path.stat().st_size
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror}") from None

    def _where(self, offset: int) -> str:
        return f"{self.path}: at byte {offset} of {self.size}"

    def _register(self, rec: Any) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)


    def _stop(self, offset: int, why: str, partial: bool = False) -> None:
        text = f"{self._where(offset)}: {why}"
        if partial and not self.salvage:
            raise LogError(f"{text}; --salvage reads the messages before it")
        if self.strict:
            raise LogError(text)
        self.truncated = text

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogRecord]:
        """Every message in file order (which is recording order), optionally only `topics`."""
        for ch, sc, msg in self.raw(topics):
            yield LogRecord(bus_topic(ch.topic, sc.name if sc else ""), msg.log_time, msg.publish_time,
                            bytes(msg.data), sc.name if sc else "", ch.message_encoding, ch.topic)

    def raw(self, topics: Iterable[str] | None = None) -> Iterator[tuple[Channel, Schema | None, Message]]:
        """The MCAP records of every message: (channel, schema or None, message); `topics` are
        bus topics (`vehicle/attitude`), which match either name in the file (`bus_topic`)."""
        wanted = set(topics) if topics is not None else None
        names: dict[int, str] = {}  # channel id -> its bus topic
        try:
            f = open(self.path, "rb")  # noqa: SIM115 - closed in finally
        except OSError as exc:
            raise LogError(f"{self.path}: cannot open: {exc.strerror}") from None
        try:
            if f.read(8) != MAGIC:
                raise LogError(f"{self._where(0)}: not an MCAP file (bad magic)")
            while True:
                offset = f.tell()
                head = f.read(9)
                if not head:
                    self._stop(offset, "ends without a footer (the recording was interrupted); "
                                       "everything before this point was read")
                    return
                if len(head) < 9:
                    self._stop(offset, "truncated inside a record header", partial=True)
                    return
                opcode, length = struct.unpack("<BQ", head)
                if opcode not in _KNOWN_OPCODES and opcode < 0x80:
                    raise LogError(f"{self._where(offset)}: corrupt: unknown record type 0x{opcode:02x}")
                if length > self.size - offset - 9:
                    name = Opcode(opcode).name if opcode in _KNOWN_OPCODES else hex(opcode)
                    self._stop(offset, f"truncated {name} record ({length} bytes announced, "
                                       f"{self.size - offset - 9} left)", partial=True)
                    return
                body = f.read(length)
                if self.progress is not None:
                    self.progress(f.tell(), self.size)
                if opcode == Opcode.FOOTER:
                    self.complete = True
                    if self.progress is not None:
                        self.progress(self.size, self.size)
                    return
                if opcode not in (Opcode.CHUNK, Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL,
                                  Opcode.METADATA):
                    continue  # indexes, statistics, summary repeats: nothing we need
                try:
                    stream = ReadDataStream(io.BytesIO(body))
                    if opcode == Opcode.CHUNK:
                        chunk = Chunk.read(stream)
                        records = breakup_chunk(chunk, validate_crc=True)
                    elif opcode == Opcode.MESSAGE:
                        records = [Message.read(stream, length)]
                    elif opcode == Opcode.SCHEMA:
                        records = [Schema.read(stream)]
                    elif opcode == Opcode.CHANNEL:
                        records = [Channel.read(stream)]
                    else:
                        records = [Metadata.read(stream)]
                except Exception as exc:
                    name = Opcode(opcode).name
                    why = str(exc) or type(exc).__name__
                    raise LogError(f"{self._where(offset)}: corrupt {name} record: {why}") from None
                for rec in records:
                    if isinstance(rec, Message):
                        ch = self.channels.get(rec.channel_id)
                        if ch is not None and wanted is not None and rec.channel_id not in names:
                            sc = self.schemas.get(ch.schema_id)
                            names[rec.channel_id] = bus_topic(ch.topic, sc.name if sc else "")
                        if ch is not None and (wanted is None or names[rec.channel_id] in wanted):
                            yield ch, self.schemas.get(ch.schema_id), rec
                    else:
                        self._register(rec)
        finally:
            f.close()


def iter_log(path: str | os.PathLike[str], topics: Iterable[str] | None = None,
             strict: bool = False, salvage: bool = False) -> Iterator[LogRecord]:
    """The messages of a log (see `LogReader`); raises `LogError` on a corrupt file.

    Args:
        path: the `.mcap` file.
        topics: only these topics (default all).
        strict: a file without a footer is an error too.
        salvage: read a file cut inside a record up to the cut.
    """
    yield from LogReader(path, strict, salvage=salvage).messages(topics)


class Progress:
    """A one-line progress bar on stderr.

    Args:
        label: shown before the bar.
        stream: default sys.stderr.
    """

    def __init__(self, label: str, stream: Any = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self._last = 0.0

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self._last < 0.1 and done < total:
            return
        self._last = now
        frac = done / total if total else 1.0
        bar = "#" * int(frac * 30)
        self.stream.write(f"\r{self.label} [{bar:<30}] {frac * 100:5.1f} %")
        self.stream.flush()

    def end(self) -> None:
        self.stream.write("\n")
        self.stream.flush()
