"""Whether a tool's one-step arc stays inside the region: the test every planner's safety check is
made of, in two stages, cheapest first.

1. Room at the ends: the arc's points all lie within half its length L of one of its ends, and the
   signed distance d to the boundary is 1-Lipschitz, so min(d_start, d_end) >= L / 2 puts the whole
   arc inside. It rejects every step longer than twice the distance in any direction, even one that
   moves away from the edge.
2. The chord: an arc turning by |w| dt <= pi lies within its sagitta s = R (1 - cos(turn / 2)) of its
   chord, so an arc that starts inside and whose chord keeps farther than s from the boundary is
   inside (the chord cannot cross the boundary without coming within s of it). For a straight step
   (s = 0) this is exact: the chord is the path.

Both stages are sufficient; the second is exact for straight steps and, for curved ones, conservative by
at most the sagitta. The planners use them so: smc both (on bounds of the distances it certifies
itself), stipple both (its hops are straight), the ergodic planner's checker the first only, as its NLP
plans with the same bound (planners/_nlp.py). verify/motion.py checks the executed paths by its own,
independent method.
"""

from __future__ import annotations

import numpy as np
import shapely


def arc_sagitta_mm(length_mm: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
    """Sagitta of arcs of `length_mm` turning by |turn_rad| <= pi: (L / turn) 2 sin^2(turn / 4), which is
    R (1 - cos(turn / 2)) without its cancellation; 0 for a straight step."""
    length_mm, turn = np.asarray(length_mm, float), np.abs(np.asarray(turn_rad, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(turn > 1e-12, length_mm * 2.0 * np.sin(0.25 * turn) ** 2 / turn, 0.0)


def ends_have_room(d_start_mm: np.ndarray, d_end_mm: np.ndarray, half_length_mm: np.ndarray) -> np.ndarray:
    """Stage 1: whether both ends of each arc are at least half its length inside."""
    return np.minimum(d_start_mm, d_end_mm) >= half_length_mm


def chords_clear(boundary, starts: np.ndarray, ends: np.ndarray, sagitta_mm: np.ndarray) -> np.ndarray:
    """Stage 2 for arcs that start inside: whether each chord, starts (n, 2) to ends (n, 2), keeps
    farther than the arc's sagitta (n,) from the region's `boundary` (exact distances, shapely)."""
    gap = shapely.distance(shapely.linestrings(np.stack([starts, ends], axis=1)), boundary)
    return gap > sagitta_mm


def arcs_inside(boundary, starts: np.ndarray, ends: np.ndarray, d_start_mm: np.ndarray, d_end_mm: np.ndarray,
                length_mm: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
    """Whether each one-step arc (n,) from starts to ends (n, 2), of `length_mm` turning by `turn_rad`,
    with exact signed distances at its ends, is inside the region: stage 1, else stage 2."""
    d_start_mm, length_mm = np.asarray(d_start_mm, float), np.asarray(length_mm, float)
    inside = ends_have_room(d_start_mm, np.asarray(d_end_mm, float), 0.5 * length_mm)
    chord = ~inside & (d_start_mm >= 0)
    if chord.any():
        turn = np.broadcast_to(np.asarray(turn_rad, float), inside.shape)
        inside[chord] = chords_clear(boundary, np.asarray(starts, float)[chord], np.asarray(ends, float)[chord],
                                     arc_sagitta_mm(length_mm[chord], turn[chord]))
    return inside
