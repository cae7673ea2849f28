"""Free space for the planners that drive straight moves (raster, stipple): signed distances to the
effective tool region (exact where the problem carries the region, the distance field otherwise),
straight-line clearance tests, the region the raster's rows run in, and shortest tool-off transits on
the distance field's grid (Dijkstra, string-pulled)."""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from .base import PlanningProblem


class Space:
    """Signed distances to the effective tool region (exact when the problem carries it, the distance
    field otherwise), straight-line clearance tests and shortest transit paths on the field's grid.

    `reach` is the tool circle's radius about the centre (the tool offset's length); `rows_region` the
    region eroded by 2 reach, where rows run so that the tool circle about a turning centre stays
    inside (None without the exact region)."""

    def __init__(self, problem: PlanningProblem, check_spacing_mm: float):
        self.sdf = problem.sdf
        self.region = problem.region
        self.h = check_spacing_mm
        self.reach = float(np.hypot(*problem.robot.tool_offset_mm))   # tool circle about the centre
        self.rows_region = None
        self._last_source = None
        if self.region is not None:
            self.region = shapely.normalize(self.region)
            self.boundary = self.region.boundary
            shapely.prepare(self.region)
            shapely.prepare(self.boundary)
        self.sdf_error = self._calibrate()
        self._grid()
        if self.region is not None:
            self.rows_region = (self.region.buffer(-2 * self.reach, join_style="mitre") if self.reach > 0
                                else self.region)
            shapely.prepare(self.rows_region)

    def _calibrate(self) -> float:
        """Largest |field - exact| near the boundary, so the field can screen points safely."""
        if self.region is None:
            return 0.0
        v = self.sdf.values
        gx, gy = self.sdf.grid_x(), self.sdf.grid_y()
        near = np.argwhere(np.abs(v) < 4 * self.sdf.cell_mm)
        if len(near) == 0:
            return 0.0
        rng = np.random.default_rng(0)
        pick = near[rng.permutation(len(near))[:4000]]
        jitter = rng.uniform(-0.5, 0.5, (len(pick), 2)) * self.sdf.cell_mm
        pts = np.column_stack([gx[pick[:, 1]], gy[pick[:, 0]]]) + jitter
        return float(np.max(np.abs(self.sdf.sample(pts) - self.exact(pts)))) + 0.05 * self.sdf.cell_mm

    def exact(self, points: np.ndarray) -> np.ndarray:
        """Signed distance to the exact region's boundary (positive inside)."""
        pts = np.asarray(points, float).reshape(-1, 2)
        d = shapely.distance(self.boundary, shapely.points(pts))
        inside = shapely.contains_xy(self.region, pts[:, 0], pts[:, 1])
        return np.where(inside, d, -d)

    def distance(self, points: np.ndarray, need: float) -> np.ndarray:
        """Signed distance, exact wherever the field cannot tell whether it reaches `need`."""
        pts = np.asarray(points, float).reshape(-1, 2)
        d = self.sdf.sample(pts)
        if self.region is None:
            return d
        unsure = np.abs(d - need) <= self.sdf_error + self.h
        if unsure.any():
            d = d - self.sdf_error          # a lower bound where sure
            d[unsure] = self.exact(pts[unsure])
        return d

    def clear(self, p: np.ndarray, q: np.ndarray, need: float, levels: int = 2, h: float | None = None
              ) -> bool:
        """Every point of the segment p-q at distance >= need inside the region: samples h' apart
        with (d_i - need) + (d_i+1 - need) >= h' cover the segment by the 1-Lipschitz distance; pieces
        that fail are resampled five times finer (near the boundary), `levels` times."""
        h = self.h if h is None else h
        length = float(np.hypot(*(q - p)))
        n = max(2, int(math.ceil(length / h)) + 1)
        t = np.linspace(0.0, 1.0, n)
        pts = p[None, :] + t[:, None] * (q - p)[None, :]
        d = self.distance(pts, need + h) - need
        if np.any(d < 0):
            return False
        gap = length / (n - 1)
        bad = np.flatnonzero(d[:-1] + d[1:] < gap)
        if len(bad) == 0:
            return True
        if levels == 0 or gap < 1e-4:
            return False
        return all(self.clear(pts[i], pts[i + 1], need, levels - 1, gap / 5) for i in bad)

    def _grid(self) -> None:
        """The transit graph: grid nodes where the tool circle clears the region by the field's
        error and a rasterization margin, linked to their 8 neighbours by their distances."""
        sdf = self.sdf
        cell = sdf.cell_mm
        self.gx, self.gy = sdf.grid_x(), sdf.grid_y()
        ny, nx = sdf.values.shape
        free = sdf.values - self.sdf_error >= self.reach + 0.75 * cell + 0.05
        self.free = free
        index = np.arange(ny * nx).reshape(ny, nx)
        rows, cols, w = [], [], []
        for dj, di, c in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
            j0, j1 = 0, ny - dj
            i0, i1 = max(0, -di), nx - max(0, di)
            a = index[j0:j1, i0:i1]
            b = index[j0 + dj:j1 + dj, i0 + di:i1 + di]
            ok = free[j0:j1, i0:i1] & free[j0 + dj:j1 + dj, i0 + di:i1 + di]
            rows.append(a[ok])
            cols.append(b[ok])
            w.append(np.full(int(ok.sum()), c * cell))
        r, c_, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        self.graph = coo_matrix((np.concatenate([ww, ww]), (np.concatenate([r, c_]), np.concatenate([c_, r]))),
                                shape=(ny * nx, ny * nx)).tocsr()
        self.free_nodes = np.flatnonzero(free.reshape(-1))
        self.free_xy = np.column_stack([self.gx[self.free_nodes % nx], self.gy[self.free_nodes // nx]])

    def node_xy(self, node: int) -> np.ndarray:
        """A grid node's (x, y) in mm."""
        nx = self.sdf.values.shape[1]
        return np.array([self.gx[node % nx], self.gy[node // nx]])

    def attach(self, point: np.ndarray) -> int | None:
        """The nearest free grid node reachable from `point` along a clear straight line."""
        if len(self.free_nodes) == 0:
            return None
        d = np.hypot(*(self.free_xy - point).T)
        for k in np.argsort(d, kind="stable")[:24]:
            if self.clear(point, self.free_xy[k], self.reach):
                return int(self.free_nodes[k])
        return None

    def shortest(self, source: int) -> tuple[np.ndarray, np.ndarray]:
        """Path lengths from `source` to every node, and the predecessors to walk them back (the last
        source's kept: a robot routes from one place to several)."""
        if self._last_source is None or self._last_source[0] != source:
            self._last_source = (source, *dijkstra(self.graph, indices=source, return_predecessors=True))
        return self._last_source[1], self._last_source[2]

    def path(self, start: np.ndarray, end: np.ndarray, pred: np.ndarray, target: int) -> list[np.ndarray]:
        """The string-pulled polyline start -> grid path to `target` -> end."""
        nodes = [target]
        while pred[nodes[-1]] >= 0:
            nodes.append(int(pred[nodes[-1]]))
        points = [start] + [self.node_xy(n) for n in reversed(nodes)] + [end]
        return self.pull(points)

    def route(self, start_mm: np.ndarray, end_mm: np.ndarray) -> list[np.ndarray] | None:
        """The string-pulled shortest path from start to end through the grid, every leg clear of the
        region's boundary; None when either end attaches to no node or no path joins them."""
        source, target = self.attach(start_mm), self.attach(end_mm)
        if source is None or target is None:
            return None
        dist, pred = self.shortest(source)
        if not np.isfinite(dist[target]):
            return None
        return self.path(np.asarray(start_mm, float), np.asarray(end_mm, float), pred, target)

    def pull(self, points: list[np.ndarray]) -> list[np.ndarray]:
        """String-pull a polyline: from each kept point, jump to the farthest point still in clear view
        (doubling, then bisection)."""
        out = [points[0]]
        i, n = 0, len(points)
        while i < n - 1:
            step, best = 1, i + 1
            while i + step < n and self.clear(points[i], points[i + step], self.reach):
                best = i + step
                step *= 2
            lo, hi = best, min(i + step, n - 1)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if self.clear(points[i], points[mid], self.reach):
                    lo = mid
                else:
                    hi = mid
            if hi != lo and self.clear(points[i], points[hi], self.reach):
                lo = hi
            out.append(points[lo])
            i = lo
        return out
