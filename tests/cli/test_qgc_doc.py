"""docs/qgc-mavproxy.md's side-by-side table is true: each `groundstation ...` command of its
right-hand column parses with the real command line, and each `METHOD /api/...` route exists."""

from __future__ import annotations

import re
import shlex

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.cli import build_parser
from groundstation.core.config import Config
from tests import ROOT


def _right_column() -> list[str]:
    text = (ROOT / "docs" / "qgc-mavproxy.md").read_text()
    section = text[text.index("## What you type there, and what you type here"):]
    section = section[:section.index("\n\n", section.index("| --- |"))]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and "---" not in ln][1:]
    assert len(rows) >= 12, rows
    return [ln.rsplit(" | ", 1)[1] for ln in rows]


def test_every_command_here_parses() -> None:
    commands = [c for cell in _right_column() for c in re.findall(r"`(groundstation [^`]+)`", cell)]
    assert len(commands) >= 10 and any("--sysid" in c for c in commands)
    for c in commands:
        argv = shlex.split(c)[1:]
        try:
            build_parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"docs/qgc-mavproxy.md: {c!r} is not a valid command line")
        # and the URLs in it parse as the MAVLink endpoints they name
        for flag, value in zip(argv, argv[1:], strict=False):
            if flag in ("--mavlink", "--master", "--mavlink-out", "--out"):
                from groundstation.devices.urls import parse_mavlink_url
                parse_mavlink_url(value, output=flag in ("--mavlink-out", "--out"))


async def test_every_route_here_exists() -> None:
    routes = [(m, p) for cell in _right_column() for m, p in re.findall(r"`(GET|POST|PUT) (/api/[^` ]+)", cell)]
    assert len(routes) >= 6
    gs = GroundStation(Config(http="127.0.0.1:0", mavlink="udpin:127.0.0.1:0"),
                       services=["groundstation.vehicle", "groundstation.recording"])
    await gs.start()
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{gs.http_port}") as c:
            spec = (await c.get("/openapi.json")).json()
    finally:
        await gs.stop()
    paths = {re.sub(r"\{[^}]+\}", "{}", p): ops for p, ops in spec["paths"].items()}
    for method, path in routes:
        templ = re.sub(r"/api/vehicle/params/[A-Z_0-9]+", "/api/vehicle/params/{}", path)
        assert templ in paths and method.lower() in paths[templ], f"{method} {path} is not a route"
