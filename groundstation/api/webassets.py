"""Where the web assets (`web/` in the repository) are, in a source tree and in a wheel.

The wheel installs `web/` as `groundstation.web` (setup.py), so it adds no generic top-level
`web` package to a user's environment; a source tree (PYTHONPATH or editable) has it as `web`.
"""

from __future__ import annotations

import importlib
from pathlib import Path


def web_dir() -> Path:
    """The folder holding index.html, app.js and vendor/."""
    try:
        assets = importlib.import_module("groundstation.web")  # installed from a wheel
    except ImportError:
        assets = importlib.import_module("web")  # the source tree
    return Path(assets.__file__ or "").resolve().parent
