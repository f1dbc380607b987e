"""A UDP autopilot link behind the forwarder process (any `--mavlink-out`) starts quiet: its link
has no report from the forwarder for the first moments, which is not a serial device gone. Before
the fix every `groundstation run --mavlink-out ...` listed a critical "serial link udpin://... gone
(None); reopening" at start-up. The serial case itself (the alarm while an unplugged device is
away) is tests/vehicle/test_link_coexistence.py's."""

from __future__ import annotations

from groundstation.sim.aircraft import AircraftEndpoint
from tests.support.ports import free_udp_port
from tests.support.waiting import wait_until_async
from tests.vehicle.test_vehicle import StandInModel, config, start_gs


async def test_a_forwarded_udp_link_raises_no_serial_alarm_while_it_starts() -> None:
    gs, svc, port = await start_gs(config(mavlink_out=[f"udpout:127.0.0.1:{free_udp_port()}"],
                                          forwarder="process"))
    ac = AircraftEndpoint(StandInModel(), url=f"udpout:127.0.0.1:{port}", step_model=True)
    ac.intervals["HEARTBEAT"] = 0.05
    await ac.start()
    try:
        assert svc.forwarder is not None  # the link lives in the forwarder process
        tr = svc.link.transport
        assert hasattr(tr, "last_error")  # so the serial watch looks at it
        await wait_until_async(lambda: svc.connected and tr.connected, 20, "the forwarded link and the vehicle")
        svc._watch_transport()
        assert [a.text for a in gs.alarms.listed() if a.id == "mavlink.serial"] == []
        # the control: the same link reported gone with its error is the alarm
        tr.update({"connected": False, "last_error": "device reports readiness to read but returned no data"})
        svc._watch_transport()
        assert gs.alarms.is_active("mavlink.serial")
        tr.update({"connected": True, "last_error": None})
        svc._watch_transport()
        assert not gs.alarms.is_active("mavlink.serial")
    finally:
        await ac.stop()
        await gs.stop()
