"""Split a dimple set between robots: equal counts, compact parts, each part to the nearest robot.

Recursive bisection along the longer side of each part's bounding box, at the count that gives the
two halves robot numbers proportional to their sizes (n // 2 and n - n // 2), so the counts differ by
at most one and every part is a box-shaped cell. Robots get parts by a minimum-cost assignment of their
start tool points to the parts' centroids (scipy's linear_sum_assignment).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def bisect(points_mm: np.ndarray, parts: int) -> list[np.ndarray]:
    """Indices of `points_mm` (n, 2) in `parts` compact groups of equal size (+-1)."""
    def go(idx: np.ndarray, k: int) -> list[np.ndarray]:
        if k == 1:
            return [idx]
        pts = points_mm[idx]
        axis = int(np.ptp(pts[:, 1]) > np.ptp(pts[:, 0]))
        order = idx[np.lexsort((pts[:, 1 - axis], pts[:, axis]))]
        k1 = k // 2
        cut = int(round(len(idx) * k1 / k))
        return go(order[:cut], k1) + go(order[cut:], k - k1)
    return go(np.arange(len(points_mm)), parts)


def assign(points_mm: np.ndarray, starts_mm: np.ndarray) -> list[np.ndarray]:
    """Per robot (in start order) the indices of its part."""
    groups = bisect(points_mm, len(starts_mm))
    centroids = np.array([points_mm[g].mean(0) if len(g) else np.zeros(2) for g in groups])
    cost = np.hypot(*(starts_mm[:, None, :] - centroids[None, :, :]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(cost)
    out = [np.zeros(0, int)] * len(starts_mm)
    for r, c in zip(rows, cols):
        out[r] = groups[c]
    return out
