"""docs/dashboard.md's alarm table names every alarm the code raises (issue 28: "each alarm's
source, threshold, grace and debounce").

The ids are read from the code itself: every `alarms.raise_(ID, ...)` and `alarms.event(ID, ...)`
whose ID is a string literal or a module-level string constant (ids made at run time, such as
`autopilot.statustext.<crc32>` or the relay's `teleop.*`, are covered by their pattern rows).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "dashboard.md"


def _constants(tree: ast.Module) -> dict[str, str]:
    out: dict[str, str] = {}
    for node in tree.body:
        if (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
                and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str)):
            out[node.targets[0].id] = node.value.value
    return out


def raised_ids() -> set[str]:
    trees = {p: ast.parse(p.read_text()) for p in (ROOT / "groundstation").rglob("*.py")
             if "__pycache__" not in p.parts}
    consts: dict[str, str] = {}
    for tree in trees.values():
        consts.update(_constants(tree))  # ALARM, ALARM_ID, ... (imported under other names too)
    ids: set[str] = set()
    for tree in trees.values():
        aliases = {a.asname: consts.get(a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                   for a in n.names if a.asname}
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("raise_", "event") and node.args):
                continue
            owner = node.func.value
            if not (isinstance(owner, ast.Attribute) and owner.attr in ("alarms", "_alarms")
                    or isinstance(owner, ast.Name) and owner.id == "alarms"):
                continue
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                ids.add(arg.value)
            elif isinstance(arg, ast.Name) and (aliases.get(arg.id) or consts.get(arg.id)):
                ids.add(aliases.get(arg.id) or consts[arg.id])
    return ids


def documented_ids(text: str | None = None) -> set[str]:
    text = DOC.read_text() if text is None else text
    table = text.split("## Alarms: sources, thresholds, graces", 1)[1].split("\n## ", 1)[0]
    first_cells = [row.split("|")[1] for row in table.splitlines() if row.startswith("| `")]
    return {i for cell in first_cells for i in re.findall(r"`([a-z0-9_.*<>]+)`", cell)}


def undocumented(ids: set[str], doc: set[str]) -> list[str]:
    patterns = [re.compile(re.escape(d).replace(r"\*", ".*").replace("<crc32>", "[0-9a-f]+"))
                for d in doc if "*" in d or "<" in d]
    return sorted(i for i in ids if i not in doc and not any(p.fullmatch(i) for p in patterns))


def test_every_alarm_the_code_raises_has_a_row() -> None:
    ids = raised_ids()
    # the reader finds what it should (a broken reader would pass vacuously)
    assert {"battery.low", "core.loop_lag", "mqtt.vehicle_claimed", "mavlink.foreign_source",
            "teleop.relay_down", "scheduler.switch"} <= ids, sorted(ids)
    missing = undocumented(ids, documented_ids())
    assert missing == [], f"alarms raised in the code with no row in docs/dashboard.md: {missing}"


def test_the_check_sees_a_missing_row() -> None:
    """Negative control: the table with the `mqtt.vehicle_claimed` row taken out fails the check."""
    text = "\n".join(r for r in DOC.read_text().splitlines() if not r.startswith("| `mqtt.vehicle_claimed`"))
    assert undocumented(raised_ids(), documented_ids(text)) == ["mqtt.vehicle_claimed"]
