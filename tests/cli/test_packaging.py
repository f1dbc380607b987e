"""A plain `pip install .` (not only editable) carries the three packages and the dashboard."""

import subprocess
import sys
import zipfile

from tests import ROOT


def test_the_wheel_ships_the_packages_the_web_assets_and_the_command(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("groundstation-*.whl"))
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ("groundstation/cli.py", "devices/mavlink/link.py", "groundstation/core/station.py", "sim/dynamics.py", "web/index.html",
              "web/app.js", "web/style.css", "web/vendor/uPlot.iife.min.js"):
        assert f in names, f
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "groundstation = groundstation.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()
