"""Shared fixtures: the MQTT brokers (embedded amqtt and a real mosquitto) from tests/brokers.py."""

from tests.brokers import *  # noqa: F401,F403
