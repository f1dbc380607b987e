"""`--topic-map FILE.toml`: which topics of a lab's ROS bag hold what (docs/recording.md).

```toml
[mavros]                      # the defaults: MAVROS's own names
pose = "/mavros/local_position/pose"
[mocap]                       # /vrpn_client_node/<body>/pose or /mocap_node/<body>/pose
uav = "uav"                   # the rigid-body names
tip = "tip"
[vsl]                         # "TOPIC" (its field `data`) or "TOPIC:field.path"
sigma = "/vsl_interface/state:stiffness"
sigma_target = "/vsl_interface/state:stiffness_target"
load_n = "/vsl_interface/load_cell"
encoder = "/vsl_interface/state:encoder"
[tip]
alpha_x = "/vsl/alpha_x"
alpha_y = "/vsl/alpha_y"
[licas]                       # sensor_msgs/JointState topics
leader = "/ac1/joint_states"
```

A key the reader does not know is an error that names it (a typo must not silently read nothing).
"""

from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from groundstation.recording.reader import LogError

MAVROS = {
    "pose": "/mavros/local_position/pose",
    "imu": "/mavros/imu/data",
    "state": "/mavros/state",
    "battery": "/mavros/battery",
    "global": "/mavros/global_position/global",
}
# what `groundstation export --format ros1|ros2` writes: a bag exported here reads back
VSL = {"sigma": "/vsl/sigma", "sigma_target": "/vsl/sigma_target", "load_n": "/vsl/load_n",
       "encoder": "/vsl/encoder"}
TIP = {"alpha_x": "/vsl/alpha_x", "alpha_y": "/vsl/alpha_y", "pose": "/vsl/tip/pose"}
LICAS = {"leader": "/licas/leader/joint_states", "reference": "/licas/reference/joint_states",
         "follower": "/licas/joint_states"}
MOCAP = {"uav": "uav", "tip": "tip"}
MOCAP_PREFIXES = ("/vrpn_client_node/", "/mocap_node/")


@dataclass(frozen=True)
class Source:
    """A value in a bag: a topic and the field path in its message."""

    topic: str
    path: tuple[str, ...] = ("data",)

    @classmethod
    def parse(cls, spec: str) -> Source:
        topic, _, fld = spec.partition(":")
        return cls(topic, tuple(fld.split(".")) if fld else ("data",))


@dataclass
class TopicMap:
    mavros: dict[str, str] = field(default_factory=lambda: dict(MAVROS))
    mocap: dict[str, str] = field(default_factory=lambda: dict(MOCAP))
    vsl: dict[str, Source] = field(default_factory=lambda: {k: Source(v) for k, v in VSL.items()})
    tip: dict[str, Source] = field(default_factory=lambda: {k: Source(v) for k, v in TIP.items()})
    licas: dict[str, str] = field(default_factory=lambda: dict(LICAS))

    def mocap_topics(self, body: str) -> list[str]:
        name = self.mocap[body]
        return [f"{p}{name}/pose" for p in MOCAP_PREFIXES]


_TABLES = {"mavros": MAVROS, "mocap": MOCAP, "vsl": VSL, "tip": TIP, "licas": LICAS}


def load(path: str | None) -> TopicMap:
    """The defaults, overridden by the file at `path` (None: the defaults only)."""
    tm = TopicMap()
    if path is None:
        return tm
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise LogError(f"{path}: cannot read the topic map: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise LogError(f"{path}: not TOML: {exc}") from None
    for table, values in data.items():
        if table not in _TABLES:
            raise LogError(f"{path}: unknown table [{table}]{_hint(table, _TABLES)}")
        if not isinstance(values, dict):
            raise LogError(f"{path}: [{table}] must be a table")
        for key, value in values.items():
            if key not in _TABLES[table]:
                raise LogError(f"{path}: unknown key {table}.{key}{_hint(key, _TABLES[table])}")
            if not isinstance(value, str) or not value:
                raise LogError(f"{path}: {table}.{key} must be a topic name (a string)")
            if table in ("vsl", "tip"):
                getattr(tm, table)[key] = Source.parse(value)
            else:
                getattr(tm, table)[key] = value
    return tm


def _hint(name: str, choices: dict[str, Any]) -> str:
    close = difflib.get_close_matches(name, list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else f" (one of {', '.join(choices)})"
