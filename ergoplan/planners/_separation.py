"""Robot-robot separation between the robots' executed segments of one round.

Robots replan at the same instant against each other's previous plans, so two of them can both move
into the same free space. After a round's solves the planner checks every pair's executed segments
here; conflicting robots re-solve in a fixed priority order against the others' *new* plans (and brake
if that does not clear it), which keeps the result independent of the order of the parallel solves.
"""

from __future__ import annotations

import numpy as np


def segment_pair_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Least distance between two points moving linearly over the same step: a0->a1 and b0->b1.

    Arrays (..., 2); the relative motion d(s) = (a0 - b0) + s ((a1 - a0) - (b1 - b0)), s in [0, 1].
    """
    d0 = a0 - b0
    dv = (a1 - a0) - (b1 - b0)
    vv = np.sum(dv * dv, axis=-1)
    s = np.where(vv > 1e-12, np.clip(-np.sum(d0 * dv, axis=-1) / np.maximum(vv, 1e-12), 0.0, 1.0), 0.0)
    closest = d0 + s[..., None] * dv
    return np.sqrt(np.sum(closest * closest, axis=-1))


def min_pair_distances(centres: np.ndarray) -> np.ndarray:
    """(N, N) least centre distance over the segments (N, m + 1, 2), between samples too (chords);
    inf on the diagonal."""
    n = len(centres)
    if centres.shape[1] < 2:
        out = np.linalg.norm(centres[:, None, 0] - centres[None, :, 0], axis=-1)
    else:
        a0, a1 = centres[:, None, :-1], centres[:, None, 1:]
        b0, b1 = centres[None, :, :-1], centres[None, :, 1:]
        out = segment_pair_distance(a0, a1, b0, b1).min(axis=-1)
    out[np.arange(n), np.arange(n)] = np.inf
    return out


def conflicts(centres: np.ndarray, min_distance_mm: float, start_distance: np.ndarray | None = None
              ) -> list[tuple[int, int]]:
    """Pairs (i < j) that come closer than min_distance_mm and closer than they started (a pair already
    too close at the round's start only conflicts if it closes in further)."""
    dist = min_pair_distances(centres)
    limit = np.full(dist.shape, float(min_distance_mm))
    if start_distance is not None:
        limit = np.minimum(limit, start_distance - 1e-6)
    i, j = np.nonzero(np.triu(dist < limit, k=1))
    return [(int(a), int(b)) for a, b in zip(i, j)]
