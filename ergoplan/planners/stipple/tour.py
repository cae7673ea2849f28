"""Order one robot's dimples: an open path from its start, nearest neighbour then 2-opt.

Nearest neighbour (a k-d tree, the nearest unvisited point among growing neighbour counts) from the
point nearest the start, then 2-opt passes on the open path: reversing path[i+1..j] replaces edges
(i, i+1) and (j, j+1) by (i, j) and (i+1, j+1); every improving move of a pass is applied, first
found first, until a pass finds none or `max_passes` is reached. Vectorized over j for each i, only
among the `neighbours` nearest points of path[i] (the moves that can gain).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def nearest_neighbour(points_mm: np.ndarray, start_mm: np.ndarray) -> np.ndarray:
    """Visiting order by nearest neighbour from the point nearest `start_mm`."""
    n = len(points_mm)
    if n == 0:
        return np.zeros(0, int)
    tree = cKDTree(points_mm)
    free = np.ones(n, bool)
    order = np.empty(n, int)
    current = int(tree.query(start_mm)[1])
    for k in range(n):
        order[k] = current
        free[current] = False
        if k == n - 1:
            break
        m = 8
        while True:
            _, idx = tree.query(points_mm[current], k=min(m, n))
            idx = np.atleast_1d(idx)
            idx = idx[(idx < n) & free[np.minimum(idx, n - 1)]]
            if len(idx):
                current = int(idx[0])
                break
            if m >= n:
                current = int(np.flatnonzero(free)[0])
                break
            m *= 4
    return order


def two_opt(points_mm: np.ndarray, order: np.ndarray, neighbours: int = 12, max_passes: int = 20) -> np.ndarray:
    """2-opt on an open path (its first point fixed)."""
    path = np.array(order)
    n = len(path)
    if n < 4:
        return path
    tree = cKDTree(points_mm)
    k = min(neighbours + 1, n)
    _, near = tree.query(points_mm, k=k)
    for _ in range(max_passes):
        improved = False
        pos = np.empty(n, int)
        pos[path] = np.arange(n)
        for i in range(n - 2):
            a, b = path[i], path[i + 1]
            js = pos[near[a, 1:]]
            js = js[(js > i + 1)]
            if not len(js):
                continue
            pa, pb = points_mm[a], points_mm[b]
            c = path[js]
            nxt = np.where(js + 1 < n, path[np.minimum(js + 1, n - 1)], -1)
            old = np.hypot(*(pa - pb)) + np.where(nxt >= 0, np.hypot(*(points_mm[c] - points_mm[nxt]).T), 0.0)
            new = np.hypot(*(pa - points_mm[c]).T) + np.where(nxt >= 0, np.hypot(*(pb - points_mm[nxt]).T), 0.0)
            gain = old - new
            best = int(np.argmax(gain))
            if gain[best] > 1e-9:
                j = int(js[best])
                path[i + 1:j + 1] = path[i + 1:j + 1][::-1]
                pos[path[i + 1:j + 1]] = np.arange(i + 1, j + 1)
                improved = True
        if not improved:
            break
    return path


def path_length_mm(points_mm: np.ndarray, order: np.ndarray) -> float:
    p = points_mm[order]
    return float(np.hypot(*np.diff(p, axis=0).T).sum())
