"""MAVLink telemetry logs (`.tlog`), the format MAVProxy writes and every MAVLink tool reads
(MAVExplorer, mavlogdump, QGroundControl's log replay, UAV Log Viewer, pymavlink's
`mavutil.mavlink_connection("FILE.tlog")`): for each packet, its time as a big-endian unsigned
64-bit count of microseconds since the Unix epoch, then the packet's bytes exactly as received.
No header, no index: a file cut anywhere reads up to the cut.

One writer for both roads a tlog is made: live beside each `.mcap` the recorder writes
(`recorder.LogWriter`, `[record] tlog`) and after the fact from a recording
(`export.to_tlog`, `groundstation export --tlog`).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import IO

STAMP = struct.Struct(">Q")  # microseconds since the Unix epoch, big-endian
SUFFIX = ".tlog"


def tlog_beside(mcap: str | os.PathLike[str]) -> Path:
    """The `.tlog` that goes with a recording: the same name, `.tlog` for `.mcap`."""
    return Path(mcap).with_suffix(SUFFIX)


class TlogWriter:
    """A `.tlog` being written; not thread-safe (one owner, like `LogWriter`).

    Args:
        path: the file to create (truncated if it exists).
        fsync: fsync on every `flush`.
    """

    def __init__(self, path: str | os.PathLike[str], fsync: bool = False) -> None:
        self.path = Path(path)
        self._f: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._fsync = fsync
        self.packets = 0
        self.closed = False

    def write(self, t_us: int, packet: bytes) -> None:
        """Append one packet received at `t_us` (microseconds since the Unix epoch)."""
        self._f.write(STAMP.pack(t_us))
        self._f.write(packet)
        self.packets += 1

    def flush(self) -> None:
        self._f.flush()
        if self._fsync:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.flush()
        finally:
            self._f.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
