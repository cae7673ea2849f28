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


def line_turn_rad(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Turn (...,) between the lines of directions u and v (..., 2), in [0, pi / 2]: a robot that may
    drive backwards turns the least of the angle and its supplement."""
    cross = u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
    dot = np.sum(u * v, axis=-1)
    return np.arctan2(np.abs(cross), np.abs(dot))


def two_opt_turns(points_mm: np.ndarray, order: np.ndarray, start_mm: np.ndarray, turn_cost, length_cost,
                  neighbours: int = 12, max_passes: int = 5) -> np.ndarray:
    """2-opt on an open path from `start_mm` (its first point fixed) for a cost that counts turns:
    sum over points of turn_cost(turn there) + sum over hops of length_cost(length), the turn at a point
    between the lines in and out (`line_turn_rad`; vectorized costs). Reversing path[i+1..j] keeps
    every line, so only the turns at path[i], path[i+1], path[j], path[j+1] and the two new hops change."""
    path = np.array(order)
    n = len(path)
    if n < 4:
        return path
    pts = np.vstack([points_mm, np.asarray(start_mm, float)[None], [np.nan, np.nan]])
    start, none = len(points_mm), len(points_mm) + 1          # the start; no point (costs nothing)
    _, near = cKDTree(points_mm).query(points_mm, k=min(neighbours + 1, n))
    padded = np.concatenate([path, [none, none]])

    def cost(a, b, c):
        """turn costs at b between lines a-b and b-c, (k, m) index arrays; nothing where a or c is none"""
        t = turn_cost(line_turn_rad(pts[b] - pts[a], pts[c] - pts[b]))
        return np.where((a == none) | (c == none), 0.0, t)

    def hops(a, b):
        length = np.hypot(*(pts[b] - pts[a]).transpose(2, 0, 1))
        return np.where(b == none, 0.0, length_cost(np.nan_to_num(length)))
    for _ in range(max_passes):
        improved = False
        pos = np.empty(len(points_mm), int)
        pos[path] = np.arange(n)
        for i in range(n - 2):
            js = pos[near[path[i], 1:]]
            js = js[js > i + 1]
            if not len(js):
                continue
            m = len(js)
            prev = np.full(m, start if i == 0 else path[i - 1])
            a, b, b_next = (np.full(m, path[k]) for k in (i, i + 1, i + 2))
            c, c_prev, d, d_next = padded[js], padded[js - 1], padded[js + 1], padded[js + 2]
            turns = cost(np.array([prev, a, c_prev, c, prev, b_next, a, b]),
                         np.array([a, b, c, d, a, b, c, d]),
                         np.array([b, b_next, d, d_next, c, d, c_prev, d_next]))
            lengths = hops(np.array([a, c, a, b]), np.array([b, d, c, d]))
            gain = turns[:4].sum(0) - turns[4:].sum(0) + lengths[:2].sum(0) - lengths[2:].sum(0)
            best = int(np.argmax(gain))
            if gain[best] > 1e-9:
                j = int(js[best])
                path[i + 1:j + 1] = path[i + 1:j + 1][::-1]
                padded[:n] = path
                pos[path[i + 1:j + 1]] = np.arange(i + 1, j + 1)
                improved = True
        if not improved:
            break
    return path
