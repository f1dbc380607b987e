"""Configuration: defaults < TOML file (`--config`) < environment (`GROUNDSTATION_*`) < flags.

Endpoints are top-level keys named like their flags (`mavlink`, `mavlink_out`, `leader`, ...);
where a subsystem table has the endpoint's name (`[mavlink]`, `[mqtt]`, `[record]`), the endpoint
goes inside it as `url` (or `path` for `[record]`), since TOML cannot hold both.
Each subsystem keeps its own tunables in a TOML table (`[teleop]`, `[vsl]`, `[mavlink]`, ...)
described by a dataclass in its own module and read with `Config.section(name, cls)`, so a
service's settings live next to the service. Tables and endpoints are validated by pydantic
(`devices.tables`: a TypeAdapter over the dataclass, constraints on its fields); every error
names the field and the fix.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, TypeVar

from pydantic import AfterValidator

from groundstation.devices import tables, urls

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the field and how to fix it."""


def _checked(parse: Any) -> Any:
    """An AfterValidator: `value` if `parse(value)` accepts it (its ValueError otherwise)."""

    def check(value: Any) -> Any:
        parse(value)
        return value

    return AfterValidator(check)


def _check_mqtt(v: str) -> str:
    """`--mqtt`: URLs that parse; port 0 only for the embedded broker (it picks a free port and
    `run` prints it): a broker to connect to needs its real port."""
    for u in urls.parse_mqtt_urls(v):
        if u.port == 0 and not u.embedded:
            raise ValueError(f"{v!r}: port 0 is not a broker's port; give the port it listens on "
                             "(only embedded://HOST:0 picks a free one, e.g. --mqtt embedded://127.0.0.1:0)")
    return v


def _check_vehicle(v: str) -> str:
    if not v or not all(c.isalnum() or c in "-_" for c in v):
        raise ValueError(
            f"{v!r} is not a valid id; use letters, digits, '-' or '_' "
            "(it becomes part of MQTT topics), e.g. --vehicle uav1")
    return v


HostPort = Annotated[str, _checked(urls.split_hostport)]
MavlinkUrl = Annotated[str, _checked(urls.parse_mavlink_url)]


@dataclass
class Config:
    """The ground station's endpoints (docs/interfaces.md) and the subsystem tables.

    Built by `load` (validated: every endpoint parses); constructed directly (tests, scripts),
    each service checks the endpoint it uses when it is installed.
    """

    vehicle: Annotated[str, AfterValidator(_check_vehicle)] = "uav1"
    mavlink: MavlinkUrl = "udpin:0.0.0.0:14550"
    # further links to the same autopilot (every --mavlink after the first; vehicle/redundant.py)
    mavlink_extra: list[MavlinkUrl] = field(default_factory=list)
    mavlink_out: list[MavlinkUrl] = field(default_factory=list)
    leader: HostPort = "127.0.0.1:25000"  # off loopback needs [teleop] leader_allow
    licas: HostPort = "127.0.0.1:23000"
    licas_feedback: HostPort = "0.0.0.0:24003"
    licas_keepalive: HostPort = "127.0.0.1:22000"
    mqtt: Annotated[str, AfterValidator(_check_mqtt)] = "embedded"  # one broker, or a cluster's nodes
    http: HostPort = "127.0.0.1:8000"
    viser: HostPort = "127.0.0.1:8080"
    token_file: str | None = None
    record: str | None = None
    mocap_to_autopilot: bool = False
    sections: dict[str, dict[str, Any]] = field(default_factory=dict)
    token: str | None = field(default=None, repr=False)

    # -------------------------------------------------------------- access

    def section(self, name: str, cls: type[T]) -> T:
        """Build the dataclass `cls` from the `[name]` table, validated (names, types, limits)."""
        return build_dataclass(cls, self.sections.get(name, {}), where=f"[{name}]")

    @property
    def http_is_loopback(self) -> bool:
        host, _ = split_hostport(self.http, "http")
        return urls.is_loopback(host)


