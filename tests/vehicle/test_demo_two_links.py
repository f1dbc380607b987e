"""`groundstation demo --mavlink A --mavlink B` (its --help: "repeatable: more links to the same
autopilot"): the simulated aircraft sends on both links, so both are live with their own rate
and no `mavlink.link_lost` is up. Before the fix the demo gave the simulator only the first link,
and the second one, listening to nobody, was lost from the start."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.ports import free_udp_port
from tests.support.procs import DemoProcess, Ports
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture
def demo(tmp_path: Path) -> Iterator[tuple[DemoProcess, int]]:
    second = free_udp_port()
    d = DemoProcess(Ports(), tmp_path, extra=["--mavlink", f"udpin://127.0.0.1:{second}", "--leader-sim", "off",
                                              "--teleop", "off"]).start()
    try:
        yield d, second
    finally:
        d.stop()


def test_a_repeated_mavlink_in_the_demo_is_two_live_links(demo: tuple[DemoProcess, int]) -> None:
    d, second = demo

    def both_live() -> list[dict[str, Any]] | None:
        links = d.state()["mavlink"].get("links") or []
        return links if len(links) == 2 and all(x["live"] and (x["rate_hz"] or 0) > 5 for x in links) else None

    links = wait_for(both_live, 60, "both MAVLink links live")
    assert links[1]["url"].endswith(f":{second}"), links
    alarms = d.state()["alarms"]
    assert not [a for a in alarms if a["id"] in ("mavlink.link_lost", "mavlink.lost", "mavlink.serial")], alarms
