"""A robot's marker corners (pixels) -> its centre and heading in workpiece mm and radians.

The corners are mapped through the calibration to millimetres first, so perspective and lens
distortion are undone before any geometry. The marker centre is the intersection of the mapped
diagonals; the heading is the direction of the marker's top edge (top-left -> top-right), averaged
with its bottom edge and the two side edges turned by -90 degrees. The robot centre is the marker
centre less the marker's offset, which is given in the robot frame (x forward, y left).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .calibration import Calibration


@dataclass(frozen=True)
class MarkerMount:
    """Where a robot's marker sits: its centre in the robot frame (mm) and its turn against the
    robot's heading (rad)."""

    offset_mm: tuple[float, float] = (0.0, 0.0)
    turn_rad: float = 0.0


@dataclass(frozen=True)
class Pose:
    x_mm: float
    y_mm: float
    heading_rad: float


def wrap_rad(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _intersect(p0, p1, q0, q1) -> np.ndarray:
    d1, d2 = p1 - p0, q1 - q0
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return (p0 + p1 + q0 + q1) / 4
    t = ((q0[0] - p0[0]) * d2[1] - (q0[1] - p0[1]) * d2[0]) / den
    return p0 + t * d1


def marker_pose_mm(corners_mm: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (mm) and heading (rad) of a square marker from its corners in mm (TL, TR, BR, BL)."""
    tl, tr, br, bl = corners_mm
    centre = _intersect(tl, br, tr, bl)
    ex = (tr - tl) + (br - bl)                    # along the marker's x axis
    ey = (tl - bl) + (tr - br)                    # along its y axis (top edge towards +y)
    axis = ex + np.array([ey[1], -ey[0]])         # y turned by -90 degrees
    return centre, float(np.arctan2(axis[1], axis[0]))


def robot_pose(corners_px: np.ndarray, calibration: Calibration, mount: MarkerMount = MarkerMount()) -> Pose:
    centre, marker_heading = marker_pose_mm(calibration.to_mm(corners_px))
    heading = float(wrap_rad(marker_heading - mount.turn_rad))
    c, s = np.cos(heading), np.sin(heading)
    ox, oy = mount.offset_mm
    return Pose(float(centre[0] - (c * ox - s * oy)), float(centre[1] - (s * ox + c * oy)), heading)
