"""The one thing pyproject.toml cannot say: the dashboard assets (`web/` in the repository)
install as `groundstation.web`, so the wheel adds no generic top-level `web` package."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["groundstation*", "devices*", "sim*"]), "groundstation.web"],
    package_dir={"groundstation.web": "web"},
)
