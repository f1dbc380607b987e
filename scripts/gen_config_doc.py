"""Write docs/configuration.md from the settings dataclasses (run after changing one).

Each key's meaning is taken from the code: the `Args:`/`Attributes:` entry of its dataclass's
docstring, else the comment at the end of the field's line; the endpoints' from the CLI's flag
help; `[mocap_bridge]`'s from `groundstation mocap-bridge`'s flags. `tests/cli/test_config_doc.py`
checks the file is up to date.

    python3 scripts/gen_config_doc.py [OUT.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SECTIONS = [
    ("mavlink", "groundstation.vehicle.service", "MavlinkSettings"),
    ("teleop", "groundstation.teleop.service", "TeleopSettings"),
    ("stiffness", "groundstation.vsl.service", "StiffnessSettings"),
    ("mqtt", "groundstation.mqtt.service", "MqttSettings"),
    ("mocap", "groundstation.mocap.service", "MocapSettings"),
    ("record", "groundstation.recording.recorder", "RecordSettings"),
    ("foxglove", "groundstation.recording.foxglove_live", "FoxgloveSettings"),
    ("replay", "groundstation.replay.service", "ReplaySettings"),
    ("scheduler", "groundstation.scheduler.service", "SchedulerSettings"),
    ("web", "groundstation.dashboard.service", "WebSettings"),
    ("view3d", "groundstation.view3d.service", "View3dSettings"),
    ("battery", "groundstation.vehicle.battery", "BatterySettings"),
    ("links", "groundstation.core.links", "LinkSettings"),
    ("sim", "groundstation.sim.world", "SimSettings"),
    ("vsl_node", "groundstation.devices.vsl.node", "VslNodeSettings"),
    ("loop_lag", "groundstation.core.looplag", "LoopLagSettings"),
]

# The endpoint each table can also hold (TOML cannot have both `mavlink = "..."` and `[mavlink]`).
TABLE_ENDPOINT = {"mavlink": "url", "mqtt": "url", "record": "path"}


def default_of(f: dataclasses.Field) -> str:  # type: ignore[type-arg]
    if f.default is not dataclasses.MISSING:
        return repr(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return repr(f.default_factory())
    return "(required)"


def docstring_args(cls: type) -> dict[str, str]:
    """`name: text` entries of the `Args:`/`Attributes:` block, continuation lines joined."""
    doc = inspect.getdoc(cls) or ""
    out: dict[str, str] = {}
    in_block = False
    current: list[str] = []
    indent = 0
    for line in doc.splitlines():
        if re.match(r"^(Args|Attributes|Fields|Keys):\s*$", line):
            in_block, current = True, []
            continue
        if not in_block:
            continue
        if line and not line.startswith(" "):  # the next section
            in_block = False
            continue
        m = re.match(r"^( +)([A-Za-z_][A-Za-z0-9_]*(?: *[,/] *[A-Za-z_][A-Za-z0-9_]*)*)(?: \([^)]*\))?: (.*)$", line)
        if m and (not current or len(m.group(1)) <= indent):
            indent = len(m.group(1))
            current = [n.strip() for n in re.split(r"[,/]", m.group(2))]
            for n in current:
                out[n] = m.group(3).strip()
        elif current and line.strip():
            for n in current:
                out[n] = f"{out[n]} {line.strip()}"
    return out


def line_comments(cls: type) -> dict[str, str]:
    """`name: type = default  # comment` -> {name: comment}."""
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out = {}
    for line in src.splitlines():
        m = re.match(r"^\s+([a-z_][a-z0-9_]*)\s*:[^#]*#\s*(.+)$", line)
        if m:
            out[m.group(1)] = m.group(2).strip()
    return out


def meanings(cls: type) -> dict[str, str]:
    return {**line_comments(cls), **docstring_args(cls)}


def cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def mocap_bridge_rows() -> list[str]:
    from groundstation.commands import mocap_bridge

    p = argparse.ArgumentParser()
    mocap_bridge.add_arguments(p)
    helps = {a.dest: a.help or "" for a in p._actions}
    helps["bodies"] = helps.get("body", "") + "; in the file a table: `bodies = {uav = \"NAME\", tip = \"NAME\"}`"
    helps["options"] = helps.get("option", "") + "; in the file a table: `options = {interface_ip = \"...\"}`"
    rows = []
    for key, default in mocap_bridge.DEFAULTS.items():
        rows.append(f"| `{key}` | `{default!r}` | {cell(helps.get(key, ''))} |")
    return rows


def render() -> str:
    from groundstation.commands import run
    from groundstation.commands.common import ENDPOINT_HELP
    from groundstation.core.config import Config

    config_help = meanings(Config)
    run_parser = argparse.ArgumentParser()
    run.add_arguments(run_parser)
    config_help.update({a.dest: a.help for a in run_parser._actions if a.help and a.dest in ("mocap_to_autopilot",)})
    out = ["# Configuration", "",
           "Generated by `scripts/gen_config_doc.py` from the settings dataclasses (their docstrings "
           "and field comments); do not edit by hand.", "",
           "Precedence for `groundstation run` and `demo`: defaults < the TOML file (`--config FILE`) < "
           "`GROUNDSTATION_<KEY>` environment variables (endpoints only, e.g. `GROUNDSTATION_HTTP`) < "
           "command-line flags. `sim`, `vsl-node` and `mocap-bridge` read their flags and their own "
           "table of `--config FILE` (`[sim]`, `[vsl_node]`, `[mocap_bridge]`); `vsl-node` also takes "
           "`vehicle` and `mqtt` from the file and the environment. Errors name the key and the fix.", "",
           "## Endpoints (top-level keys)", "", "| key | default | meaning |", "| --- | --- | --- |"]
    for f in dataclasses.fields(Config):
        if f.name in ("sections", "token"):
            continue
        text = ENDPOINT_HELP.get(f.name) or config_help.get(f.name, "")
        out.append(f"| `{f.name}` | `{default_of(f)}` | {cell(text)} |")
    out += ["", "Example:", "", "```toml", 'vehicle = "uav1"', 'mavlink_out = ["udpout:127.0.0.1:14551"]',
            'mqtt = "mqtt://192.168.1.10:1883"', "", "[teleop]", "hold_timeout_s = 0.1", "",
            "[mavlink]", 'url = "udpin:0.0.0.0:14550"', "", "[mavlink.stream_rates]", "ATTITUDE = 50.0",
            "```", "",
            "TOML cannot hold both `mavlink = \"...\"` and a `[mavlink]` table: where a table has an "
            "endpoint's name (`[mavlink]`, `[mqtt]`, `[record]`), the endpoint goes inside it as `url` "
            "(`path` for `[record]`). Otherwise endpoints are top-level keys.", ""]
    for name, module, cls_name in SECTIONS:
        cls = getattr(importlib.import_module(module), cls_name)
        doc = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
        text = meanings(cls)
        out += [f"## `[{name}]`", "", f"{doc} (`{module}.{cls_name}`)", "",
                "| key | default | meaning |", "| --- | --- | --- |"]
        if name in TABLE_ENDPOINT:
            out.append(f"| `{TABLE_ENDPOINT[name]}` | the `{name}` endpoint | {cell(ENDPOINT_HELP.get(name, ''))} |")
        if name == "vsl_node":
            out.append("| `serial` | (required) | the Arduino's serial URL, `/dev/ttyACM0` or `socket://HOST:PORT` "
                       "(`--serial` wins) |")
        for f in dataclasses.fields(cls):
            out.append(f"| `{f.name}` | `{cell(default_of(f))}` | {cell(text.get(f.name, ''))} |")
        out.append("")
    out += ["## `[mocap_bridge]`", "",
            "`groundstation mocap-bridge` (on the motion-capture PC): defaults < this table of "
            "`--config FILE` < flags (`groundstation.commands.mocap_bridge`).", "",
            "| key | default | meaning |", "| --- | --- | --- |", *mocap_bridge_rows(), ""]
    return "\n".join(out)


def main() -> int:
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "configuration.md"
    target.write_text(render())
    return 0


if __name__ == "__main__":
    sys.exit(main())
