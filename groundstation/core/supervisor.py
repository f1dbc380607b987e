"""The supervisor owns every long-running task of the core.

Each task is named; a task that raises is logged, reported (its `TaskHealth` on the bus under
`task/<name>` and in `/api/state`), and restarted with exponential backoff; `shutdown` cancels
them all and waits at most `timeout_s`. Nothing in the core calls `asyncio.create_task` for a
long-lived job: it goes through `Supervisor.start`.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from groundstation.core.bus import Bus
from groundstation.core.messages import TaskHealth
from groundstation.devices.backoff import Backoff

log = logging.getLogger(__name__)

CoroFactory = Callable[[], Awaitable[None]]


@dataclass
class _Entry:
    name: str
    factory: CoroFactory
    restart: bool
    backoff_s: float
    max_backoff_s: float
    state: str = "running"
    restarts: int = 0
    last_error: str | None = None
    task: asyncio.Task[None] | None = field(default=None, repr=False)


class Supervisor:
    """Starts, watches, restarts and stops named tasks.

    Args:
        bus: where each task's health is published (`task/<name>`); optional.
    """

    def __init__(self, bus: Bus | None = None) -> None:
        self._bus = bus
        self._entries: dict[str, _Entry] = {}
        self._closing = False

    def start(
        self,
        name: str,
        factory: CoroFactory,
        *,
        restart: bool = True,
        backoff_s: float = 0.5,
        max_backoff_s: float = 10.0,
    ) -> None:
        """Run `factory()` as the task `name`; if it raises, run it again after a backoff.

        Args:
            name: unique, shown on the dashboard.
            factory: a zero-argument callable returning a fresh coroutine each time.
            restart: restart after a failure (a task that returns normally is done).
            backoff_s: first restart delay, doubled on each consecutive failure.
            max_backoff_s: the cap of that delay.
        """
        if name in self._entries and self._entries[name].state in ("running", "restarting"):
            raise ValueError(f"task {name!r} is already running")
        entry = _Entry(name, factory, restart, backoff_s, max_backoff_s)
        self._entries[name] = entry
        entry.task = asyncio.get_running_loop().create_task(self._run(entry), name=name)

    async def _run(self, e: _Entry) -> None:
        # no jitter: a restart of one of our own tasks is no crowd at a shared server (the
        # links that reconnect to one have it), and its delays stay the documented ones
        backoff = Backoff(e.backoff_s, max(e.backoff_s, e.max_backoff_s), jitter=0.0)
        while True:
            e.state = "running"
            self._report(e)
            started = asyncio.get_running_loop().time()
            try:
                await e.factory()
                e.state = "done"
                self._report(e)
                return
            except asyncio.CancelledError:
                e.state = "stopped"
                self._report(e)
                raise
            except Exception as exc:
                e.last_error = f"{type(exc).__name__}: {exc}"
                log.error("task %s failed: %s", e.name, e.last_error, exc_info=exc)
                if not e.restart or self._closing:
                    e.state = "failed"
                    self._report(e)
                    return
                if asyncio.get_running_loop().time() - started > 30.0:
                    backoff.reset()  # it ran fine for a while: start the backoff over
                e.state = "restarting"
                e.restarts += 1
                self._report(e)
                await asyncio.sleep(backoff.next())

    def _report(self, e: _Entry) -> None:
        if self._bus is not None:
            self._bus.publish(f"task/{e.name}", self._health(e))

    @staticmethod
    def _health(e: _Entry) -> TaskHealth:
        return TaskHealth(e.name, e.state, e.restarts, e.last_error)  # type: ignore[arg-type]

    def health(self) -> list[TaskHealth]:
        return [self._health(e) for e in self._entries.values()]

    async def stop(self, name: str) -> None:
        e = self._entries.get(name)
        if e and e.task and not e.task.done():
            e.task.cancel()
            await asyncio.gather(e.task, return_exceptions=True)

    async def shutdown(self, timeout_s: float = 2.0) -> None:
        """Cancel every task and wait for them, at most `timeout_s`."""
        self._closing = True
        tasks = [e.task for e in self._entries.values() if e.task and not e.task.done()]
        for t in tasks:
            t.cancel()
        if tasks:
            done, pending = await asyncio.wait(tasks, timeout=timeout_s)
            for t in pending:
                log.warning("task %s did not stop within %.1f s", t.get_name(), timeout_s)