# ------------------------------------------------------------------ value checks


def split_hostport(value: str, name: str) -> tuple[str, int]:
    """`HOST:PORT` -> (host, port) (`devices.urls`' grammar), or a ConfigError naming `name`."""
    try:
        return urls.split_hostport(value, name)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_mavlink_url(url: str, name: str) -> None:
    """A pymavlink connection string (`devices.urls.parse_mavlink_url`), or a ConfigError."""
    try:
        urls.parse_mavlink_url(url, name)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_mqtt_url(url: str, name: str) -> None:
    """An MQTT URL, or several comma-separated (`devices.urls.parse_mqtt_urls`), or a ConfigError."""
    try:
        urls.parse_mqtt_urls(url, name)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


# ------------------------------------------------------------------ building


def build_dataclass(cls: type[T], data: dict[str, Any], where: str) -> T:
    """Instantiate `cls` from a dict, validated by pydantic, with errors that name `where.field`."""
    try:
        return tables.build(cls, data, where)
    except tables.TableError as exc:
        raise ConfigError(str(exc)) from None


ENDPOINT_KEYS = [f.name for f in dataclasses.fields(Config) if f.name not in ("sections", "token")]

# Every table `--config FILE` may hold, and where its keys are declared: "module:Name" of a
# settings dataclass (or a dict of defaults), or the key names themselves. Looked up by name
# when the table is there, so core imports no feature. A table or key not declared is a
# misspelling (`[telop]`): a startup error that says what was meant. docs/configuration.md is
# generated from the same classes (scripts/gen_config_doc.py).
TABLES: dict[str, str | tuple[str, ...]] = {
    "mavlink": "groundstation.vehicle.service:MavlinkSettings",
    "teleop": "groundstation.teleop.service:TeleopSettings",
    "stiffness": "groundstation.vsl.service:StiffnessSettings",
    "mqtt": "groundstation.mqtt.service:MqttSettings",
    "mocap": "groundstation.mocap.service:MocapSettings",
    "record": "groundstation.recording.recorder:RecordSettings",
    "foxglove": "groundstation.recording.foxglove_live:FoxgloveSettings",
    "replay": "groundstation.replay.service:ReplaySettings",
    "scheduler": "groundstation.scheduler.service:SchedulerSettings",
    "web": "groundstation.dashboard.service:WebSettings",
    "view3d": "groundstation.view3d.service:View3dSettings",
    "battery": "groundstation.vehicle.battery:BatterySettings",
    "links": "groundstation.core.links:LinkSettings",
    "sim": "groundstation.sim.world:SimSettings",
    "vsl_node": "groundstation.devices.vsl.node:VslNodeSettings",
    "loop_lag": "groundstation.core.looplag:LoopLagSettings",
    "mocap_bridge": "groundstation.commands.mocap_bridge:DEFAULTS",
    "fleet": ("brokers",),
}
# the endpoint a table of that name carries (TOML cannot hold `mavlink = "..."` and `[mavlink]`)
TABLE_ENDPOINT = {"mavlink": "url", "mqtt": "url", "record": "path"}


def table_keys(name: str) -> set[str]:
    """The keys the `[name]` table takes (from its declaration in `TABLES`)."""
    decl = TABLES[name]
    if isinstance(decl, tuple):
        keys = set(decl)
    else:
        module, _, attr = decl.partition(":")
        obj = getattr(importlib.import_module(module), attr)
        keys = {f.name for f in dataclasses.fields(obj)} if dataclasses.is_dataclass(obj) else set(obj)
    if name in TABLE_ENDPOINT:
        keys.add(TABLE_ENDPOINT[name])
    return keys


