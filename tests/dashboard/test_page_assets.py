"""The page's stops and confirmations, read from the shipped assets (issue 15)."""

from __future__ import annotations

import re

from groundstation.dashboard.routes import WEB_DIR


def test_no_confirm_dialogs_and_the_stops_say_what_they_stop() -> None:
    js = (WEB_DIR / "app.js").read_text()
    html = (WEB_DIR / "index.html").read_text()
    # browsers let users suppress confirm(): it then silently returns false
    assert not re.search(r"\b(window\.)?(confirm|alert|prompt)\s*\(", js)
    assert re.search(r'<button id="estop"[^>]*>ARMS STOP', html)
    for button in ("btn-kill", "btn-arm", "btn-disarm"):
        tag = re.search(rf'<button id="{button}"[^>]*>', html)
        assert tag and "hold-confirm" in tag.group(0) and "data-hold-ms" in tag.group(0), button
    assert '<button id="btn-hold"' in html and "hold-confirm" not in re.search(r'<button id="btn-hold"[^>]*>', html).group(0)  # type: ignore[union-attr]
    assert "/api/vehicle/kill" in js and "confirm: true" in js and "/api/vehicle/hold" in js
