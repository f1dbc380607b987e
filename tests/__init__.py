"""The test suite; its folders mirror the code's (tests/<feature>/, tests/devices/, tests/sim/),
with the end-to-end runs in tests/e2e/ and the browser tests in tests/browser/."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository

# The VSL's flexible <-> rigid transition (docs/mqtt.md, `[stiffness] transition_s`): ~7.8 s to
# 95 % in the paper, and the ground station raises `vsl.timeout` when a step is not at its target
# within `timeout_factor` (1.5) x that. Every test of a full transition accepts exactly what the
# product accepts without an alarm (and no less than 3/4 of the paper's time: a faster one would
# mean the simulated motor is wrong).
TRANSITION_S = 7.8
TRANSITION_MIN_S = 0.75 * TRANSITION_S
TRANSITION_MAX_S = 1.5 * TRANSITION_S
