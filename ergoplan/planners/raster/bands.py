"""Dividing the rows among the robots: by connected part of the row region (a tool path cannot leave
its part), then one contiguous band of rows per robot (robots never share a row), the bands sized to
equal estimated work and ordered across the rows like the robots' starts."""

from __future__ import annotations

import numpy as np
import shapely

from .rows import Frame, Segment
from ..free_space import Space
from .spacing import TimeModel


def components(rows: list[list[Segment]], starts_tool: np.ndarray, space: Space, frame: Frame
               ) -> tuple[list[tuple[np.ndarray, list[list[Segment]]]], list[Segment]]:
    """Split the work by connected part of the row region: per part, the robots starting in it
    (nearest part if on none) and its segments; returns the groups and the segments of the parts no
    robot starts in."""
    n = len(starts_tool)
    region = space.rows_region
    parts = list(getattr(region, "geoms", [])) if region is not None else []
    if len(parts) < 2:
        return [(np.arange(n), rows)], []
    starts = shapely.points(starts_tool)
    home = np.array([int(np.argmin([part.distance(pt) for part in parts])) for pt in starts])

    def part_of(g: Segment) -> int:
        mid = shapely.points(frame.xy(0.5 * (g.u_a + g.u_b), g.r))
        return int(np.argmin([part.distance(mid) for part in parts]))

    label = {g.index: part_of(g) for row in rows for g in row}
    groups, orphans = [], []
    for c in range(len(parts)):
        rows_c = [[g for g in row if label[g.index] == c] for row in rows]
        ids = np.flatnonzero(home == c)
        if len(ids):
            groups.append((ids, rows_c))
        else:
            orphans += [g for row in rows_c for g in row]
    return groups, orphans


def bands(rows: list[list[Segment]], lam: float, s: float, starts: np.ndarray, frame: Frame, times: TimeModel
          ) -> tuple[list[list[int]], int, np.ndarray]:
    """Contiguous row ranges per robot with equal estimated time (robots ordered across the rows),
    the sweep direction (+1 up the rows, -1 down) and the robot order."""
    turn = times.turn_s(s)
    work = np.array([sum(times.row_time(g.q, float(np.diff(g.u).mean()), lam, s) + turn for g in row)
                     for row in rows])
    cross = starts[:, 1] if frame.axis == 0 else starts[:, 0]
    along = starts[:, 0] if frame.axis == 0 else starts[:, 1]
    order = np.lexsort((np.arange(len(starts)), along, cross))
    r_rows = np.array([frame.row_r(j, s) for j in range(len(rows))])
    best = None
    for direction in (1, -1):
        band_rows = split(work, [0.0] * len(order))
        approach = [abs(cross[order[k]] - r_rows[band[0] if direction == 1 else band[-1]])
                    / (0.5 * times.vmax) + 3.0 if band else 0.0 for k, band in enumerate(band_rows)]
        band_rows = split(work, approach)
        cost = sum(approach)
        if best is None or cost < best[0] - 1e-9:
            best = (cost, band_rows, direction)
    _, band_rows, direction = best
    return [band[::direction] for band in band_rows], direction, order


def split(work: np.ndarray, fixed: list[float]) -> list[list[int]]:
    """Contiguous ranges of rows, in order, minimizing the largest fixed[k] + sum of its rows (bisection
    on the bound, greedy fill)."""
    n_rob, n = len(fixed), len(work)

    def fill(bound):
        bands, j = [], 0
        for k in range(n_rob):
            band, load = [], fixed[k]
            while j < n and (load + work[j] <= bound or (not band and k == n_rob - 1)):
                band.append(j)
                load += work[j]
                j += 1
            bands.append(band)
        return bands, j == n

    lo, hi = 0.0, float(work.sum() + max(fixed) + 1.0)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if fill(mid)[1]:
            hi = mid
        else:
            lo = mid
    bands, _ = fill(hi)
    if n_rob > 1:
        # the greedy leaves the slack on the last robots; rebalance by moving band edges downward
        for _ in range(n):
            loads = [fixed[k] + work[b].sum() if b else fixed[k] for k, b in enumerate(bands)]
            moved = False
            for k in range(n_rob - 1, 0, -1):
                if bands[k - 1] and len(bands[k - 1]) > 1:
                    j = bands[k - 1][-1]
                    if max(loads[k - 1] - work[j], loads[k] + work[j]) < max(loads[k - 1], loads[k]) - 1e-9:
                        bands[k - 1] = bands[k - 1][:-1]
                        bands[k] = [j] + bands[k]
                        moved = True
                        break
            if not moved:
                break
    return bands
