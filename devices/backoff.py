"""One reconnect backoff for every link: capped, exponential, with jitter.

`Backoff(first_s, max_s)` gives the delay before each new try: `first_s`, doubled after every
failed try up to `max_s`, each drawn at random from the upper half of that step
(`[step * (1 - jitter), step]`, `jitter` 0.5 by default), so a fleet of VSL nodes (or mocap
bridges, or ground stations) that lost the same broker at the same moment does not come back
in step, all at once, again and again. A delay never exceeds the step it is drawn from: a link
comes back no later than with the plain doubling it replaces. `reset()` after a try that
worked: the next loss starts from `first_s` again.

Ours, not `tenacity` or `stamina`: those wrap one call in a retry policy (a decorator, or
`async for attempt in ...`), and end when the call succeeds. Our loops are the other shape:
connect, serve for hours, lose the link, wait, connect again, with the backoff reset by a
session that worked; two of them run in threads and wait on a `threading.Event` (so a stop
ends the wait at once), and the supervisor reports the delay it is waiting. A delay source the
loops call keeps each loop as it is, for twenty lines, with no dependency.
"""

from __future__ import annotations

import random
from collections.abc import Callable


class Backoff:
    """The delays between reconnect tries.

    Args:
        first_s: the first delay's step (s).
        max_s: the cap of the doubling step (s).
        factor: the step's growth after each failed try.
        jitter: the fraction of the step the delay may fall short of it (0: no jitter, 1: full).
        rand: a uniform [0, 1) source (tests pass a seeded one).
    """

    def __init__(self, first_s: float, max_s: float, factor: float = 2.0, jitter: float = 0.5,
                 rand: Callable[[], float] = random.random) -> None:
        if first_s <= 0 or max_s < first_s or factor < 1 or not 0 <= jitter <= 1:
            raise ValueError(f"backoff: need 0 < first_s <= max_s, factor >= 1, 0 <= jitter <= 1 "
                             f"(got {first_s}, {max_s}, {factor}, {jitter})")
        self.first_s = first_s
        self.max_s = max_s
        self.factor = factor
        self.jitter = jitter
        self._rand = rand
        self.step_s = first_s  # the next delay's step (its upper bound)

    def next(self) -> float:
        """The delay before the next try (s); the step grows for the one after."""
        step = self.step_s
        self.step_s = min(step * self.factor, self.max_s)
        return step * (1.0 - self.jitter * self._rand())

    def reset(self) -> None:
        """A try worked: the next loss starts from `first_s`."""
        self.step_s = self.first_s
