"""Every recorded channel passes Foxglove's (and Lichtblick's) JSON-schema reader.

The schemas are read back from a real recording made by the product (`groundstation demo`:
the simulator and the ground station, every endpoint on an ephemeral port, `--record`), and
`foxglove_rules.check_schema` (the reader's rules, ported) is applied to each channel.
"""

from __future__ import annotations

import base64
import json
import os
import re
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from groundstation.core import messages as m
from groundstation.recording.export import to_tlog
from groundstation.recording.foxglove_scene import SCENE_UPDATE_SCHEMA, SceneBuilder, sigma_color
from groundstation.recording.reader import bus_topic
from groundstation.recording.recorder import FOXGLOVE_SCHEMAS
from groundstation.replay.service import LoadedLog
from tests import ROOT
from tests.brokers import free_port
from tests.recording.foxglove_rules import Rejected, check_schema

pytestmark = pytest.mark.timeout(300)

ALL_CLASSES = sorted({*m.TOPICS.values(), *m.REQUESTS.values(), m.LinkHealth, m.TaskHealth},
                     key=lambda c: c.__name__)


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 12 s `groundstation demo --record` (teleop on, so the arms and the relay are in it)."""
    cwd = tmp_path_factory.mktemp("fox")
    path = cwd / "demo.mcap"
    u = {k: _udp_port() for k in ("mav", "leader", "licas", "fb", "ka")}
    cmd = [sys.executable, "-m", "groundstation", "demo", "--vehicle", "fox",
           "--mavlink", f"udpin:127.0.0.1:{u['mav']}", "--leader", f"127.0.0.1:{u['leader']}",
           "--licas", f"127.0.0.1:{u['licas']}", "--licas-feedback", f"127.0.0.1:{u['fb']}",
           "--licas-keepalive", f"127.0.0.1:{u['ka']}", "--mqtt", f"embedded://127.0.0.1:{free_port()}",
           "--http", f"127.0.0.1:{free_port()}", "--viser", f"127.0.0.1:{free_port()}",
           "--duration", "12", "--record", str(path)]
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=str(ROOT))
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=240)
    assert res.returncode == 0 and path.is_file(), res.stdout[-2000:] + res.stderr[-3000:]
    return path


def _channels(path: Path) -> tuple[dict[str, tuple[str, dict[str, Any]]], Counter[str], dict[str, str]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        counts: Counter[str] = Counter()
        out: dict[str, tuple[str, dict[str, Any]]] = {}
        for cid, ch in summary.channels.items():
            assert ch.schema_id, f"{ch.topic}: no schema"
            sc = summary.schemas[ch.schema_id]
            assert sc.encoding == "jsonschema" and ch.message_encoding == "json", ch.topic
            out[ch.topic] = (sc.name, json.loads(sc.data))
            counts[ch.topic] = summary.statistics.channel_message_counts.get(cid, 0) if summary.statistics else 0
        meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    return out, counts, meta.get("groundstation", {})


def _conforms(value: Any, schema: dict[str, Any], where: str) -> None:
    """The data matches the reader's view of its schema (null allowed anywhere)."""
    if value is None:
        return
    if "oneOf" in schema:
        assert value in [a["const"] for a in schema["oneOf"]], where
        return
    t = schema["type"]
    if t == "boolean":
        assert isinstance(value, bool), where
    elif t == "string":
        assert isinstance(value, str), where
        if schema.get("contentEncoding") == "base64":
            base64.b64decode(value, validate=True)
    elif t in ("number", "integer"):
        assert isinstance(value, int | float) and not isinstance(value, bool), where
    elif t == "object":
        assert isinstance(value, dict), where
        for k, v in value.items():
            if k in schema["properties"]:
                _conforms(v, schema["properties"][k], f"{where}.{k}")
    elif t == "array":
        assert isinstance(value, list), where
        for i, v in enumerate(value):
            _conforms(v, schema["items"], f"{where}[{i}]")


# ---------------------------------------------------------------- the reader's rules themselves


def test_the_ported_rules_reject_what_the_reader_rejects() -> None:
    ok = {"type": "object", "properties": {"a": {"type": "number"}}}
    check_schema(ok)
    bad = [
        {"a": {"anyOf": [{"type": "number"}, {"type": "null"}]}},
        {"a": {"type": "array", "prefixItems": [{"type": "number"}]}},
        {"a": {"enum": ["x", "y"]}},
        {"a": {"type": "string", "contentEncoding": "hex"}},
        {"a": {"type": "object"}},
        {"a": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}}},
        {"a": {"oneOf": [{"const": "x"}]}},
        {"a": {"type": "null"}},
    ]
    for props in bad:
        with pytest.raises(Rejected):
            check_schema({"type": "object", "properties": props})


@pytest.mark.parametrize("cls", ALL_CLASSES, ids=lambda c: c.__name__)
def test_every_message_class_is_readable(cls: type) -> None:
    datatypes = check_schema(m.json_schema(cls), cls.__name__)
    assert {f for f, _ in datatypes[cls.__name__]} == {f.name for f in m.dataclasses.fields(cls)}


