"""Order one robot's dimples in serpentine (boustrophedon) bands, so consecutive hops run nearly straight.

The part's bounding box is cut into bands along its longer side, each about `width_fraction` x the
part's mean dimple spacing wide (sqrt(box area / count)); the points of a band are sorted along it
and the direction alternates band to band. The bands start at the side of the box nearest the robot's
start and run first from the end nearest it. A robot that drives through its dimples without stopping
then turns by the band's small zigzag, not by a 2-opt tour's 56 degree median turns.
"""

from __future__ import annotations

import math

import numpy as np


def serpentine(points_mm: np.ndarray, start_mm: np.ndarray, width_fraction: float = 1.0) -> np.ndarray:
    """Visiting order (n,) of `points_mm` (n, 2) in serpentine bands from the corner nearest `start_mm`."""
    n = len(points_mm)
    if n == 0:
        return np.zeros(0, int)
    lo, hi = points_mm.min(0), points_mm.max(0)
    size = np.maximum(hi - lo, 1e-9)
    along = int(size[1] > size[0])                  # bands run along the longer side
    across = 1 - along
    spacing = math.sqrt(float(size[0] * size[1]) / n)
    bands = max(1, int(round(size[across] / max(width_fraction * spacing, 1e-9))))
    a = points_mm[:, along] - lo[along]
    c = points_mm[:, across] - lo[across]
    if abs(start_mm[across] - hi[across]) < abs(start_mm[across] - lo[across]):
        c = size[across] - c                        # first band on the start's side
    if abs(start_mm[along] - hi[along]) < abs(start_mm[along] - lo[along]):
        a = size[along] - a                         # first band runs from the start's end
    band = np.minimum((c / size[across] * bands).astype(int), bands - 1)
    key = np.where(band % 2 == 0, a, -a)
    return np.lexsort((np.arange(n), key, band))


def turn_angles_rad(points_mm: np.ndarray) -> np.ndarray:
    """Heading change (n - 2,) at each inner point of an ordered path, in [0, pi]."""
    d = np.diff(points_mm, axis=0)
    h = np.arctan2(d[:, 1], d[:, 0])
    return np.abs((np.diff(h) + math.pi) % (2 * math.pi) - math.pi)
