"""The operations registry on its own (api/operations.py): an operation always ends, with the
answer its synchronous call would have had; the station's stop ends the running ones; a bug in
the work is a 500 problem, never an operation left running; ended ones are kept, bounded."""

from __future__ import annotations

import asyncio
from typing import Any

from groundstation.api.operations import KEEP, Operations
from groundstation.core.messages import CommandResult


async def test_success_and_refusal_carry_the_synchronous_answers() -> None:
    ops = Operations()
    heard: list[dict[str, Any]] = []
    ops.listeners.append(heard.append)

    async def ok() -> CommandResult:
        return CommandResult(True, "accepted", "at 2.00 m", data={"alt_m": 2.0})

    async def no() -> CommandResult:
        return CommandResult(False, "refused", "arming refused", data={"reasons": ["PreArm: x"],
                                                                       "status": "clobbered?"})

    a, b = ops.start("takeoff", {"alt_m": 2.0}, ok()), ops.start("takeoff", {}, no())
    assert a.state == "running" and a.location == f"/api/operations/{a.id}" and a.id != b.id
    a_end, b_end = await ops.wait(a.id, 5), await ops.wait(b.id, 5)
    assert a_end is not None and a_end.state == "succeeded" and a_end.problem is None
    assert a_end.result == {"ok": True, "status": "accepted", "detail": "at 2.00 m", "alt_m": 2.0}
    assert b_end is not None and b_end.state == "failed" and b_end.result is None
    prob = b_end.problem
    assert prob is not None and prob["status"] == 409 and prob["title"] == "Conflict"
    assert prob["outcome"] == "refused" and prob["reasons"] == ["PreArm: x"]  # a member kept its place
    assert [h["id"] for h in heard] == [a.id, b.id] and heard[1]["state"] == "failed"
    assert ops.get("nope") is None and await ops.wait("nope", 0.01) is None


async def test_stop_ends_running_operations_and_a_bug_is_a_500() -> None:
    ops = Operations()
    heard: list[dict[str, Any]] = []
    ops.listeners.append(heard.append)

    async def forever() -> CommandResult:
        await asyncio.Event().wait()
        raise AssertionError("unreachable")

    async def bug() -> CommandResult:
        raise KeyError("oops")

    long, broken = ops.start("land", {}, forever()), ops.start("goto", {}, bug())
    end = await ops.wait(broken.id, 5)
    assert end is not None and end.state == "failed" and end.problem is not None
    assert end.problem["status"] == 500 and "KeyError" in end.problem["detail"]
    assert [o["id"] for o in ops.state()["running"]] == [long.id]
    await ops.close()
    assert long.state == "failed" and long.problem is not None and long.problem["status"] == 503
    assert long.problem["outcome"] == "unavailable" and "stopped" in long.problem["detail"]
    assert {h["id"] for h in heard} == {long.id, broken.id} and not ops.state()["running"]


async def test_ended_operations_are_kept_bounded() -> None:
    ops = Operations()

    async def ok() -> CommandResult:
        return CommandResult(True, "accepted", "")

    first = ops.start("goto", {}, ok())
    await ops.wait(first.id, 5)
    for _ in range(KEEP + 10):
        op = ops.start("goto", {}, ok())
        await ops.wait(op.id, 5)
    assert ops.get(first.id) is None  # forgotten: 404 from the route
    assert len(ops.state()["recent"]) == 8 and ops.get(op.id) is not None
    assert len(ops._ops) <= KEEP + 1
