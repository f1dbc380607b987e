"""Polling waits that fail loudly.

- `wait_until(pred, timeout_s, what)`: `pred()` must return a bool (numpy's too); anything else
  is a mistake in the test (a dict, a tuple, a coroutine or `cond or state` is always truthy and
  would return at once), so it raises `TypeError` at the first call. Returns None.
- `wait_for(fn, timeout_s, what)`: waits for a value: `fn()` returns it, or something falsy
  (None, False, an empty container) while it is not there yet. Objects that are always truthy
  (no `__bool__`/`__len__`: a coroutine, a function, a plain object) are refused with
  `TypeError`. Returns the value.
- `wait_until_async` / `wait_for_async`: the same in a coroutine (the predicate may be sync or
  async).

On timeout each raises AssertionError naming `what`, the timeout and the last value (or the last
OSError, which counts as "not yet": a port not listening yet).
"""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

__all__ = ["wait_until", "wait_for", "wait_until_async", "wait_for_async", "WaitTimeout"]

T = TypeVar("T")


class WaitTimeout(AssertionError):
    """A wait that ran out of time (an AssertionError: the test fails, it does not error)."""


def _is_bool(v: Any) -> bool:
    return isinstance(v, bool) or (type(v).__module__ == "numpy" and type(v).__name__ in ("bool", "bool_"))


def _check_bool(v: Any, pred: Any) -> bool:
    if not _is_bool(v):
        raise TypeError(f"wait_until: the predicate {_name(pred)} returned {type(v).__name__} "
                        f"({_short(v)}), not a bool; a non-bool is a check that may never fail "
                        f"(use wait_for to wait for a value)")
    return bool(v)


def _check_value(v: Any, fn: Any) -> bool:
    if v is not None and (inspect.isawaitable(v) or callable(v) or not (
            hasattr(type(v), "__bool__") or hasattr(type(v), "__len__"))):
        raise TypeError(f"wait_for: {_name(fn)} returned {type(v).__name__}, which is always "
                        f"truthy (forgot to call or await it?)")
    return bool(v)


def _name(f: Any) -> str:
    return getattr(f, "__qualname__", repr(f))


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 200 else r[:200] + "..."


def _fail(what: str, timeout_s: float, last: Any) -> WaitTimeout:
    return WaitTimeout(f"timed out after {timeout_s:g} s waiting for {what}; last: {_short(last)}")


def _poll(fn: Callable[[], Any], check: Callable[[Any, Any], bool], timeout_s: float, what: str,
          period_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while True:
        try:
            last = fn()
        except OSError as exc:
            last = exc
        else:
            if check(last, fn):
                return last
        if time.monotonic() >= deadline:
            raise _fail(what, timeout_s, last)
        time.sleep(period_s)


def wait_until(pred: Callable[[], bool], timeout_s: float = 10.0, what: str = "the condition",
               period_s: float = 0.05) -> None:
    """Poll `pred` (which returns a bool) until it is True; AssertionError after `timeout_s`."""
    _poll(pred, _check_bool, timeout_s, what, period_s)


def wait_for(fn: Callable[[], T | None], timeout_s: float = 10.0, what: str = "the value",
             period_s: float = 0.05) -> T:
    """Poll `fn` until it returns something truthy, and return it; AssertionError after
    `timeout_s`."""
    return _poll(fn, _check_value, timeout_s, what, period_s)  # type: ignore[no-any-return]


async def _apoll(fn: Callable[[], Any], check: Callable[[Any, Any], bool], timeout_s: float,
                 what: str, period_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    last: Any = None
    while True:
        try:
            last = fn()
            if inspect.isawaitable(last):
                last = await last
        except OSError as exc:
            last = exc
        else:
            if check(last, fn):
                return last
        if time.monotonic() >= deadline:
            raise _fail(what, timeout_s, last)
        await asyncio.sleep(period_s)


async def wait_until_async(pred: Callable[[], bool | Awaitable[bool]], timeout_s: float = 10.0,
                           what: str = "the condition", period_s: float = 0.02) -> None:
    """`wait_until` in a coroutine: the event loop keeps running while it waits."""
    await _apoll(pred, _check_bool, timeout_s, what, period_s)


async def wait_for_async(fn: Callable[[], Any], timeout_s: float = 10.0, what: str = "the value",
                         period_s: float = 0.02) -> Any:
    """`wait_for` in a coroutine."""
    return await _apoll(fn, _check_value, timeout_s, what, period_s)
