"""Write docs/configuration.md from the settings dataclasses (run after changing one)."""

from __future__ import annotations

import dataclasses
import importlib
import sys
from pathlib import Path

SECTIONS = [
    ("mavlink", "groundstation.vehicle.service", "MavlinkSettings"),
    ("teleop", "groundstation.teleop.service", "TeleopSettings"),
    ("stiffness", "groundstation.vsl.service", "StiffnessSettings"),
    ("mqtt", "groundstation.mqtt.service", "MqttSettings"),
    ("mocap", "groundstation.mocap.service", "MocapSettings"),
    ("record", "groundstation.recording.recorder", "RecordSettings"),
    ("replay", "groundstation.replay.service", "ReplaySettings"),
    ("scheduler", "groundstation.scheduler.service", "SchedulerSettings"),
    ("web", "groundstation.dashboard.service", "WebSettings"),
    ("view3d", "groundstation.view3d.service", "View3dSettings"),
    ("sim", "sim.world", "SimSettings"),
    ("loop_lag", "groundstation.core.looplag", "LoopLagSettings"),
]


def default_of(f: dataclasses.Field) -> str:  # type: ignore[type-arg]
    if f.default is not dataclasses.MISSING:
        return repr(f.default)
    if f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
        return repr(f.default_factory())  # type: ignore[misc]
    return "(required)"


def main() -> int:
    from groundstation.commands.common import ENDPOINT_HELP
    from groundstation.core.config import Config

    out = ["# Configuration", "",
           "Precedence: defaults < the TOML file (`--config FILE`) < `GROUNDSTATION_<KEY>` environment "
           "variables (endpoints only) < command-line flags. Errors name the key and the fix.", "",
           "## Endpoints (top-level keys)", "", "| key | default | meaning |", "| --- | --- | --- |"]
    for f in dataclasses.fields(Config):
        if f.name in ("sections", "token"):
            continue
        out.append(f"| `{f.name}` | `{default_of(f)}` | {ENDPOINT_HELP.get(f.name, '')} |")
    out += ["", "Example:", "", "```toml", 'vehicle = "uav1"', 'mavlink_out = ["udpout:127.0.0.1:14551"]',
            'mqtt = "mqtt://192.168.1.10:1883"', "", "[teleop]", "hold_timeout_s = 0.1", "",
            "[mavlink]", 'url = "udpin:0.0.0.0:14550"', "", "[mavlink.stream_rates]", "ATTITUDE = 50.0",
            "```", "",
            "TOML cannot hold both `mavlink = \"...\"` and a `[mavlink]` table: where a table has an "
            "endpoint's name (`[mavlink]`, `[mqtt]`, `[record]`), the endpoint goes inside it as `url` "
            "(`path` for `[record]`). Otherwise endpoints are top-level keys.", ""]
    for name, module, cls_name in SECTIONS:
        cls = getattr(importlib.import_module(module), cls_name)
        doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        out += [f"## `[{name}]`", "", doc, "", "| key | default |", "| --- | --- |"]
        for f in dataclasses.fields(cls):
            out.append(f"| `{f.name}` | `{default_of(f)}` |")
        out.append("")
    Path(sys.argv[1] if len(sys.argv) > 1 else "docs/configuration.md").write_text("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
