"""The in-process bus: publish/subscribe by topic, a latest-value cache, and request/response.

Data flows one way: producers `publish`, consumers `subscribe` (each with its own bounded queue)
or take `latest`. A slow consumer loses its oldest frames, counted in `Subscription.dropped`; it
never stalls a producer, since `publish` never awaits. Commands travel the same road with
`request`: one service `handle`s a request topic and answers with a `CommandResult`.

Everything here runs on one event loop: a thread hands a message over with the loop's
`call_soon_threadsafe(bus.publish, topic, msg)`.
"""

from __future__ import annotations

import asyncio
import fnmatch
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any

from groundstation.core.messages import CommandResult

log = logging.getLogger(__name__)

Handler = Callable[[Any], Awaitable[CommandResult]]
Listener = Callable[[str, Any], None]


class Subscription:
    """A bounded queue of (topic, message) for one consumer. Iterate it with `async for`."""

    def __init__(self, bus: Bus, patterns: tuple[str, ...], maxsize: int) -> None:
        self._bus = bus
        self.patterns = patterns
        self.maxsize = maxsize
        self._items: deque[tuple[str, Any]] = deque(maxlen=maxsize)
        self._event = asyncio.Event()
        self.dropped = 0
        self.delivered = 0
        self.closed = False
        self._exact = {p for p in patterns if not any(c in p for c in "*?[")}
        self._globs = [p for p in patterns if p not in self._exact]
        self._all = "*" in patterns  # the recorder and the web take everything: skip fnmatch

    def matches(self, topic: str) -> bool:
        if self._all or topic in self._exact:
            return True
        return any(fnmatch.fnmatchcase(topic, g) for g in self._globs)

    def _put(self, topic: str, msg: Any) -> None:
        if len(self._items) == self.maxsize:
            self.dropped += 1  # deque(maxlen) discards the oldest
        self._items.append((topic, msg))
        self._event.set()

    def get_nowait(self) -> tuple[str, Any] | None:
        if self._items:
            self.delivered += 1
            return self._items.popleft()
        return None

    def drain(self) -> list[tuple[str, Any]]:
        items = list(self._items)
        self._items.clear()
        self.delivered += len(items)
        return items

    async def get(self) -> tuple[str, Any]:
        while not self._items:
            if self.closed:
                raise StopAsyncIteration
            self._event.clear()
            await self._event.wait()
        self.delivered += 1
        return self._items.popleft()

    def __aiter__(self) -> AsyncIterator[tuple[str, Any]]:
        return self

    async def __anext__(self) -> tuple[str, Any]:
        return await self.get()

    def close(self) -> None:
        self.closed = True
        self._event.set()
        self._bus._unsubscribe(self)

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Bus:
    """Topic-based publish/subscribe with a latest-value cache and request handlers."""

    def __init__(self) -> None:
        self._latest: dict[str, Any] = {}
        self._stamp: dict[str, float] = {}
        self._counts: dict[str, int] = {}
        self._subs: list[Subscription] = []
        self._listeners: list[tuple[tuple[str, ...], Listener]] = []
        self._handlers: dict[str, Handler] = {}

    # ------------------------------------------------------------ publish / subscribe

    def publish(self, topic: str, msg: Any) -> None:
        """Cache and fan out a message. Never blocks, never raises on a consumer's behalf."""
        self._latest[topic] = msg
        self._stamp[topic] = time.monotonic()
        self._counts[topic] = self._counts.get(topic, 0) + 1
        for sub in self._subs:
            if sub.matches(topic):
                sub._put(topic, msg)
        for patterns, fn in self._listeners:
            if _match_any(topic, patterns):
                try:
                    fn(topic, msg)
                except Exception:  # a consumer's bug must not reach the producer
                    log.exception("bus listener %r failed on %s", fn, topic)

    def subscribe(self, *patterns: str, maxsize: int = 256) -> Subscription:
        """A new bounded subscription to topics (exact names or fnmatch globs like `link/*`)."""
        sub = Subscription(self, patterns, maxsize)
        self._subs.append(sub)
        return sub

    def listen(self, patterns: tuple[str, ...] | str, fn: Listener) -> Callable[[], None]:
        """A synchronous callback run inside `publish`, for cheap consumers. Returns an undo."""
        pats = (patterns,) if isinstance(patterns, str) else tuple(patterns)
        entry = (pats, fn)
        self._listeners.append(entry)
        return lambda: self._listeners.remove(entry) if entry in self._listeners else None

    def _unsubscribe(self, sub: Subscription) -> None:
        if sub in self._subs:
            self._subs.remove(sub)

    # ------------------------------------------------------------ cache

    def latest(self, topic: str, default: Any = None) -> Any:
        return self._latest.get(topic, default)

    def age_s(self, topic: str) -> float | None:
        """Seconds since `topic` was last published, or None if never."""
        stamp = self._stamp.get(topic)
        return None if stamp is None else time.monotonic() - stamp

    def count(self, topic: str) -> int:
        return self._counts.get(topic, 0)

    def topics(self) -> list[str]:
        return sorted(self._latest)

    # ------------------------------------------------------------ request / response

    def handle(self, topic: str, handler: Handler) -> None:
        """Register the one service that answers requests on `topic`."""
        if topic in self._handlers:
            raise ValueError(f"request topic {topic!r} already has a handler")
        self._handlers[topic] = handler

    def unhandle(self, topic: str) -> None:
        self._handlers.pop(topic, None)

    async def request(self, topic: str, msg: Any, timeout_s: float = 10.0) -> CommandResult:
        """Send a command to the service handling `topic` and await its result.

        The command is also published on `topic`, so the recorder keeps every command.
        Never raises for the service's failures: they come back as a `CommandResult`.
        """
        handler = self._handlers.get(topic)
        self.publish(topic, msg)
        if handler is None:
            return CommandResult(False, "unavailable", f"no service handles {topic}")
        try:
            # the handler runs in the caller's task (no task of its own, no loop iteration
            # before it starts: an e-stop reaches the relay in the same step as the request)
            async with asyncio.timeout(timeout_s):
                return await handler(msg)
        except TimeoutError:
            return CommandResult(False, "timeout", f"{topic}: no answer within {timeout_s:g} s")
        except Exception as exc:
            log.exception("request handler for %s failed", topic)
            return CommandResult(False, "unavailable", f"{topic}: {type(exc).__name__}: {exc}")


def _match_any(topic: str, patterns: tuple[str, ...]) -> bool:
    for p in patterns:
        if p == "*" or p == topic or fnmatch.fnmatchcase(topic, p):
            return True
    return False
