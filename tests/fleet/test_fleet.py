"""The fleet view: the mirror of several ground stations on one broker, read-only."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from typing import Any

import httpx
import pytest

from groundstation.app import GroundStation
from groundstation.core.config import Config, ConfigError
from groundstation.devices.mqtt import make_client
from groundstation.fleet.service import broker_urls
from groundstation.fleet.view import Fleet
from tests import ROOT
from tests.brokers import BrokerHandle, free_port

FAST = {"mqtt": {"reconnect_min_s": 0.05, "reconnect_max_s": 0.3, "mirror_hz": 10.0}}
STATE = {"t": 1.0, "sigma_target": 1.0, "sigma": 0.25, "encoder": 1000, "motor_target": 58000,
         "load_n": 12.5, "moving": True, "fault": None, "last_cmd_id": "a"}


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_fleet_keeps_each_vehicle_apart_and_counts_bad_payloads() -> None:
    clock = Clock()
    f = Fleet(clock)
    assert f.on_message("gs/uav1/status", b"online")
    assert f.on_message("gs/uav1/vsl", json.dumps({"t": 1, "sigma": 0.5, "moving": False}).encode())
    assert f.on_message("gs/uav2/vehicle", json.dumps({"mode": "GUIDED", "armed": True,
                                                        "position": [0, 0, 2.5]}).encode())
    clock.t += 1.0
    assert f.on_message("gs/uav2/teleop", b'{"state": "tracking", "reason": ""}')
    # what is not the mirror changes nothing and is counted by reason
    assert not f.on_message("gs/uav1/vsl", b"{not json")
    assert not f.on_message("gs/uav1/vsl", b"[1, 2]")
    assert not f.on_message("gs/uav1/status", b"maybe")
    assert not f.on_message("gs/uav1/alarms", b'{"a": 1}')
    assert not f.on_message("gs/../etc", b"{}")
    snap = f.snapshot()
    v = snap["vehicles"]
    assert set(v) == {"uav1", "uav2"}
    assert v["uav1"]["sigma"] == 0.5 and v["uav1"]["status"] == "online" and v["uav1"]["mode"] is None
    assert v["uav2"]["sigma"] is None and v["uav2"]["mode"] == "GUIDED" and v["uav2"]["armed"] is True
    # no retained status seen (another cluster node kept it): its fresh mirror says online
    assert v["uav2"]["status"] == "online" and v["uav2"]["online"] is True
    assert v["uav1"]["online"] is True
    assert v["uav2"]["teleop"]["state"] == "tracking"
    assert v["uav1"]["age_s"] == 1.0 and v["uav2"]["age_s"] == 0.0
    assert v["uav2"]["history"] == [[-1.0, None, 2.5]]
    assert snap["rejected"] == {"json": 2, "status": 1, "alarms": 1, "topic": 1}
    clock.t += 5.0  # silent past STALE_S: not online any more
    assert f.snapshot()["vehicles"]["uav1"]["online"] is False
    # a non-finite number is never shown as one
    assert f.on_message("gs/uav1/vsl", b'{"sigma": NaN, "sigma_target": Infinity}')
    assert f.snapshot()["vehicles"]["uav1"]["sigma"] is None
    assert f.snapshot()["vehicles"]["uav1"]["sigma_target"] is None


def test_broker_list_is_checked() -> None:
    assert broker_urls("mqtt://a:1883, mqtt://b:1884") == ["mqtt://a:1883", "mqtt://b:1884"]
    for bad in ("", "embedded", "http://x:1", "mqtt://a:1883,nonsense"):
        with pytest.raises(ValueError):
            broker_urls(bad)


async def _start(config: Config, services: list[str], commands: bool = True) -> GroundStation:
    gs = GroundStation(config, services=services, commands=commands)
    await gs.start()
    return gs


async def _wait(pred: Any, timeout_s: float = 20.0) -> Any:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while True:
        value = await pred()
        if value:
            return value
        if loop.time() > end:
            raise AssertionError("condition not met")
        await asyncio.sleep(0.1)


async def test_two_ground_stations_one_broker_one_fleet_view(mqtt_broker: BrokerHandle) -> None:
    stations = [await _start(Config(http=f"127.0.0.1:{free_port()}", mqtt=mqtt_broker.url, vehicle=v,
                                    sections=dict(FAST)), ["groundstation.mqtt"]) for v in ("uav1", "uav2")]
    # a fleet view listening beyond loopback needs no token: it sends nothing
    fleet = await _start(Config(http=f"0.0.0.0:{free_port()}", mqtt=mqtt_broker.url),
                         ["groundstation.fleet"], commands=False)
    try:
        async with make_client(mqtt_broker.url, identifier="t-fleet-vsl") as c:
            await c.publish("vsl/uav2/state", json.dumps(STATE), qos=1)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{fleet.http_port}") as h:
            async def both() -> dict[str, Any] | None:
                snap = (await h.get("/api/fleet")).json()
                v = snap["vehicles"]
                ok = ({"uav1", "uav2"} <= set(v) and v["uav2"]["sigma"] == 0.25
                      and bool(v["uav1"]["links"]))  # the links come at 1 Hz
                return snap if ok else None

            snap = await _wait(both)
            v = snap["vehicles"]
            assert v["uav1"]["status"] == "online" and v["uav2"]["status"] == "online"
            assert v["uav1"]["sigma"] is None  # uav2's VSL never shows on uav1
            assert v["uav2"]["moving"] is True and v["uav2"]["sigma_target"] == 1.0
            assert "mqtt" in v["uav1"]["links"]
            assert snap["broker"] == mqtt_broker.url
            page = await h.get("/fleet")
            assert page.status_code == 200 and "fleet" in page.text
            # read-only: the command routes of a ground station are not there
            assert (await h.post("/api/vsl/stiffness", json={"mode": "rigid"})).status_code in (404, 405)
            # a ground station that stops is shown offline (its status, retained, and its will)
            await stations[0].stop()

            async def offline() -> bool:
                return (await h.get("/api/fleet")).json()["vehicles"]["uav1"]["status"] == "offline"

            await _wait(offline)
    finally:
        for gs in stations[1:] + [fleet]:
            await gs.stop()


def test_fleet_refuses_the_embedded_broker_clearly() -> None:
    with pytest.raises(ConfigError, match="running broker"):
        GroundStation(Config(http="127.0.0.1:0", sections={"fleet": {"brokers": "embedded"}}),
                      services=["groundstation.fleet"], commands=False).installs[0](
            GroundStation(Config(http="127.0.0.1:0"), services=[]))
    r = subprocess.run([sys.executable, "-m", "groundstation", "fleet", "--mqtt", "nonsense"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "--mqtt" in r.stderr


def test_fleet_lag_from_the_mirror_timestamp() -> None:
    wall = [1000.0]
    f = Fleet(Clock(), wall=lambda: wall[0])
    assert f.snapshot()["lag_ms"]["n"] == 0
    for i, lag in enumerate((0.010, 0.020, 0.030)):
        wall[0] = 1000.0 + i
        f.on_message("gs/uav1/vsl", json.dumps({"t": wall[0] - lag, "sigma": 0.0}).encode())
    lag_ms = f.snapshot()["lag_ms"]
    assert lag_ms["n"] == 3 and lag_ms["p50"] == 20.0 and lag_ms["max"] == 30.0
