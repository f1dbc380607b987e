"""The teleop relay process (`python -m groundstation.teleop.relay`): everything here runs there,
never in the main process.

- `loop.py`: the process (`run`, which `__main__.py` hands to the helper kit's `helper_main`,
  `devices/process.py`) and its one blocking `selectors` loop;
- `relay.py`: `Relay`, the gates, states and timers the loop drives (no process, no sockets of
  its own: the tests drive it directly, `tests/teleop/test_relay.py`);
- `command_port.py`: the relay's own HTTP command port (e-stop, enable, disable).

Shared with the main process, one level up: `teleop/channel.py` (the wire between them) and
`teleop/settings.py` (the `[teleop]` table). Main's side is `teleop/service.py` and
`teleop/routes.py`. Kept import-free, so that main importing `teleop.channel` loads none of this.
"""
