"""The chunk index kept on disk: the same file as the plain mcap Writer, and memory that stays flat."""

from __future__ import annotations

import io
import json
import tracemalloc
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from groundstation.core import messages as m
from groundstation.recording import chunk_index
from groundstation.recording.chunk_index import SpilledChunkIndex, spill
from groundstation.recording.recorder import LogWriter

CHANNELS = 50


def _write(out: io.BytesIO, chunks: int, spilled: bool, folder: Path) -> SpilledChunkIndex | None:
    w = Writer(out, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    index = spill(w, folder) if spilled else None
    w.start(profile="test", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    ids = [w.register_channel(f"/c{i}", "json", sid) for i in range(CHANNELS)]
    t = 0
    for _ in range(chunks):
        for cid in ids:
            t += 1000
            w.add_message(cid, t, json.dumps({"v": t}).encode(), t)
        w.flush()  # one chunk per flush, as the recorder's flush_s does
    w.finish()
    return index


def test_the_file_is_byte_for_byte_the_plain_writers(tmp_path: Path) -> None:
    plain, spilled = io.BytesIO(), io.BytesIO()
    _write(plain, 40, False, tmp_path)
    index = _write(spilled, 40, True, tmp_path)
    assert index is not None and len(index) == 40 and index.bytes > 0
    assert spilled.getvalue() == plain.getvalue()
    index.close()
    # and an indexed reader finds every chunk through the summary
    summary = make_reader(io.BytesIO(spilled.getvalue())).get_summary()
    assert summary is not None and len(summary.chunk_indexes) == 40
    assert all(len(ci.message_index_offsets) == CHANNELS for ci in summary.chunk_indexes)
    n = sum(1 for _ in make_reader(io.BytesIO(spilled.getvalue())).iter_messages(topics=["/c7"]))
    assert n == 40


def _growth(chunks: int, spilled: bool, folder: Path) -> int:
    out = (folder / f"growth-{spilled}.mcap").open("wb")  # on disk: a BytesIO would grow itself
    w = Writer(out, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    index = spill(w, folder) if spilled else None
    w.start(profile="test", library="test")
    sid = w.register_schema("s", "jsonschema", b"{}")
    ids = [w.register_channel(f"/c{i}", "json", sid) for i in range(CHANNELS)]
    tracemalloc.start()
    try:
        t = 0
        for k in range(chunks):
            for cid in ids:
                t += 1
                w.add_message(cid, t, b"{}", t)
            w.flush()
            if k == 20:
                base = tracemalloc.get_traced_memory()[0]
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
        out.close()
        if index is not None:
            index.close()
    return grown


def test_memory_stays_flat_over_many_chunks(tmp_path: Path) -> None:
    # 1200 chunks = 10 minutes at the recorder's default flush_s of 0.5 s
    plain = _growth(1200, False, tmp_path)
    spilled = _growth(1200, True, tmp_path)
    assert plain > 2_000_000  # what this replaces: the writer's index objects (~2-3 kB a chunk)
    assert spilled < 100_000, f"{spilled} bytes grown over 1200 chunks"


def test_a_recording_closes_with_its_summary_and_leaves_no_index_file(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with LogWriter(path, metadata={"t": "1"}) as lw:
        for i in range(30):
            lw.write("vehicle/attitude", m.Attitude(t=float(i), roll=0.1, pitch=0.0, yaw=0.0, rollspeed=0.0,
                                                   pitchspeed=0.0, yawspeed=0.0), i * 1_000_000)
            lw.flush()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flight.mcap"]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 30


def test_only_known_mcap_versions_get_the_shortcut_and_others_fall_back_cleanly(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    # the installed mcap is one the shortcut was checked with
    assert chunk_index.version_known(chunk_index.mcap_version()), chunk_index.mcap_version()
    assert chunk_index.version_known((1, 5, 0)) and chunk_index.version_known((1, 6, 3))
    assert not chunk_index.version_known((1, 4, 0)) and not chunk_index.version_known((1, 7, 0))
    assert not chunk_index.version_known((2, 0)) and not chunk_index.version_known(None)
    # an mcap it does not know (a future 1.7, 2.0): the writer keeps its own index, untouched,
    # and the recording is the plain writer's file byte for byte
    plain, fallback = io.BytesIO(), io.BytesIO()
    _write(plain, 20, False, tmp_path)
    for future in ((1, 7, 0), (2, 0, 0)):
        monkeypatch.setattr(chunk_index, "mcap_version", lambda v=future: v)
        w = Writer(io.BytesIO())
        with caplog.at_level("INFO", logger="groundstation.recording.chunk_index"):
            assert spill(w, tmp_path) is None
        assert isinstance(getattr(w, chunk_index._ATTR), list)  # not replaced
        assert "keeps its index in memory" in caplog.text
        fallback = io.BytesIO()
        assert _write(fallback, 20, True, tmp_path) is None
        assert fallback.getvalue() == plain.getvalue()
    # a whole recording through the recorder's LogWriter on the fallback: complete, with its summary
    path = tmp_path / "fallback.mcap"
    with LogWriter(path) as lw:
        assert lw._index is None
        for i in range(10):
            lw.write("vehicle/attitude", m.Attitude(float(i), 0.1, 0.0, 0.0, 0.0, 0.0, 0.0), i * 1_000_000)
            lw.flush()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 10


def test_a_known_version_with_a_writer_of_another_shape_is_left_alone(tmp_path: Path) -> None:
    class Odd:
        _Writer__chunk_indices = ("not", "a list")

    assert spill(Odd(), tmp_path) is None
    assert Odd._Writer__chunk_indices == ("not", "a list")
