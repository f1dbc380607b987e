"""The LiCAS A1 dual arm's forward kinematics: one home for the 3D view, the recorder's scene,
the ROS export and the simulator's checks.

The LiCAS base frame: x forward (the UAV's heading), y left, z along the link (up). Shoulders at
y = +-0.14 m. The project's convention (sim/licas.py), the same axes on both arms, zero pose =
both arms hanging straight down: q1 shoulder pitch about -y (positive raises the arm forward),
then 0.04 m down; q2 shoulder roll about +x (positive towards +y: outwards for the left arm,
inwards for the right, hence the right arm's mirrored limits -90..+20 deg); q3 about the upper
arm's own axis; 0.143 m upper arm; q4 elbow pitch about -y (positive bends the forearm
forward); 0.132 m forearm:

    p = P(q1) [(0,0,-0.04) + Rx(q2) Rz(q3) ((0,0,-0.143) + P(q4) (0,0,-0.132))]

The rotations are `devices/frames.py`'s.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from groundstation.devices import frames

SHOULDER_Y_M = 0.14
A1_SEGMENTS_M = (0.04, 0.143, 0.132)  # shoulder offset, upper arm, forearm


def arm_points(q: Sequence[float], side: int) -> np.ndarray:
    """Points base-shoulder-q2-elbow-wrist (5, 3) of one LiCAS A1 arm in the LiCAS base frame.

    Args:
        q: the arm's 4 joint angles, rad (see the module docstring for the axes).
        side: +1 left arm, -1 right arm.
    """
    q1, q2, q3, q4 = (float(v) for v in q[:4])
    down = np.array([0.0, 0.0, -1.0])
    shoulder = np.array([0.0, side * SHOULDER_Y_M, 0.0])
    r = np.array(frames.rot_y(-q1))
    p1 = shoulder + r @ (A1_SEGMENTS_M[0] * down)
    r = r @ np.array(frames.rot_x(q2)) @ np.array(frames.rot_z(q3))  # the same axes on both arms
    elbow = p1 + r @ (A1_SEGMENTS_M[1] * down)
    r = r @ np.array(frames.rot_y(-q4))
    wrist = elbow + r @ (A1_SEGMENTS_M[2] * down)
    return np.array([np.zeros(3), shoulder, p1, elbow, wrist])
