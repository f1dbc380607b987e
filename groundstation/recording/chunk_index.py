"""The MCAP writer's chunk index, kept in an anonymous file beside the recording, not in memory.

The `mcap` package's `Writer` keeps one `ChunkIndex` per chunk until `finish()`, each with a
dict of per-channel message-index offsets. The recorder finishes a chunk every `flush_s`
(0.5 s, so a crash loses little), so over a flight those Python objects grow the main process
by about 5 MB per 10 minutes with the ground station's ~50 channels (docs/reliability.md,
"Soak"). `spill(writer)` swaps that list for a `SpilledChunkIndex`: each index is serialised
at once (the same bytes `finish()` would write) into an unlinked temporary file in the
recording's folder, and read back one record at a time when the summary is written. The file
on disk is byte for byte what the plain writer writes (tests/recording/test_chunk_index.py).

The swap reaches into the writer's private attribute, so `spill` does it only for the `mcap`
versions whose writer it was checked against (`KNOWN_MCAP`: from the floor in pyproject.toml to
the newest tested, tests/recording/test_chunk_index.py and tests/cli/test_floors.py), and only
when the attribute has the expected shape. Any other writer is left as it is, with one log line:
a newer `mcap` then keeps its index in memory as it always did (it costs memory, never data).
"""

from __future__ import annotations

import importlib.metadata
import logging
import os
import struct
import tempfile
from collections.abc import Iterator
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.records import ChunkIndex

log = logging.getLogger(__name__)

_ATTR = "_Writer__chunk_indices"  # mcap.writer.Writer.__chunk_indices, name-mangled
# the mcap releases whose Writer keeps `__chunk_indices` as a plain list until finish(): [lo, hi)
KNOWN_MCAP = ((1, 5), (1, 7))


def mcap_version() -> tuple[int, ...] | None:
    """The installed mcap's version as numbers (None if it cannot be read)."""
    try:
        text = importlib.metadata.version("mcap")
    except importlib.metadata.PackageNotFoundError:
        return None
    parts: list[int] = []
    for piece in text.split("."):
        digits = "".join(c for c in piece if c.isdigit()) if piece[:1].isdigit() else ""
        if not digits:
            break
        parts.append(int(digits))
    return tuple(parts) or None


def version_known(version: tuple[int, ...] | None) -> bool:
    """The shortcut was checked against this mcap version."""
    return version is not None and KNOWN_MCAP[0] <= version[:2] < KNOWN_MCAP[1]
_HEADER = struct.Struct("<BQ")  # a record's opcode and length


class _Raw:
    """One serialised record, written back as it is."""

    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self.data)


class SpilledChunkIndex:
    """Stands in for the writer's `List[ChunkIndex]`: `append` and iteration, on disk."""

    def __init__(self, folder: str | os.PathLike[str] | None = None) -> None:
        self._f: IO[bytes] = tempfile.TemporaryFile(dir=folder)  # noqa: SIM115 - closed in close()
        self._count = 0
        self.bytes = 0

    def append(self, index: ChunkIndex) -> None:
        builder = RecordBuilder()
        index.write(builder)
        data = builder.end()
        self._f.write(data)
        self._count += 1
        self.bytes += len(data)

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[_Raw]:
        self._f.flush()
        self._f.seek(0)
        try:
            for _ in range(self._count):
                head = self._f.read(_HEADER.size)
                _opcode, length = _HEADER.unpack(head)
                yield _Raw(head + self._f.read(length))
        finally:
            self._f.seek(0, os.SEEK_END)

    def close(self) -> None:
        self._f.close()


def spill(writer: Any, folder: str | os.PathLike[str] | None = None) -> SpilledChunkIndex | None:
    """Give `writer` (an `mcap.writer.Writer` before its first chunk) an on-disk chunk index.

    Returns it (close it after `finish()`), or None if this writer keeps its index otherwise
    (an `mcap` version outside `KNOWN_MCAP`, or a writer of another shape).
    """
    version = mcap_version()
    if not version_known(version):
        log.info("mcap %s is not a version the on-disk chunk index was checked with (%s to before %s): "
                 "the writer keeps its index in memory", ".".join(map(str, version or ())) or "?",
                 ".".join(map(str, KNOWN_MCAP[0])), ".".join(map(str, KNOWN_MCAP[1])))
        return None
    current = getattr(writer, _ATTR, None)
    if not isinstance(current, list) or current:
        log.warning("mcap Writer without the expected chunk index list: it stays in memory")
        return None
    spilled = SpilledChunkIndex(folder)
    setattr(writer, _ATTR, spilled)
    return spilled
