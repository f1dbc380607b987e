"""devices/backoff.py: the one reconnect backoff (capped doubling, with jitter)."""

from __future__ import annotations

import random
import statistics

import pytest

from groundstation.devices.backoff import Backoff


def test_the_steps_double_up_to_the_cap_and_reset_starts_over() -> None:
    b = Backoff(0.5, 5.0, jitter=0.0)
    assert [b.next() for _ in range(6)] == [0.5, 1.0, 2.0, 4.0, 5.0, 5.0]
    b.reset()
    assert b.next() == 0.5


def test_jitter_spreads_a_fleets_reconnect_times() -> None:
    """100 VSL nodes lose the broker at the same instant: without jitter they all try again at
    the same times; with it their tries spread over half of each step, never past the step."""
    rng = random.Random(27)
    plain = [Backoff(0.2, 5.0, jitter=0.0) for _ in range(100)]
    jittered = [Backoff(0.2, 5.0, rand=rng.random) for _ in range(100)]
    for attempt in range(8):
        step = min(0.2 * 2 ** attempt, 5.0)
        same = {b.next() for b in plain}
        spread = [b.next() for b in jittered]
        assert same == {step}  # the control: in step, every one of them
        assert all(step * 0.5 <= d <= step for d in spread)
        assert len(set(spread)) == 100
        assert max(spread) - min(spread) > 0.4 * step  # spread over most of the half step
        assert statistics.pstdev(spread) > 0.1 * step
    # the moments of the 8th try (the sum of the delays) are spread too, not only each delay
    nodes = [Backoff(0.2, 5.0, rand=rng.random) for _ in range(100)]
    totals = [sum(b.next() for _ in range(8)) for b in nodes]
    assert max(totals) - min(totals) > 2.0 and max(totals) <= 21.2


@pytest.mark.parametrize("args", [(0.0, 1.0), (2.0, 1.0), (0.5, 5.0, 0.5), (0.5, 5.0, 2.0, 1.5)])
def test_bad_parameters_are_refused(args: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="backoff"):
        Backoff(*args)