@pytest.mark.parametrize("name", sorted(FOXGLOVE_SCHEMAS))
def test_every_foxglove_schema_is_readable(name: str) -> None:
    check_schema(FOXGLOVE_SCHEMAS[name], name)


# ---------------------------------------------------------------- a real recording


@pytest.mark.slow
def test_every_channel_of_a_real_recording_passes(recording: Path) -> None:
    channels, counts, meta = _channels(recording)
    for topic, (name, schema) in channels.items():
        try:
            check_schema(schema, name)
        except Rejected as exc:
            pytest.fail(f"{topic} ({name}) would be dropped by Foxglove: {exc}")
    # the paper's variables are all there, and each has data; the bus topics with a leading slash
    for topic in ("/vsl/state", "/vsl/progress", "/tip/state", "/vehicle/pose", "/vehicle/attitude",
                  "/mocap/uav", "/mocap/tip", "/link/mavlink", "/teleop/state", "/teleop/reference",
                  "/licas/feedback", "/mavlink/raw", "/tf", "/scene"):
        assert counts[topic] > 0, f"{topic}: not recorded ({sorted(counts)})"
    assert all(t.startswith("/") for t in channels), sorted(channels)
    assert channels["/scene"][0] == "foxglove.SceneUpdate"
    assert meta.get("bytes_encoding") == "base64"


@pytest.mark.slow
def test_recorded_data_matches_its_schema(recording: Path) -> None:
    channels, _, _ = _channels(recording)
    seen: Counter[str] = Counter()
    with open(recording, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages():
            if seen[ch.topic] >= 20:
                continue
            seen[ch.topic] += 1
            _conforms(json.loads(msg.data), channels[ch.topic][1], ch.topic)
    assert seen["/mavlink/raw"] == 20


@pytest.mark.slow
def test_raw_mavlink_is_base64_and_exports_as_before(recording: Path, tmp_path: Path) -> None:
    with open(recording, "rb") as f:
        raws = [json.loads(msg.data) for _, _, msg in make_reader(f).iter_messages(topics=["/mavlink/raw"])]
    packets = [base64.b64decode(r["data"], validate=True) for r in raws]
    assert packets and all(p[0] in (0xFD, 0xFE) for p in packets)  # MAVLink 2 / 1 magic
    n = to_tlog(recording, str(tmp_path / "x.tlog"))
    assert n == sum(1 for r in raws if r["direction"] == "in")
    blob = (tmp_path / "x.tlog").read_bytes()
    assert blob[8] in (0xFD, 0xFE)
    log = LoadedLog(str(recording))
    i = log.by_topic["mavlink/raw"][0]
    assert log.decode(i).data == packets[0]


@pytest.mark.slow
def test_scene_follows_alpha_and_sigma(recording: Path) -> None:
    with open(recording, "rb") as f:
        scenes = [json.loads(msg.data) for _, _, msg in make_reader(f).iter_messages(topics=["/scene"])]
    ids = {e["id"] for e in scenes[-1]["entities"]}
    assert ids == {"uav", "vsl", "licas", "tip"}
    vsl = next(e for e in scenes[-1]["entities"] if e["id"] == "vsl")
    assert len(vsl["lines"][0]["points"]) == 11  # 10 vertebrae
    # about 10 Hz of recorded time
    with open(recording, "rb") as f:
        times = [msg.log_time for _, _, msg in make_reader(f).iter_messages(topics=["/scene"])]
    assert all(b - a >= 99_000_000 for a, b in zip(times, times[1:], strict=False))


def test_scene_geometry() -> None:
    b = SceneBuilder(10.0)
    b.feed("vehicle/pose", m.VehiclePose(1.0, (0.0, 0.0, 2.0), "mocap"))
    b.feed("vsl/state", m.VslState(1.0, 1.0, 1.0, 0, 0, 20.0, False, None, None))
    b.feed("tip/state", m.TipState(1.0, (0.3, 0.0, 1.0), (0.0, -0.3)))
    assert b.due(0)
    scene = b.build(0)
    assert not b.due(50_000_000) and b.due(100_000_000)
    vsl = next(e for e in scene["entities"] if e["id"] == "vsl")
    line = vsl["lines"][0]
    assert line["color"] == sigma_color(1.0) and line["color"]["r"] > line["color"]["b"]  # rigid: red
    end = line["points"][-1]
    assert end["x"] > 0.2 and abs(end["y"]) < 0.01  # alpha_y -0.3: the tip swings to +x (docs/frames.md)
    assert sigma_color(0.0)["b"] > sigma_color(0.0)["r"]  # flexible: blue
    check_schema(SCENE_UPDATE_SCHEMA)
    _conforms(scene, SCENE_UPDATE_SCHEMA, "scene")


def test_old_hex_recordings_still_replay(tmp_path: Path) -> None:
    """A file from before the switch (hex bytes, no `bytes_encoding`) still replays and exports."""
    path = tmp_path / "old.mcap"
    packet = bytes([0xFD, 9, 0, 0, 1, 1, 1, 0, 0, 0]) + bytes(11)
    old_schema = {"type": "object", "properties": {"data": {"type": "string", "contentEncoding": "hex"}}}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="groundstation", library="groundstation")
        w.add_metadata("groundstation", {"vehicle": "old"})  # no bytes_encoding: hex
        sid = w.register_schema("groundstation.MavlinkRaw", "jsonschema", json.dumps(old_schema).encode())
        cid = w.register_channel("mavlink/raw", "json", sid)
        w.add_message(cid, 1_000_000_000, json.dumps({"t": 1.0, "msg_type": "HEARTBEAT", "data": packet.hex(),
                                                      "direction": "in"}).encode(), 1_000_000_000)
        w.finish()
    log = LoadedLog(str(path))
    assert log.bytes_encoding == "hex" and log.decode(0).data == packet
    assert to_tlog(path, str(tmp_path / "old.tlog")) == 1
    assert (tmp_path / "old.tlog").read_bytes()[8:] == packet