def check_tables(sections: dict[str, Any], where: str = "--config") -> None:
    """Refuse a table or a key nobody reads, naming the closest known one (difflib)."""
    for name, table in sections.items():
        if name not in TABLES:
            raise ConfigError(f"{where}: unknown table [{name}]"
                              + (tables.did_you_mean([name], TABLES, "[{}]")
                                 or f"; known tables: {', '.join(f'[{t}]' for t in TABLES)}"))
        if not isinstance(table, dict):
            continue
        known = table_keys(name)
        unknown = sorted(k for k in table if k not in known)
        if unknown:
            raise ConfigError(f"[{name}]: unknown key(s) {', '.join(unknown)}"
                              + (tables.did_you_mean(unknown, known)
                                 or f"; known keys: {', '.join(sorted(known))}"))


def load(
    path: str | os.PathLike[str] | None = None,
    overrides: dict[str, Any] | None = None,
    env: dict[str, str] | None = None,
) -> Config:
    """Load a Config: defaults, then the TOML file, then GROUNDSTATION_* env, then overrides.

    Args:
        path: a TOML file; top-level keys are endpoint names, tables are subsystem sections.
        overrides: values from flags (None values are ignored, so unset flags do not win).
        env: the environment to read (os.environ by default).
    """
    env = dict(os.environ if env is None else env)
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"--config: no such file {str(p)!r}")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--config {p}: not valid TOML: {exc}") from None
    endpoints = {k: v for k, v in data.items() if not isinstance(v, dict)}
    sections = {k: dict(v) for k, v in data.items() if isinstance(v, dict)}
    check_tables(sections, f"--config {path}")
    # TOML cannot hold both `mavlink = "..."` and a `[mavlink]` table: a table named like an
    # endpoint carries the endpoint itself as `url` (mavlink, mqtt) or `path` (record)
    for key in ("mavlink", "mqtt", "record"):
        table = sections.get(key)
        if table is None:
            continue
        for alias in ("url", "path"):
            if alias in table:
                endpoints[key] = table.pop(alias)
    for key in ENDPOINT_KEYS:
        ev = env.get(f"GROUNDSTATION_{key.upper()}")
        if ev is not None:
            endpoints[key] = ev.split(",") if key in ("mavlink_out", "mavlink_extra") and ev else ev
    for key, value in (overrides or {}).items():
        if value is None or (key in ("mavlink_out", "mavlink", "mavlink_extra") and value == []):
            continue
        if key == "sections":
            for name, table in value.items():
                sections.setdefault(name, {}).update(table)
            continue
        endpoints[key] = value
    endpoints["sections"] = sections
    # several links to one autopilot: a list for `mavlink` (a repeated --mavlink, or
    # `mavlink = [...]` in the file) is the first link, then `mavlink_extra`
    links = endpoints.get("mavlink")
    if isinstance(links, list) and links:
        endpoints["mavlink"], endpoints["mavlink_extra"] = links[0], list(links[1:])
    cfg = build_dataclass(Config, endpoints, where="")
    cfg.token = _read_token(cfg, env)
    return cfg


TOKEN_MIN_CHARS = 16  # of --token-file and GROUNDSTATION_TOKEN alike


def _read_token(cfg: Config, env: dict[str, str]) -> str | None:
    if cfg.token_file:
        p = Path(cfg.token_file)
        try:
            file_token = p.read_text(encoding="utf-8").strip()
        except OSError as exc:
            raise ConfigError(f"token_file: cannot read {str(p)!r}: {exc.strerror}") from None
        if len(file_token) < TOKEN_MIN_CHARS:
            raise ConfigError(f"token_file: the token in {str(p)!r} is shorter than {TOKEN_MIN_CHARS} characters")
        return file_token
    token = (env.get("GROUNDSTATION_TOKEN") or "").strip()
    if token and len(token) < TOKEN_MIN_CHARS:
        raise ConfigError(f"GROUNDSTATION_TOKEN is shorter than {TOKEN_MIN_CHARS} characters; use a "
                          "long random one, e.g. `python3 -c 'import secrets; print(secrets.token_urlsafe(24))'`")
    return token or None
