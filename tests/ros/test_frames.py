"""REP-105 frame ids in recordings (and so in live Foxglove: the same `LogWriter`): `map`,
`base_link`, `vsl_tip`; the shipped Foxglove layout names those frames. A recording from
before the rename (frames `world`/`uav`/`tip`) still reports, replays and exports to ROS with
the new names: the readers use the bus topics. A new recording's bus channels have a leading
slash (`/vehicle/attitude`); the readers give the bus topic for either name."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from groundstation.core import messages as m
from groundstation.recording.recorder import LogWriter
from groundstation.replay.service import LoadedLog
from groundstation.ros.export import to_bag
from groundstation.ros.names import BASE_LINK, MAP, RENAMED_FRAMES, VSL_TIP
from tests import ROOT

T = 1_800_000_000.0


def _flight(w: Any) -> None:
    for i in range(20):
        t = T + i * 0.1
        ns = int(t * 1e9)
        w.write("vehicle/attitude", m.Attitude(t, 0.01, -0.02, 0.3, 0.0, 0.0, 0.0), ns)
        w.write("vehicle/pose", m.VehiclePose(t, (0.0, 0.0, 2.0), "mocap"), ns + 1)
        w.write("tip/state", m.TipState(t, (0.1, 0.0, 1.0), (0.05, -0.01), "mocap"), ns + 2)
        w.write("vehicle/global_position", m.GlobalPosition(t, 55.78, 12.52, 20.0, 2.0), ns + 3)


def _derived(path: Path) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if ch.topic.startswith("/"):
                out.setdefault(ch.topic, []).append(json.loads(msg.data))
    return out


def test_recordings_use_rep105_frames_and_the_layout_follows(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    with LogWriter(path, scene_hz=10.0) as w:
        _flight(w)
    d = _derived(path)
    assert {(x["parent_frame_id"], x["child_frame_id"]) for x in d["/tf"]} == {(MAP, BASE_LINK), (MAP, VSL_TIP)}
    assert {x["frame_id"] for x in d["/pose/uav"] + d["/pose/tip"]} == {MAP}
    assert {x["frame_id"] for x in d["/location"]} == {BASE_LINK}
    assert {e["frame_id"] for s in d["/scene"] for e in s["entities"]} == {MAP}
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    text = json.dumps(layout)
    for old in RENAMED_FRAMES:  # no old frame name is left in the layout
        assert f'"frame:{old}"' not in text and f'"frameId": "{old}"' not in text
    three_d = next(v for k, v in layout["configById"].items() if k.startswith("3D!"))
    assert three_d["followTf"] == MAP
    assert {f"frame:{x}" for x in (MAP, BASE_LINK, VSL_TIP)} <= set(three_d["transforms"])
    doc = (ROOT / "docs" / "recording.md").read_text()
    assert all(f"`{old}` -> `{new}`" in doc for old, new in RENAMED_FRAMES.items())


def test_a_recording_from_before_the_rename_still_opens_and_exports_with_the_new_names(tmp_path: Path) -> None:
    """An old-named file, written as the recorder wrote it then: `/tf` world -> uav."""
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="groundstation", library="groundstation")
        w.add_metadata("groundstation", {"vehicle": "old", "bytes_encoding": "base64"})
        sid = w.register_schema("groundstation.VehiclePose", "jsonschema",
                                json.dumps(m.json_schema(m.VehiclePose)).encode())
        cid = w.register_channel("vehicle/pose", "json", sid)
        fsid = w.register_schema("foxglove.FrameTransform", "jsonschema", b"{}")
        fcid = w.register_channel("/tf", "json", fsid)
        for i in range(10):
            ns = int((T + i * 0.1) * 1e9)
            w.add_message(cid, ns, json.dumps(m.to_dict(m.VehiclePose(ns / 1e9, (0.0, 0.0, 1.0 + i), "mocap"))).encode(), ns)
            w.add_message(fcid, ns, json.dumps({"parent_frame_id": "world", "child_frame_id": "uav"}).encode(), ns)
        w.finish()
    loaded = LoadedLog(str(path))
    assert len(loaded) == 10 and loaded.decode(9).position == (0.0, 0.0, 10.0)
    seen: list[tuple[int, int]] = []
    counts, _ = to_bag(path, tmp_path / "old.bag", "ros1", progress=lambda done, total: seen.append((done, total)))
    assert seen and seen[-1][0] == seen[-1][1] == path.stat().st_size  # the progress bar reaches its end
    assert counts == {"/mavros/local_position/pose": 10, "/tf": 10}
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "old.bag"]) as r:
        tf: list[Any] = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages() if c.topic == "/tf"]
    assert {(x.transforms[0].header.frame_id, x.transforms[0].child_frame_id) for x in tf} == {(MAP, BASE_LINK)}


def test_recorded_channels_have_a_leading_slash_and_both_names_read(tmp_path: Path,
                                                                    capsys: Any) -> None:
    """A new recording's bus channels are `/vehicle/attitude`, ...; readers give the bus topics
    for it and for an old-named file alike, and `export --topic` takes either name."""
    from groundstation import cli
    from groundstation.recording.reader import LogReader
    from groundstation.report.report import write_report

    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    with LogWriter(new, scene_hz=10.0) as w:
        _flight(w)
    with LogWriter(old, scene_hz=10.0, bus_prefix="") as w:  # as the recorder wrote them before
        _flight(w)
    with open(new, "rb") as f:
        names = {ch.topic for ch in (make_reader(f).get_summary() or _no_summary()).channels.values()}
    assert names >= {"/vehicle/attitude", "/vehicle/pose", "/tip/state", "/vehicle/global_position", "/tf"}
    assert all(t.startswith("/") for t in names)
    with open(old, "rb") as f:
        old_names = {ch.topic for ch in (make_reader(f).get_summary() or _no_summary()).channels.values()}
    assert "vehicle/attitude" in old_names and "/vehicle/attitude" not in old_names
    for path in (new, old):
        recs = list(LogReader(path).messages(["vehicle/attitude", "tip/state", "/tf"]))
        assert {r.topic for r in recs} == {"vehicle/attitude", "tip/state", "/tf"}
        assert len([r for r in recs if r.topic == "vehicle/attitude"]) == 20
        loaded = LoadedLog(str(path))
        assert len(loaded.by_topic["vehicle/attitude"]) == 20 and "/vehicle/attitude" not in loaded.by_topic
        counts, _ = to_bag(path, tmp_path / f"{path.stem}.bag", "ros1")
        assert counts["/mavros/imu/data"] == 20 and counts["/vsl/tip/pose"] == 20
        rep = write_report(path, tmp_path / f"r_{path.stem}", figures_too=False)
        assert rep["t0"] == T
        for name in ("vehicle/attitude", "/vehicle/attitude"):
            out = tmp_path / f"{path.stem}{name.count('/')}.csv"
            assert cli.main(["export", str(path), "--topic", name, "-o", str(out)]) == 0
            assert len(out.read_text().splitlines()) == 21
    assert cli.main(["export", str(new), "--list"]) == 0
    listed = capsys.readouterr().out
    assert "  /vehicle/attitude\n" in listed and "  vehicle/attitude\n" not in listed


def _no_summary() -> Any:
    raise AssertionError("no summary")
