"""The test suite; its folders mirror the code's (tests/<feature>/, tests/devices/, tests/sim/),
with the end-to-end runs in tests/e2e/ and the browser tests in tests/browser/."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]  # the repository
