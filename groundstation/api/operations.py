"""Long actions as operations: `202 Accepted` now, the result later (docs/interfaces.md).

A route that would hold its request open for the length of a flight (a take-off's climb, a
goto until there, a landing until touchdown) can instead start an `Operation` and answer at once:

    202  Location: /api/operations/{id}
         {"id", "kind", "state": "running", "created", "finished": null, "result": null, "problem": null}

`GET /api/operations/{id}` gives its state; when it ends, `state` is `"succeeded"` (with
`result`: the body the synchronous call would have answered) or `"failed"` (with `problem`:
the RFC 9457 problem it would have answered, its `status` the HTTP status it would have had),
and every `WS /ws` client gets one `{"type": "operation", "operation": {...}}` message.
`/api/state` `operations` lists the running ones and the last few that ended. Ended operations
are kept for `KEEP` more starts (then 404, as for an id never given out).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import secrets
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import JSONResponse

from groundstation.api.common import STATUS_CODES, require_token
from groundstation.api.problems import problem_body
from groundstation.core.messages import CommandResult

if TYPE_CHECKING:
    from groundstation.core.station import Station

__all__ = ["Operation", "Operations", "operations_of", "accepted_response"]

log = logging.getLogger(__name__)

KEEP = 64  # ended operations kept for GET
STATE_RECENT = 8  # ended operations listed in /api/state


@dataclass
class Operation:
    """One long action: what was asked, its state and, once it ended, its answer."""

    id: str
    kind: str  # "takeoff", "goto", "land"
    request: dict[str, Any]
    state: str = "running"  # "running", "succeeded", "failed"
    created: float = field(default_factory=time.time)
    finished: float | None = None
    result: dict[str, Any] | None = None
    problem: dict[str, Any] | None = None

    @property
    def location(self) -> str:
        return f"/api/operations/{self.id}"

    def as_dict(self) -> dict[str, Any]:
        return {**asdict(self), "location": self.location}


def _answer_of(res: CommandResult) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """(result, problem): what the synchronous route would have answered for `res`."""
    extra: dict[str, Any] = {}
    if res.id:
        extra["id"] = res.id
    extra.update(res.data or {})
    if res.ok:
        return {"ok": True, "status": res.status, "detail": res.detail, **extra}, None
    code = STATUS_CODES.get(res.status, 500)
    more = {k: v for k, v in extra.items() if k not in ("type", "title", "status", "detail", "ok", "outcome")}
    errors = [{"loc": ["body"], "msg": res.detail, "type": "value_error"}] if res.status == "invalid" else None
    return None, problem_body(code, detail=res.detail, errors=errors, ok=False, outcome=res.status, **more)


class Operations:
    """The registry of one ground station's operations; `listeners` hear each one end."""

    def __init__(self) -> None:
        self._ops: OrderedDict[str, Operation] = OrderedDict()
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._done: dict[str, asyncio.Event] = {}
        self.listeners: list[Callable[[dict[str, Any]], None]] = []

    def start(self, kind: str, request: dict[str, Any], work: Awaitable[CommandResult]) -> Operation:
        """Run `work` in the background as a new operation; returns it, running."""
        op = Operation(secrets.token_hex(8), kind, request)
        self._ops[op.id] = op
        self._done[op.id] = asyncio.Event()
        self._tasks[op.id] = asyncio.get_running_loop().create_task(self._run(op, work),
                                                                    name=f"operation {kind} {op.id}")
        ended = [k for k, o in self._ops.items() if o.state != "running"]
        for k in ended[: max(0, len(ended) - KEEP)]:
            self._ops.pop(k, None)
            self._done.pop(k, None)
        return op

    async def _run(self, op: Operation, work: Awaitable[CommandResult]) -> None:
        try:
            res = await work
        except asyncio.CancelledError:
            res = CommandResult(False, "unavailable", f"{op.kind}: the ground station stopped")
            self._end(op, res)
            raise
        except Exception as exc:  # a bug: the operation fails, it never stays "running"
            log.exception("operation %s %s failed", op.kind, op.id)
            op.problem = problem_body(500, detail=f"{op.kind}: internal error ({type(exc).__name__})",
                                      ok=False)
            self._finish(op, "failed")
            return
        self._end(op, res)

    def _end(self, op: Operation, res: CommandResult) -> None:
        op.result, op.problem = _answer_of(res)
        self._finish(op, "succeeded" if res.ok else "failed")

    def _finish(self, op: Operation, state: str) -> None:
        op.state, op.finished = state, time.time()
        self._tasks.pop(op.id, None)
        ev = self._done.get(op.id)
        if ev is not None:
            ev.set()
        d = op.as_dict()
        for fn in list(self.listeners):
            try:
                fn(d)
            except Exception:  # a listener's failure is its own
                log.debug("operation listener failed", exc_info=True)

    def get(self, op_id: str) -> Operation | None:
        return self._ops.get(op_id)

    async def wait(self, op_id: str, timeout_s: float) -> Operation | None:
        """The operation once it ended (or as it is after `timeout_s`); None if unknown."""
        ev = self._done.get(op_id)
        if ev is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ev.wait(), timeout_s)
        return self._ops.get(op_id)

    def state(self) -> dict[str, Any]:
        ended = [o for o in self._ops.values() if o.state != "running"]
        return {"running": [o.as_dict() for o in self._ops.values() if o.state == "running"],
                "recent": [o.as_dict() for o in ended[-STATE_RECENT:]]}

    async def close(self) -> None:
        tasks = list(self._tasks.values())
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t


def accepted_response(op: Operation) -> JSONResponse:
    """The `202 Accepted` answer that starts an operation."""
    return JSONResponse(op.as_dict(), status_code=202, headers={"Location": op.location})


def _router(ops: Operations) -> APIRouter:
    router = APIRouter(prefix="/api/operations", tags=["operations"])

    @router.get("", summary="The running operations and the last ones that ended",
                dependencies=[Depends(require_token)])
    async def list_operations() -> dict[str, Any]:
        return ops.state()

    @router.get("/{op_id}", summary="One long action's state, and its result once it ended",
                dependencies=[Depends(require_token)])
    async def get_operation(op_id: str, request: Request) -> dict[str, Any]:
        op = ops.get(op_id)
        if op is None:
            raise HTTPException(404, f"no operation {op_id[:40]!r} (unknown, or ended long ago)")
        return op.as_dict()

    return router


def operations_of(gs: Station) -> Operations:
    """The ground station's one `Operations` (made, with its routes and state, on first use)."""
    ops = gs.services.get("operations", Operations)
    if ops is None:
        ops = Operations()
        gs.services.register("operations", ops)
        gs.add_router(_router(ops))
        gs.add_state("operations", ops.state)
        gs.on_stop(ops.close)
    return ops
