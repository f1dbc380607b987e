"""Shared fixtures: the MQTT brokers (embedded amqtt and a real mosquitto) from
tests/support/brokers.py; the other shared helpers are in tests/support/."""

from tests.support.brokers import *  # noqa: F401,F403
from tests.support.tiers import (  # noqa: F401
    pytest_collection_modifyitems,
    pytest_runtest_protocol,
    pytest_xdist_auto_num_workers,
)
