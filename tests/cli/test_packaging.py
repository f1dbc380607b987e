"""A plain `pip install .` (not only editable) carries the three packages and the dashboard,
and no generic top-level `web` package (the assets install as `groundstation.web`)."""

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
    for f in ("groundstation/cli.py", "devices/mavlink/link.py", "groundstation/core/station.py", "sim/dynamics.py",
              "groundstation/web/index.html", "groundstation/web/app.js", "groundstation/web/style.css",
              "groundstation/web/vendor/uPlot.iife.min.js", "groundstation/web/vendor/swagger-ui-bundle.js",
              "groundstation/web/vendor/swagger-ui.css"):
        assert f in names, f
    assert not any(n.startswith("web/") for n in names)
    top = next(n for n in names if n.endswith("top_level.txt"))
    assert set(zipfile.ZipFile(wheel).read(top).decode().split()) == {"groundstation", "devices", "sim"}
    meta = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("/METADATA"))).decode()
    assert "License-Expression: MIT" in meta
    assert "Requires-Dist: websockets>=14" in meta and "Requires-Dist: pydantic>=2" in meta
    assert 'Requires-Dist: scipy>=1.10; extra == "report"' in meta
    assert 'Requires-Dist: motioncapture>=1.1; extra == "mocap"' in meta
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "groundstation = groundstation.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_serves_the_dashboard_and_docs_from_groundstation_web(tmp_path):
    """The wheel's files alone (no source tree on the path) find the assets under groundstation.web."""
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps",
                        "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    wheel = next(tmp_path.glob("groundstation-*.whl"))
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("from groundstation.api.webassets import web_dir; d = web_dir(); "
            "print(d); assert (d / 'vendor' / 'swagger-ui-bundle.js').is_file()")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("groundstation/web")
