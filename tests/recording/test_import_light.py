"""The recorder draws its Foxglove scene with `devices/`'s kinematics, so it imports no viser;
the dashboard's routes read the joint limits from `teleop/settings.py`, not the service."""

from __future__ import annotations

import subprocess
import sys


def _loaded_after(module: str, *names: str) -> list[str]:
    code = (f"import sys, {module}\n"
            f"print(' '.join(n for n in {list(names)!r} if n in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return out.stdout.split()


def test_the_recorder_imports_no_viser() -> None:
    assert _loaded_after("groundstation.recording.recorder", "viser", "groundstation.view3d.service") == []
    # the control: the 3D view does import it (so the check above can fail)
    assert _loaded_after("groundstation.view3d.service", "viser") == ["viser"]


def test_the_dashboard_routes_do_not_import_the_teleop_service() -> None:
    got = _loaded_after("groundstation.dashboard.routes", "groundstation.teleop.service", "groundstation.teleop.settings")
    assert got == ["groundstation.teleop.settings"]  # the limits' table, and only it