# ---------------------------------------------------------------- the shipped layout

_TOPIC = re.compile(r"^(?:(?:/[A-Za-z0-9_-]*)+|[A-Za-z0-9_-]+(?:/[A-Za-z0-9_-]*)*)")  # the grammar's topicName
_ELEMENT = re.compile(r"\.([A-Za-z0-9_-]+)(\[\d+\])?")


def _resolve(path: str, channels: dict[str, tuple[str, dict[str, Any]]]) -> None:
    """A Plot path as Foxglove parses it: topic, then `.field[index]`... that the schema has."""
    mt = _TOPIC.match(path)
    assert mt, path
    topic, rest = mt.group(0), path[mt.end():]
    assert topic in channels, f"{path}: no topic {topic!r} in the recording"
    schema = channels[topic][1]
    while rest:
        me = _ELEMENT.match(rest)
        assert me, f"{path}: cannot parse {rest!r}"
        field, index = me.group(1), me.group(2)
        assert schema.get("type") == "object" and field in schema["properties"], f"{path}: no field {field}"
        schema = schema["properties"][field]
        if index:
            assert schema["type"] == "array", f"{path}: {field} is not an array"
            schema = schema["items"]
        rest = rest[me.end():]
    assert schema.get("type") in ("number", "integer", "boolean"), f"{path}: not a plottable number"


@pytest.mark.slow
def test_the_shipped_layout_plots_what_the_recording_has(recording: Path) -> None:
    channels, counts, _ = _channels(recording)
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    cfg = layout["configById"]
    plots = [v for k, v in cfg.items() if k.startswith("Plot!")]
    assert len(plots) == 4
    # each series twice: the recorded name (`/vsl/state`) and the bus name that the live server
    # and the recordings from before the leading slash have (`vsl/state`, the same schema)
    old_names = {bus_topic(t, v[0]): v for t, v in channels.items()}
    for p in plots:
        for s in p["paths"]:
            _resolve(s["value"], channels if s["value"].startswith("/") else old_names)
    values = {s["value"] for p in plots for s in p["paths"]}
    paper = {"vsl/state.sigma", "vsl/state.sigma_target", "vsl/state.load_n", "tip/state.alpha[0]",
             "vehicle/attitude.pitch", "vehicle/pose.position[2]", "tip/state.position[2]"}
    assert paper | {"/" + v for v in paper} <= values
    assert {v for v in values if not v.startswith("/")} == {v[1:] for v in values if v.startswith("/")}
    three_d = next(v for k, v in cfg.items() if k.startswith("3D!"))
    assert three_d["topics"]["/scene"]["visible"] and channels["/scene"][0] == "foxglove.SceneUpdate"
    log = next(v for k, v in cfg.items() if k.startswith("RosOut!"))
    assert channels[log["topicToRender"]][0] == "foxglove.Log" and counts[log["topicToRender"]] > 0

    def panels(node: Any) -> set[str]:
        return {node} if isinstance(node, str) else panels(node["first"]) | panels(node["second"])

    assert panels(layout["layout"]) == set(cfg)


@pytest.mark.slow
def test_the_plot_paths_in_the_docs_resolve(recording: Path) -> None:
    channels, _, _ = _channels(recording)
    text = (ROOT / "docs" / "recording.md").read_text()
    section = text[text.index("Plot paths"):]
    section = section[:section.index("\n\n")]
    found = re.findall(r"`(/[a-z_]+/[a-z_/]+(?:\.[a-z_0-9]+(?:\[\d+\])?)+)`", section)
    assert len(found) >= 5, section
    for p in found:
        _resolve(p, channels)
        # the same without the slash in a recording from before it (the same schemas)
        _resolve(p[1:], {bus_topic(t, v[0]): v for t, v in channels.items()})
