"""The live Foxglove server (`--foxglove`): it has no token, so it never listens off loopback
unless the operator says so (`[foxglove] allow_remote`); on loopback it starts (positive
control). Its read-only-ness (no client publishing) is the SDK's default, kept: no capabilities."""

from __future__ import annotations

import pytest

from groundstation.core.bus import Bus
from groundstation.core.config import ConfigError
from groundstation.recording.foxglove_live import FoxgloveLive, FoxgloveSettings
from tests.support.ports import free_tcp_port


def test_off_loopback_needs_allow_remote() -> None:
    with pytest.raises(ConfigError, match="allow_remote"):
        FoxgloveLive(Bus(), FoxgloveSettings(live=f"0.0.0.0:{free_tcp_port()}"))
    FoxgloveLive(Bus(), FoxgloveSettings(live=f"0.0.0.0:{free_tcp_port()}", allow_remote=True))


def test_on_loopback_it_serves() -> None:
    pytest.importorskip("foxglove", reason="pip install 'groundstation[foxglove]'")
    live = FoxgloveLive(Bus(), FoxgloveSettings(live="127.0.0.1:0"))
    url = live.start()
    try:
        assert url.startswith("ws://127.0.0.1:") and not url.endswith(":0")
    finally:
        live.stop()
