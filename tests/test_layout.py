"""The layout's rules that imports can break (docs/architecture.md, "Import names" and the layers).

- Everything imports the repository's `devices/` and `sim/` as `groundstation.devices` and
  `groundstation.sim` (the symlinks in groundstation/): a bare `import devices` works in a source
  tree but not from the wheel, and would load a second copy of the module beside the first.
- `devices/` imports nothing of ours but `groundstation.devices`; `sim/` nothing but
  `groundstation.devices` and `groundstation.sim`.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests import ROOT

TREES = ("groundstation", "devices", "sim", "tests", "bench", "examples", "scripts")
OURS = ("groundstation", "devices", "sim", "web")


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
    return out


def _files(tree: str) -> list[Path]:
    base = ROOT / tree
    # groundstation/devices and groundstation/sim are the symlinks: read each file once
    return [p for p in sorted(base.rglob("*.py"))
            if not (tree == "groundstation" and p.relative_to(base).parts[0] in ("devices", "sim"))]


def test_the_symlinks_are_there() -> None:
    for name in ("devices", "sim"):
        link = ROOT / "groundstation" / name
        assert link.is_symlink() and link.resolve() == (ROOT / name).resolve(), link


def test_nothing_imports_devices_or_sim_by_their_bare_names() -> None:
    bad = [f"{p.relative_to(ROOT)}:{line}: {mod}"
           for tree in TREES for p in _files(tree)
           for line, mod in _imports(p) if mod.split(".")[0] in ("devices", "sim", "web")]
    assert not bad, "import these as groundstation.devices / groundstation.sim:\n" + "\n".join(bad)


def test_devices_and_sim_stay_below_the_ground_station() -> None:
    allowed = {"devices": ("groundstation.devices",),
               "sim": ("groundstation.devices", "groundstation.sim")}
    bad = []
    for tree, ok in allowed.items():
        for p in _files(tree):
            for line, mod in _imports(p):
                if mod.split(".")[0] in OURS and not any(mod == a or mod.startswith(a + ".") for a in ok):
                    bad.append(f"{p.relative_to(ROOT)}:{line}: {mod}")
    assert not bad, "\n".join(bad)
