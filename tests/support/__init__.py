"""Helpers shared by the whole test suite (one copy of each):

- `tests.support.ports`: free UDP/TCP ports and SITL instance numbers, safe across pytest-xdist
  workers and across concurrent pytest runs on one machine.
- `tests.support.waiting`: `wait_until` (a bool predicate) and `wait_for` (a value), sync and
  async; both fail loudly with what they waited for and the last value seen.
- `tests.support.procs`: `groundstation run` / `sim` / `demo` launchers whose output goes to a
  file (never an unread pipe), stopped by their pid only; the `http` helper.
- `tests.support.sitl`: the ArduCopter SITL binary (`GROUNDSTATION_SITL`, else the shared
  checkout's copy beside the repository) and a `SitlProcess` factory.
- `tests.support.brokers`: the MQTT broker fixtures (embedded amqtt and mosquitto).
"""
