"""Moved to tests/support/brokers.py; this re-export keeps `from tests.brokers import ...` working."""

from tests.support.brokers import *  # noqa: F401,F403
from tests.support.brokers import MOSQUITTO, free_port  # noqa: F401
