"""Split a dimple set between robots: equal counts (or in given shares), compact parts, each part to the
nearest robot.

Recursive bisection along the longer side of each part's bounding box, at the count that gives the
two halves robot numbers proportional to their sizes (n // 2 and n - n // 2), so the counts differ by
at most one and every part is a box-shaped cell; with shares, the cut gives each half its robots' share. Robots get parts by a minimum-cost assignment of their
start tool points to the parts' centroids (scipy's linear_sum_assignment).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment


def bisect(points_mm: np.ndarray, shares) -> list[np.ndarray]:
    """Indices of `points_mm` (n, 2) in len(shares) compact groups, sizes proportional to `shares`
    (+-1 each; equal shares: equal sizes)."""
    def go(idx: np.ndarray, sh: list[float]) -> list[np.ndarray]:
        if len(sh) == 1:
            return [idx]
        pts = points_mm[idx]
        axis = int(np.ptp(pts[:, 1]) > np.ptp(pts[:, 0]))
        order = idx[np.lexsort((pts[:, 1 - axis], pts[:, axis]))]
        k1 = len(sh) // 2
        cut = int(round(len(idx) * sum(sh[:k1]) / sum(sh)))
        return go(order[:cut], sh[:k1]) + go(order[cut:], sh[k1:])
    return go(np.arange(len(points_mm)), [float(v) for v in shares])


def assign(points_mm: np.ndarray, starts_mm: np.ndarray, shares=None) -> list[np.ndarray]:
    """Per robot (in start order) the indices of its part: equal parts, each to the nearest robot; with
    `shares` (per robot) the same cells' boundaries moved so part sizes follow the shares."""
    n = len(starts_mm)
    groups = bisect(points_mm, [1.0] * n)
    centroids = np.array([points_mm[g].mean(0) if len(g) else np.zeros(2) for g in groups])
    cost = np.hypot(*(starts_mm[:, None, :] - centroids[None, :, :]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(cost)
    if shares is not None:
        robot_of = dict(zip(cols.tolist(), rows.tolist()))
        groups = bisect(points_mm, [shares[robot_of[c]] for c in range(n)])
    out = [np.zeros(0, int)] * n
    for r, c in zip(rows, cols):
        out[r] = groups[c]
    return out
