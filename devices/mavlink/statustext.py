"""STATUSTEXT reassembly: MAVLink 2's long texts sent as chunks (`id`, `chunk_seq`).

A STATUSTEXT carries at most 50 bytes of text. The MAVLink 2 extension fields let a sender split
a longer text over several messages: `id` is an opaque non-zero key shared by the chunks of one
text (0: the message is complete on its own), `chunk_seq` counts the chunks from 0, and a chunk
whose text holds a NUL (is shorter than 50 bytes) is the last one. MAVLink 1 senders (and MAVLink
2 ones that leave the extensions out) give id 0: emitted at once.

`StatusTextAssembler.feed` takes one message's fields and returns the texts that are complete.
A text whose chunks stop coming (a lost chunk) is emitted as far as it got, with the gaps marked
`...`, after `timeout_s`, from `expire(now)`; so a lost datagram never loses the whole text. The
buffers are bounded (`max_pending` texts, `MAX_CHUNKS` chunks each): bad input is dropped and
counted in `dropped`, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

TEXT_LEN = 50  # STATUSTEXT.text: char[50]
MAX_CHUNKS = 32  # 1600 bytes: ArduPilot's longest texts are a few chunks


@dataclass(frozen=True, slots=True)
class AssembledText:
    """One whole STATUSTEXT: its severity (MAV_SEVERITY 0..7), its text, and how many chunks."""

    severity: int
    text: str
    chunks: int = 1
    complete: bool = True


@dataclass
class _Pending:
    severity: int
    first: float  # when its first chunk came (monotonic)
    chunks: dict[int, bytes] = field(default_factory=dict)
    last_seq: int | None = None


def _text_bytes(text: str | bytes) -> tuple[bytes, bool]:
    """The chunk's bytes up to its first NUL, and whether it had one (is shorter than 50)."""
    raw = text.encode("utf-8", "replace") if isinstance(text, str) else bytes(text)
    cut = raw.find(b"\x00")
    if cut >= 0:
        return raw[:cut], True
    return raw[:TEXT_LEN], len(raw) < TEXT_LEN


def _decode(raw: bytes) -> str:
    return raw.decode("utf-8", "replace").strip()


class StatusTextAssembler:
    """Reassembles chunked STATUSTEXTs, per sender (see the module docstring).

    Args:
        timeout_s: a text whose last chunk has not come this long after its first is emitted
            as far as it got.
        max_pending: texts being assembled at once; the oldest is emitted when one more starts.
    """

    def __init__(self, timeout_s: float = 1.0, max_pending: int = 8) -> None:
        self.timeout_s = timeout_s
        self.max_pending = max_pending
        self._pending: dict[tuple[object, int], _Pending] = {}
        self.dropped = 0  # chunks refused (bad seq, duplicate, too many)

    def feed(self, severity: int, text: str | bytes, text_id: int = 0, chunk_seq: int = 0,
             now: float = 0.0, sender: object = None) -> list[AssembledText]:
        """One STATUSTEXT's fields; returns the texts now complete (usually zero or one)."""
        try:
            severity = int(severity)
            text_id, chunk_seq = int(text_id or 0), int(chunk_seq or 0)
        except (TypeError, ValueError):
            self.dropped += 1
            return []
        severity = min(7, max(0, severity))
        raw, last = _text_bytes(text)
        out = self.expire(now)
        if text_id == 0:
            out.append(AssembledText(severity, _decode(raw)))
            return out
        if not 0 <= chunk_seq < MAX_CHUNKS:
            self.dropped += 1
            return out
        key = (sender, text_id)
        p = self._pending.get(key)
        if p is None:
            if len(self._pending) >= self.max_pending:
                oldest = min(self._pending, key=lambda k: self._pending[k].first)
                out.append(self._emit(self._pending.pop(oldest)))
            p = self._pending[key] = _Pending(severity, now)
        if chunk_seq in p.chunks or (p.last_seq is not None and chunk_seq > p.last_seq):
            self.dropped += 1  # a duplicate, or past the end: the text is not changed
            return out
        p.chunks[chunk_seq] = raw
        p.severity = min(p.severity, severity)
        if last:
            p.last_seq = chunk_seq
            for s in [s for s in p.chunks if s > chunk_seq]:
                del p.chunks[s]
                self.dropped += 1
        if p.last_seq is not None and len(p.chunks) == p.last_seq + 1:
            del self._pending[key]
            out.append(self._emit(p))
        return out

    def expire(self, now: float) -> list[AssembledText]:
        """The texts whose chunks stopped coming `timeout_s` ago, as far as they got."""
        if not self._pending:
            return []
        late = [k for k, p in self._pending.items()
                if not math.isfinite(now - p.first) or now - p.first >= self.timeout_s]
        return [self._emit(self._pending.pop(k)) for k in late]

    @staticmethod
    def _emit(p: _Pending) -> AssembledText:
        end = p.last_seq if p.last_seq is not None else max(p.chunks)
        parts: list[bytes] = []
        complete = p.last_seq is not None
        for s in range(end + 1):
            chunk = p.chunks.get(s)
            if chunk is None:
                complete = False
                parts.append(b"...")
            else:
                parts.append(chunk)
        if p.last_seq is None:
            parts.append(b"...")
        return AssembledText(p.severity, _decode(b"".join(parts)), len(p.chunks), complete)
