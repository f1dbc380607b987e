"""The VSL's drawn shape: the bent link as a chain of vertebrae (numpy), for the 3D view and
the recorder's Foxglove scene alike, and the numpy faces of `devices/frames.py`'s rotations
those scenes use (the math is in frames.py; these only hand it numpy arrays).

The chain leaves the mount along the body's -z axis (clamped) and bends at constant curvature
so that its chord has the measured deflection alpha: segment i has the heading-frame tilt
`theta0 + (i + 1/2)/N * 2 (alpha - theta0)`, theta0 the body's own tilt (docs/frames.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from groundstation.devices import frames


class ChainShape(Protocol):
    """What `vsl_chain` draws: `segments` vertebrae over `link_length_m`, mounted `attach_z`
    below the UAV's centre along body -z (the `[view3d]` table has them)."""

    segments: int
    link_length_m: float
    attach_z: float


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body FLU -> world ENU for ZYX Euler angles (docs/frames.md)."""
    return np.array(frames.quat_to_matrix(frames.quat_from_euler(roll, pitch, yaw)))


def quat_matrix(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """The rotation matrix of (w, x, y, z); not a rotation (zero, NaN): level."""
    try:
        u = frames.quat_normalize([float(v) for v in q])
    except ValueError:  # not a rotation: draw it level rather than fail the frame
        u = frames.IDENTITY
    return np.array(frames.quat_to_matrix(u))


def matrix_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix -> (w, x, y, z)."""
    return np.array(frames.quat_from_matrix(m.tolist()))


def tilt_of(d: np.ndarray) -> tuple[float, float]:
    """(alpha_x, alpha_y) of a heading-frame direction that points down (docs/frames.md)."""
    return frames.tilt_of(float(d[0]), float(d[1]), float(d[2]))


def direction_of(ax: float, ay: float) -> np.ndarray:
    """The unit heading-frame direction with tilt (alpha_x, alpha_y): inverse of `tilt_of`."""
    return np.array(frames.direction_of(ax, ay))


def vsl_chain(position: np.ndarray, body: np.ndarray, yaw: float, alpha: tuple[float, float] | None,
              cfg: ChainShape) -> tuple[np.ndarray, np.ndarray]:
    """Joint points (N+1, 3) and per-vertebra rotations (N, 3, 3) of the bent link, world ENU.

    Args:
        position: UAV centre, ENU m.
        body: body FLU -> world rotation.
        yaw: heading, ENU rad (for the heading frame alpha is resolved in).
        alpha: measured deflection, or None (drawn straight along the body's -z).
        cfg: segments, length and attachment.
    """
    heading = np.array(frames.rot_z(yaw))
    attach = position + body @ np.array([0.0, 0.0, -cfg.attach_z])
    theta0 = np.array(tilt_of(heading.T @ body @ np.array([0.0, 0.0, -1.0])))
    want = theta0 if alpha is None else np.clip(np.array(alpha, dtype=float), -1.2, 1.2)
    n = max(1, cfg.segments)
    frac = ((np.arange(n) + 0.5) / n * 2.0)[:, None]
    end_tilt = want
    dirs = np.zeros((n, 3))
    # The arc's chord matches alpha only to first order when both axes bend: a few fixed-point
    # corrections of the end tilt bring it within 2 mrad for |alpha|, |tilt| up to 0.6 rad.
    for _ in range(5):
        a = np.clip(theta0 + frac * (end_tilt - theta0), -1.45, 1.45)  # tan() stays finite
        dirs = np.column_stack([-np.tan(a[:, 1]), np.tan(a[:, 0]), -np.ones(n)])
        dirs /= np.linalg.norm(dirs, axis=1)[:, None]
        end_tilt = end_tilt + (want - np.array(tilt_of(dirs.sum(axis=0))))
    d = dirs @ heading.T  # heading frame -> world
    points = np.vstack([attach, attach + np.cumsum(d * (cfg.link_length_m / n), axis=0)])
    z = -d
    x = heading[:, 0] - (z @ heading[:, 0])[:, None] * z
    x /= np.linalg.norm(x, axis=1)[:, None]
    rots = np.stack([x, np.cross(z, x), z], axis=2)  # columns x, y, z
    return points, rots
