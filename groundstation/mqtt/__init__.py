"""MQTT: the client (and the embedded broker) and the `gs/{vehicle}/...` mirror."""

from __future__ import annotations

from typing import TYPE_CHECKING

from groundstation.mqtt.service import MqttLink

if TYPE_CHECKING:
    from groundstation.core.station import Station


def install(gs: Station) -> None:
    """Install the MQTT service: embedded broker (if asked), client, monitors, mirror."""
    link = MqttLink(gs)
    gs.services.register("mqtt", link)
    link.install()
    gs.services.register("claim", link.claim)  # the VSL service asks it before it commands
    gs.add_state("mqtt", link.state)
