"""The one thing pyproject.toml cannot say: the dashboard assets (`web/` in the repository)
install as `groundstation.web`, so the wheel adds no generic top-level `web` package.

`devices/` and `sim/` stay folders of their own in the repository and are reached through
the symlinks `groundstation/devices` and `groundstation/sim`: they import, and install, as
`groundstation.devices` and `groundstation.sim`. The wheel's only top-level name is
`groundstation` (docs/architecture.md, "Import names").
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["groundstation*"]), "groundstation.web"],
    package_dir={"groundstation.web": "web"},
)
