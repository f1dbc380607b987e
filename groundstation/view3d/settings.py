"""The `[view3d]` table and the scene's look shared by the viser view (`service.py`) and the
recorder's Foxglove scene (`recording/foxglove_scene.py`). No viser here: the recorder imports
it. The geometry both draw is in `devices/` (`vsl/shape.py`, `licas/kinematics.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ARM_M = 0.25  # the quad frame's arm, m
# The link's colour follows sigma as the dashboard plots' bands do: blue flexible, red rigid.
BLUE = np.array([47, 111, 228], dtype=float)
RED = np.array([217, 54, 54], dtype=float)


@dataclass
class View3dSettings:
    """`[view3d]` table of the config file.

    Args:
        rate_hz: scene updates per second.
        segments: vertebrae drawn along the VSL.
        link_length_m: VSL length, attachment to tip.
        attach_z: attachment below the UAV's centre along body -z, m.
        trail_s: how long the tip's trail is kept.
        max_clients: viewers connected at once; one more is closed (1013, try again later).
        max_message_bytes: the largest message a viewer may send (viser's own limit is 50 MB).
        open_without_token: with a token configured, let `--viser` listen off loopback anyway
            (viser takes no token: anyone who reaches it sees the scene); off: a start-up error,
            and the view is reached through the API's port (`/viser/`).
    """

    rate_hz: float = 30.0
    segments: int = 10
    link_length_m: float = 1.0
    attach_z: float = 0.08
    trail_s: float = 20.0
    max_clients: int = 8
    max_message_bytes: int = 1 << 20
    open_without_token: bool = False
