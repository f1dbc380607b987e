"""The 3D view can be seen (issue 15): a ground that is not white, the link's colours the same as
the dashboard plots' bands, and viser's software-WebGL notice kept out of the embedded view."""

from __future__ import annotations

import re

from groundstation.dashboard.routes import WEB_DIR
from groundstation.view3d import service as v


def _css_colour(name: str) -> tuple[int, int, int]:
    css = (WEB_DIR / "style.css").read_text()
    m = re.search(rf"--{name}:\s*#([0-9a-fA-F]{{6}})", css)
    assert m, name
    h = m.group(1)
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def test_link_colours_are_the_plots_bands_and_the_ground_is_not_white() -> None:
    assert tuple(int(x) for x in v.BLUE) == _css_colour("flex")
    assert tuple(int(x) for x in v.RED) == _css_colour("rigid")
    luminance = 0.2126 * v.GROUND[0] + 0.7152 * v.GROUND[1] + 0.0722 * v.GROUND[2]
    assert 40 < luminance < 160  # neither white nor black: the dark sky and the white arms stand out
    assert sum(v.ARMS) > 600 and sum(v.UAV_BODY) > 500


def test_the_software_webgl_notice_is_hidden_by_a_style_rule_only() -> None:
    html = v.HIDE_SOFTWARE_WEBGL_NOTICE
    assert html.startswith("<style>") and html.endswith("</style>")
    assert "orange" in html and "<script" not in html  # viser's red notices (no WebGL) stay visible
