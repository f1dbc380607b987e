"""A plain `pip install .` (not only editable) carries the whole code and the dashboard under the
one top-level name `groundstation`: `web/` installs as `groundstation.web`, `devices/` and `sim/`
as `groundstation.devices` and `groundstation.sim` (no generic `web`, `devices` or `sim`)."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from tests import ROOT

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The wheel `pip wheel .` builds, once for the module (a build takes tens of seconds)."""
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(out), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return next(out.glob("groundstation-*.whl"))


def test_the_wheel_ships_the_packages_the_web_assets_and_the_command(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("groundstation/cli.py", "groundstation/devices/mavlink/link.py", "groundstation/core/station.py", "groundstation/sim/dynamics.py", "groundstation/sim/sitl_copter.parm",
              "groundstation/web/index.html", "groundstation/web/app.js", "groundstation/web/style.css",
              "groundstation/web/vendor/uPlot.iife.min.js", "groundstation/web/vendor/swagger-ui-bundle.js",
              "groundstation/web/vendor/swagger-ui.css"):
        assert f in names, f
    assert not any(n.startswith(("web/", "devices/", "sim/")) for n in names)
    top = next(n for n in names if n.endswith("top_level.txt"))
    assert set(zipfile.ZipFile(wheel).read(top).decode().split()) == {"groundstation"}
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("/METADATA"))).decode()
    assert "License-Expression: MIT" in meta
    assert "Requires-Dist: websockets>=14" in meta and "Requires-Dist: pydantic>=2" in meta
    assert 'Requires-Dist: scipy>=1.10; extra == "report"' in meta
    assert 'Requires-Dist: motioncapture>=1.1; extra == "mocap"' in meta
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "groundstation = groundstation.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_serves_the_dashboard_and_docs_from_groundstation_web(wheel, tmp_path):
    """The wheel's files alone (no source tree on the path) find the assets under groundstation.web."""
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import subprocess\n"
            f"assert __import__('groundstation.sim.world').sim.world.__file__.startswith({str(site)!r})\n"
            "from groundstation.api.webassets import web_dir\n"
            "from groundstation.devices.process import spawn_module\n"
            "assert (web_dir() / 'vendor' / 'swagger-ui-bundle.js').is_file()\n"
            "p = spawn_module('groundstation.devices.mqtt_broker', ['--help'], stdout=subprocess.PIPE)\n"
            "out, _ = p.communicate(timeout=60)\n"
            "assert p.returncode == 0 and b'groundstation.devices.mqtt_broker' in out, out\n"
            "print(web_dir())\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("groundstation/web")
