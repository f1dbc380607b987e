"""Long actions as operations, against a real `groundstation run` + `groundstation sim` that
starts on the ground: `?operation=true` answers 202 at once with `Location`, `GET
/api/operations/{id}` follows it to its result, every `WS /ws` client hears its end, a refusal
ends it `failed` with the problem the synchronous call would have answered, and the synchronous
forms answer as they always did."""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import websockets

from tests.support.procs import GsProcess, Ports, SimProcess, http
from tests.support.waiting import wait_for, wait_until

pytestmark = pytest.mark.slow

CLIMB_S = 90.0  # generous: two cores shared by the whole team


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GsProcess]:
    tmp: Path = tmp_path_factory.mktemp("ops")
    p = Ports()
    gs = GsProcess(p, tmp, vehicle="ops").start()
    sim = SimProcess(p, tmp, f"mqtt://127.0.0.1:{p.mqtt}", vehicle="ops",
                     extra=["--leader", "none", "--start", "ground"]).start()
    try:
        wait_until(lambda: bool(gs.state()["vehicle"]["connected"] and gs.state()["vehicle"]["position"]),
                   90, "the simulated vehicle")
        yield gs
    finally:
        sim.stop()
        gs.stop()


def follow(gs: GsProcess, op: dict[str, Any], timeout_s: float = CLIMB_S) -> dict[str, Any]:
    def ended() -> dict[str, Any] | None:
        code, cur = gs.get(op["location"])
        assert code == 200, (code, cur)
        return cur if cur["state"] != "running" else None

    return wait_for(ended, timeout_s, f"operation {op['kind']} to end")


async def ws_events(base: str, n_ops: int, timeout_s: float, started: asyncio.Event) -> list[dict[str, Any]]:
    """The `{"type": "operation"}` messages one `WS /ws` client hears (up to `n_ops`)."""
    out: list[dict[str, Any]] = []
    async with websockets.connect(base.replace("http", "ws") + "/ws", max_size=2**24) as ws:
        started.set()
        async with asyncio.timeout(timeout_s):
            while len(out) < n_ops:
                msg = json.loads(await ws.recv())
                if msg.get("type") == "operation":
                    out.append(msg["operation"])
    return out


def test_takeoff_goto_land_as_operations(rig: GsProcess) -> None:
    gs = rig

    async def scenario() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        started = asyncio.Event()
        listener = asyncio.create_task(ws_events(gs.base, 3, 3 * CLIMB_S, started))
        await started.wait()
        done: list[dict[str, Any]] = []
        for path, body in (("/api/vehicle/takeoff?operation=true", {"alt_m": 2.0, "timeout_s": 60}),
                           ("/api/vehicle/goto?operation=true&tolerance_m=0.3&timeout_s=60",
                            {"x": 1.0, "y": 0.5, "z": 2.0}),
                           ("/api/vehicle/land?operation=true&timeout_s=90", {})):
            t0 = time.monotonic()
            code, op = await asyncio.to_thread(gs.post, path, body)
            assert code == 202 and op["state"] == "running", (path, code, op)
            assert time.monotonic() - t0 < 10  # answered at once, not after the climb
            assert op["location"] == f"/api/operations/{op['id']}"
            done.append(await asyncio.to_thread(follow, gs, op))
        return done, await listener

    done, heard = asyncio.run(scenario())
    kinds = [d["kind"] for d in done]
    assert kinds == ["takeoff", "goto", "land"]
    for d in done:
        assert d["state"] == "succeeded", d
        assert d["result"]["ok"] is True and d["problem"] is None and d["finished"] >= d["created"]
    assert done[0]["result"]["alt_m"] >= 1.8 and "NAV_TAKEOFF" in done[0]["result"]["steps"]
    assert done[1]["result"]["target"] == [1.0, 0.5, 2.0]
    assert gs.state()["vehicle"]["armed"] is False  # the land operation ended at touchdown
    # the WebSocket client heard each end, with the same id, state and result
    assert [(h["id"], h["state"]) for h in heard] == [(d["id"], d["state"]) for d in done]
    # /api/state lists the ended ones
    recent = [o["id"] for o in gs.state()["operations"]["recent"]]
    assert all(d["id"] in recent for d in done)


def test_a_refusal_ends_the_operation_failed_with_the_problem(rig: GsProcess) -> None:
    gs = rig
    wait_until(lambda: gs.state()["vehicle"]["armed"] is False, 90, "the vehicle landed")
    code, _ = gs.post("/api/vehicle/mode", {"mode": "LOITER"})
    assert code == 200
    # goto needs GUIDED and armed: the same 409 the synchronous call answers, in the operation
    sync_code, sync = gs.post("/api/vehicle/goto", {"x": 0.0, "y": 0.0, "z": 1.0})
    assert sync_code == 409 and sync["outcome"] == "refused", sync
    code, op = gs.post("/api/vehicle/goto?operation=true", {"x": 0.0, "y": 0.0, "z": 1.0})
    assert code == 202
    end = follow(gs, op, 20)
    assert end["state"] == "failed" and end["result"] is None
    prob = end["problem"]
    assert prob["status"] == 409 and prob["outcome"] == "refused" and prob["ok"] is False
    assert prob["detail"] == sync["detail"] and prob["title"] == "Conflict"
    # an invalid body is refused before any operation starts
    code, bad = gs.post("/api/vehicle/takeoff?operation=true", {"alt_m": -3})
    assert code == 422 and bad["outcome"] == "invalid"
    assert all(o["state"] != "running" for o in gs.state()["operations"]["running"])


def test_the_synchronous_forms_still_answer_as_documented(rig: GsProcess) -> None:
    gs = rig
    wait_until(lambda: gs.state()["vehicle"]["armed"] is False, 90, "the vehicle landed")
    code, res = http("POST", gs.base + "/api/vehicle/takeoff", {"alt_m": 1.5, "timeout_s": 60},
                     timeout=CLIMB_S + 40)
    assert code == 200 and res["ok"] is True and res["status"] == "accepted" and res["alt_m"] >= 1.3, res
    code, res = gs.post("/api/vehicle/land", {})
    assert code == 200 and res["status"] == "accepted", res  # on the mode, not the touchdown
    wait_until(lambda: gs.state()["vehicle"]["armed"] is False, CLIMB_S, "touchdown")
