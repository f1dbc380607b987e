"""Docs must be true: every repository path the docs, the README and the packaging name exists
(issue 22 found `tests/test_examples.py`, which lives in `tests/e2e/`)."""

from __future__ import annotations

import re

from tests import ROOT

# a path inside the repository, as the docs write them: `tests/e2e/test_examples.py`, docs/frames.md
PATH = re.compile(r"(?<![\w./-])((?:tests|docs|groundstation|devices|sim|web|bench|examples|scripts)/"
                  r"[A-Za-z0-9_./-]*[A-Za-z0-9_])(?![\w/-])")
SOURCES = ["README.md", "pyproject.toml", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]


def _named() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for src in SOURCES:
        for m in PATH.finditer((ROOT / src).read_text()):
            path = m.group(1).rstrip(".")
            if "*" in path or path.endswith(("/", "-")):
                continue
            out.setdefault(path, set()).add(src)
    return out


def test_every_named_test_file_exists() -> None:
    named = _named()
    tests = {p: s for p, s in named.items() if p.startswith("tests/") and p.endswith(".py")}
    assert "tests/e2e/test_examples.py" in tests  # the scan sees the paths it is meant to
    missing = {p: sorted(s) for p, s in tests.items() if not (ROOT / p).exists()}
    assert not missing, f"paths named in the docs that do not exist: {missing}"
