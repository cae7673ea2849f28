"""Raster planner: the lawnmower path a gantry or laser-texturing machine would run.

Rows parallel to the region's longer side (or its shorter, when bands across the longer one would be
thinner than 1.3 robot separations), at spacing s, cover the effective tool region; each robot gets one
contiguous band of rows (robots never share a row), bands sized to equal estimated work.
Along a row the robot deposits dimples at the constant rate, so to lay a target areal density
rho = lam q (q the target reconstructed from phi_k, clipped at 0; lam dimples per unit of q) on a strip
of width s it needs lam q s dimples per mm, i.e. the speed

    v(u) = min(v_max, rate / (lam q(u) s))        (exact speed modulation)

and wherever the robot must go slower than v (accelerating, braking before a dense patch, at v_max
over a sparse one) the tool is gated by error diffusion so the dimples per mm still equal lam q s.
lam is the largest value for which every robot finishes within the duration (one value for all robots,
so the density is continuous across bands). The spacing starts at the isotropic pitch sqrt(area /
dimples) and widens (up to what the basis at 2K still resolves) while more than 10% of row time would
be gated off. One pass: P passes over rows P s apart are the same rows in another order, since the
speed scales continuously.

The target q is not the raw series: restricted to the region, sum phi_k F_k misses phi_k (it rings
outside), so `region_target` first fits series coefficients psi_k whose clipped, region-restricted
density has coefficients phi_k (the gradient job: E from 4e-4 to 2e-7 for the target itself).

Rows are split where they leave the region (holes, concave edges) and trimmed `clearance_mm` inside it.
Within a band the robot sweeps row after row (stop, turn in place, cross to the next row's end, turn;
or an L along one row and across, around a hole's corner); where no such link is clear it transits,
tool off, along the shortest grid path in the region (Dijkstra on the distance field's grid,
string-pulled) to the nearest unvisited segment. Every move starts and ends at rest, every step holds
one wheel command, and wheel speeds change by at most a dt between steps. Links and transits are
checked densely against the region (exact distances where the problem carries the region), and the
finished tool paths again. With a tool offset o, rows run in the region eroded by 2|o| so the tool's
circle about a turning centre stays inside.

Not handled: robots are not kept apart (bands are ~one body apart when the sweeps are in step, but
a robot sweeping sparse rows catches up with its neighbour; the benchmark reports the separation).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry import LineString

from ..ergodic import axis_cosines
from ..region import rasterize
from .base import (PlanningError, PlanningProblem, PlanResult, SolverStats, check_start,
                   make_trajectory, step_pose, tool_point, tool_step_length_mm, wheel_speeds)
from .output import PlanOutput, trajectory_result

METHOD = "raster"
TARGET_CELLS = 240


@dataclass(frozen=True)
class RasterSettings:
    """Tuning of the raster planner (defaults are the measured ones)."""

    clearance_mm: float = 0.1          # row ends trimmed this far inside the region
    min_efficiency: float = 0.9        # widen rows while more than this share of row time is gated off
    profile_cell_mm: float = 1.0       # sampling of the speed profile along a row (at most)
    check_spacing_mm: float = 0.25     # dense sampling of moves against the region
    brake_fraction: float = 0.8        # share of the acceleration the look-ahead braking plans with
    time_iterations: int = 8           # discrete solves for the density scale lam
    fit_target: bool = True            # fit the target's series to the region (region_target)


# ---------------------------------------------------------------------------------- free space


class _Space:
    """Signed distances to the effective tool region (exact when the problem carries it, the distance
    field otherwise), straight-line clearance tests and shortest transit paths on the field's grid."""

    def __init__(self, problem: PlanningProblem, settings: RasterSettings):
        self.sdf = problem.sdf
        self.region = problem.region
        self.h = settings.check_spacing_mm
        self.reach = float(np.hypot(*problem.robot.tool_offset_mm))   # tool circle about the centre
        if self.region is not None:
            self.region = shapely.normalize(self.region)
            self.boundary = self.region.boundary
            shapely.prepare(self.region)
            shapely.prepare(self.boundary)
        self.sdf_error = self._calibrate()
        self._grid()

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

    # -- transit grid
    def _grid(self) -> None:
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
        dist, pred = dijkstra(self.graph, indices=source, return_predecessors=True)
        return dist, pred

    def path(self, start: np.ndarray, end: np.ndarray, pred: np.ndarray, target: int) -> list[np.ndarray]:
        nodes = [target]
        while pred[nodes[-1]] >= 0:
            nodes.append(int(pred[nodes[-1]]))
        points = [start] + [self.node_xy(n) for n in reversed(nodes)] + [end]
        return self.pull(points)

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


# ----------------------------------------------------------------------------------------- rows


@dataclass
class _Segment:
    """One stretch of a row inside the region; u along the row, r across it."""

    index: int
    row: int
    r: float
    u_a: float
    u_b: float
    u: np.ndarray        # profile samples, u_a..u_b
    q: np.ndarray        # target (relative) at the samples, >= 0

    @property
    def length(self) -> float:
        return self.u_b - self.u_a


class _Frame:
    """Row coordinates: rows along x (axis 0) or along y (axis 1)."""

    def __init__(self, axis: int):
        self.axis = axis

    def xy(self, u, r) -> np.ndarray:
        return np.array([u, r], float) if self.axis == 0 else np.array([r, u], float)

    def heading(self, forward: bool) -> float:
        return (0.0 if forward else math.pi) if self.axis == 0 else (math.pi / 2 if forward else -math.pi / 2)


def region_target(problem: PlanningProblem, region_mask: np.ndarray, box: tuple[float, float, float, float],
                  iterations: int = 40, tol: float = 1e-3) -> np.ndarray:
    """Coefficients psi_k of a target that lives on the region and matches phi_k.

    The truncated series sum phi_k F_k rings outside the region, and restricted to it (and clipped at 0)
    its coefficients miss phi_k (E ~ 4e-4 on the gradient job). Fixed-point iteration on the series
    coefficients, q = max(sum psi_k F_k, 0) on the region, psi <- psi + (phi_k - c(q)), brings the
    restricted target's metric down by three orders of magnitude in a few dozen steps.
    `region_mask` is (ny, nx) on a cell-centred grid over `box` (x0, y0, x1, y1), which holds the region."""
    basis = problem.basis
    ny, nx = region_mask.shape
    x0, y0, x1, y1 = box
    cx = axis_cosines(x0 + (np.arange(nx) + 0.5) * ((x1 - x0) / nx), basis.K, basis.width_mm)
    cy = axis_cosines(y0 + (np.arange(ny) + 0.5) * ((y1 - y0) / ny), basis.K, basis.height_mm)
    phi = np.asarray(problem.phi_k, float)
    psi = phi.copy()
    best = (math.inf, psi)
    for _ in range(iterations):
        q = np.maximum(cy @ (psi / basis.h_k).T @ cx.T, 0.0) * region_mask
        total = q.sum()
        if total <= 0:
            break
        c = (cx.T @ (q / total).T @ cy) / basis.h_k
        error = float(np.sum(basis.lambda_k * (c - phi) ** 2))
        if error < best[0]:
            best = (error, psi)
        if error < tol * best[0] and error < 1e-9:
            break
        psi = psi + (phi - c)
    return best[1]


def _target(problem: PlanningProblem, frame: _Frame, u: np.ndarray, r: float, coeffs: np.ndarray
            ) -> np.ndarray:
    """The series sum psi_k F_k along a row (times W H, so its mean over the domain is 1), clipped at 0."""
    basis = problem.basis
    K = basis.K
    scaled = np.asarray(coeffs, float) / basis.h_k
    if frame.axis == 0:
        cu = axis_cosines(u, K, basis.width_mm)
        cr = axis_cosines(np.array([r]), K, basis.height_mm)[0]
        values = cu @ (scaled @ cr)
    else:
        cu = axis_cosines(u, K, basis.height_mm)
        cr = axis_cosines(np.array([r]), K, basis.width_mm)[0]
        values = cu @ (scaled.T @ cr)
    return np.maximum(values, 0.0)


def _row_intervals(space: _Space, problem: PlanningProblem, frame: _Frame, r: float, shrink: float,
                   clearance: float, u_lo: float, u_hi: float, cell: float) -> list[tuple[float, float]]:
    """Where the row at r is in the region (eroded by `shrink`), trimmed by the clearance."""
    out = []
    if space.region is not None:
        region = space.rows_region
        a, b = frame.xy(u_lo - 1.0, r), frame.xy(u_hi + 1.0, r)
        hit = region.intersection(LineString([a, b]))
        parts = [g for g in getattr(hit, "geoms", [hit]) if isinstance(g, LineString) and not g.is_empty]
        for part in parts:
            c = np.asarray(part.coords)[:, frame.axis]
            out.append((float(c.min()) + clearance, float(c.max()) - clearance))
    else:
        n = int(math.ceil((u_hi - u_lo) / (cell / 4))) + 1
        us = np.linspace(u_lo, u_hi, n)
        pts = np.column_stack([us, np.full(n, r)]) if frame.axis == 0 else np.column_stack([np.full(n, r), us])
        ok = np.concatenate([[False], problem.sdf.sample(pts) >= shrink + clearance, [False]])
        edges = np.flatnonzero(np.diff(ok.astype(int)))
        for s, e in zip(edges[::2], edges[1::2]):
            out.append((float(us[s]), float(us[e - 1])))
    return sorted((a, b) for a, b in out if b > a)


def _build_rows(problem: PlanningProblem, space: _Space, frame: _Frame, extent: tuple, spacing: float,
                settings: RasterSettings, coeffs: np.ndarray) -> tuple[list[list[_Segment]], float]:
    """Rows at cell centres of the region's cross extent (r_lo, r_hi, u_lo, u_hi); returns segments
    per row and the spacing used."""
    r_lo, r_hi, u_lo, u_hi = extent
    n_rows = max(1, int(round((r_hi - r_lo) / spacing)))
    s = (r_hi - r_lo) / n_rows
    h = float(np.clip(s / 2, 0.05, settings.profile_cell_mm))
    rows, index = [], 0
    min_len = max(0.5 * s, 2 * settings.clearance_mm)
    for j in range(n_rows):
        r = r_lo + (j + 0.5) * s
        segs = []
        for a, b in _row_intervals(space, problem, frame, r, 2 * space.reach, settings.clearance_mm,
                                   u_lo, u_hi, problem.sdf.cell_mm):
            if b - a < min_len:
                continue
            n = max(2, int(math.ceil((b - a) / h)) + 1)
            u = np.linspace(a, b, n)
            segs.append(_Segment(index, j, r, a, b, u, _target(problem, frame, u, r, coeffs)))
            index += 1
        rows.append(segs)
    return rows, s


# -------------------------------------------------------------------------------- motion profiles


def _stop_speed(remaining: float, A: float, dt: float) -> float:
    """Largest step speed v from which braking by A per step (v, v - A, ...) covers exactly `remaining`:
    with m steps to rest, dt (m v - A m (m - 1) / 2) = remaining for v in ((m - 1) A, m A], so m is the
    least integer with m (m + 1) / 2 >= remaining / (A dt)."""
    x = remaining / (A * dt)
    m = max(1, int(math.ceil((math.sqrt(1.0 + 8.0 * x) - 1.0) / 2.0 - 1e-12)))
    while m * (m + 1) / 2 < x:
        m += 1
    while m > 1 and (m - 1) * m / 2 >= x:
        m -= 1
    return (remaining / dt + A * m * (m - 1) / 2) / m


def _drive(length: float, smax: float, A: float, dt: float, lo0: float, hi0: float,
           env: list | None = None, h: float = 1.0) -> list[float]:
    """Step speeds covering `length` exactly from rest to rest: each within [prev - A, prev + A], the
    first within [lo0, hi0], at most smax and, with `env` (a speed cap sampled every h along the way),
    at most the cap anywhere the step travels."""
    speeds: list[float] = []
    u, prev = 0.0, None
    n_env = len(env) if env is not None else 0
    while length - u > 1e-9:
        remaining = length - u
        if prev is None:
            lo, hi = max(lo0, 0.0), hi0
        else:
            lo, hi = max(prev - A, 0.0), prev + A
        hi = min(hi, smax)
        if env is not None:
            i0 = int(u / h)
            i1 = min(n_env, int((u + hi * dt) / h) + 2)
            hi = min(hi, min(env[i0:i1]) if i1 > i0 else env[-1])
        v = min(hi, _stop_speed(remaining, A, dt))
        v = max(v, lo)
        if v * dt >= remaining:
            v = remaining / dt
        speeds.append(v)
        u += v * dt
        prev = v
    return speeds


def _first_step_bounds(prev_wheels: tuple[float, float], d: tuple[float, float], A_wheel: float
                       ) -> tuple[float, float]:
    """Scalar speed bounds for a move's first step, wheels = sigma * d, from the wheels held before."""
    lo, hi = 0.0, math.inf
    for w, di in zip(prev_wheels, d):
        if di > 0:
            lo, hi = max(lo, (w - A_wheel) / di), min(hi, (w + A_wheel) / di)
        elif di < 0:
            lo, hi = max(lo, (w + A_wheel) / di), min(hi, (w - A_wheel) / di)
    return lo, max(hi, 0.0)


# --------------------------------------------------------------------------------- one robot's run


class _Run:
    """Accumulates one robot's steps: centre poses, wheel commands, tool flags."""

    def __init__(self, pose: np.ndarray, problem: PlanningProblem):
        self.poses = [tuple(float(v) for v in pose)]
        self.wheels: list[tuple[float, float]] = []
        self.tool: list[bool] = []
        self.robot = problem.robot
        self.dt = problem.timestep_s
        self.rate = problem.rate_hz
        self.A = problem.robot.max_accel_mm_s2 * problem.timestep_s * (1 - 1e-9)   # float headroom
        self.vmax = problem.robot.max_wheel_speed_mm_s
        self.half_b = problem.robot.wheel_base_mm / 2

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.poses[-1]

    @property
    def last_wheels(self) -> tuple[float, float]:
        return self.wheels[-1] if self.wheels else (0.0, 0.0)

    @property
    def time_s(self) -> float:
        return len(self.wheels) * self.dt

    def rotate_to(self, heading: float) -> None:
        delta = math.remainder(heading - self.pose[2], 2 * math.pi)
        if abs(delta) < 1e-9:
            return
        sign = 1.0 if delta > 0 else -1.0
        d = (-sign * self.half_b, sign * self.half_b)
        lo, hi = _first_step_bounds(self.last_wheels, d, self.A)
        speeds = _drive(abs(delta), self.vmax / self.half_b, self.A / self.half_b, self.dt, lo, hi)
        x, y, th0 = self.pose
        turned = 0.0
        for w in speeds:
            turned += w * self.dt
            self.wheels.append((-sign * w * self.half_b, sign * w * self.half_b))
            self.tool.append(False)
            self.poses.append((x, y, th0 + sign * turned))
        self.poses[-1] = (x, y, th0 + delta)

    def straight(self, length: float, env: list | None = None, h: float = 1.0) -> list[float]:
        lo, hi = _first_step_bounds(self.last_wheels, (1.0, 1.0), self.A)
        speeds = _drive(length, self.vmax, self.A, self.dt, lo, hi, env, h)
        x0, y0, th = self.pose
        c, s = math.cos(th), math.sin(th)
        travelled = 0.0
        for v in speeds:
            travelled += v * self.dt
            self.wheels.append((v, v))
            self.tool.append(False)
            self.poses.append((x0 + c * travelled, y0 + s * travelled, th))
        return speeds

    def go_to(self, centre: np.ndarray) -> None:
        dx, dy = float(centre[0]) - self.pose[0], float(centre[1]) - self.pose[1]
        length = math.hypot(dx, dy)
        if length < 1e-9:
            return
        self.rotate_to(math.atan2(dy, dx))
        self.straight(length)
        self.poses[-1] = (float(centre[0]), float(centre[1]), self.pose[2])

    def dimple_counts(self, k0: int, n: int) -> np.ndarray:
        k = np.arange(k0, k0 + n + 1)
        edges = np.ceil(k * self.dt * self.rate - 1e-9)
        return np.diff(edges)


# ------------------------------------------------------------------------------------ the planner


@dataclass
class _Move:
    kind: str                     # 'path' (tool off, polyline of centres) or 'row'
    points: list | None = None
    segment: _Segment | None = None
    forward: bool = True


class _Planner:
    def __init__(self, problem: PlanningProblem, settings: RasterSettings):
        self.p = problem
        self.settings = settings
        self.space = _Space(problem, settings)
        sp = self.space
        if sp.region is not None:
            rows_region = sp.region.buffer(-2 * sp.reach, join_style="mitre") if sp.reach > 0 else sp.region
            shapely.prepare(rows_region)
            sp.rows_region = rows_region
        # rows along the longer side (fewer turns), unless that makes bands thinner than robots keep apart
        y0, y1, x0, x1 = self._bbox()
        thick = ((y1 - y0) / problem.n_robots, (x1 - x0) / problem.n_robots)   # band thickness per axis
        wide = 1.3 * problem.separation_mm
        if min(thick) >= wide or thick[0] == thick[1]:
            axis = 0 if (x1 - x0) >= (y1 - y0) else 1
        else:
            axis = int(np.argmax(thick))
        self.frame = _Frame(axis)
        robot = problem.robot
        self.vmax = robot.max_wheel_speed_mm_s
        self.acc = robot.max_accel_mm_s2
        self.dt = problem.timestep_s
        self.rate = problem.rate_hz
        self.offset = np.array(robot.tool_offset_mm)
        self.coeffs = region_target(problem, *self._mask()) if settings.fit_target else problem.phi_k

    def _mask(self) -> tuple[np.ndarray, tuple[float, float, float, float]]:
        """Where rows run, on a cell-centred grid of square cells, TARGET_CELLS along the longer side of
        the region's bounding box (small matrices: the fit stays fast on a busy machine)."""
        y0, y1, x0, x1 = self._bbox()
        cell = max(x1 - x0, y1 - y0) / TARGET_CELLS
        nx, ny = max(1, int(math.ceil((x1 - x0) / cell))), max(1, int(math.ceil((y1 - y0) / cell)))
        box = (x0, y0, x0 + nx * cell, y0 + ny * cell)
        if self.space.region is not None:
            return rasterize(self.space.rows_region, x0, y0, cell, nx, ny).astype(float), box
        gx, gy = np.meshgrid(x0 + (np.arange(nx) + 0.5) * cell, y0 + (np.arange(ny) + 0.5) * cell)
        d = self.p.sdf.sample(np.column_stack([gx.ravel(), gy.ravel()])).reshape(ny, nx)
        return (d >= 2 * self.space.reach).astype(float), box

    def _bbox(self) -> tuple[float, float, float, float]:
        """Region bounds (x0, x1, y0, y1) as (r_lo, r_hi, u_lo, u_hi) for rows along x."""
        sp = self.space
        if sp.region is not None:
            x0, y0, x1, y1 = sp.region.bounds
        else:
            inside = self.p.sdf.values > 0
            if not inside.any():
                raise PlanningError("raster: the effective tool region is empty")
            gx, gy = self.p.sdf.grid_x(), self.p.sdf.grid_y()
            cols, rows = np.flatnonzero(inside.any(axis=0)), np.flatnonzero(inside.any(axis=1))
            c = self.p.sdf.cell_mm / 2
            x0, x1, y0, y1 = gx[cols[0]] - c, gx[cols[-1]] + c, gy[rows[0]] - c, gy[rows[-1]] + c
        return y0, y1, x0, x1

    def _extent(self, frame: _Frame) -> tuple[float, float, float, float]:
        y0, y1, x0, x1 = self._bbox()
        shrink = 2 * self.space.reach
        if frame.axis == 0:
            return y0 + shrink, y1 - shrink, x0, x1
        return x0 + shrink, x1 - shrink, y0, y1

    # -- geometry of moves
    def centre_for(self, tool_xy: np.ndarray, heading: float) -> np.ndarray:
        c, s = math.cos(heading), math.sin(heading)
        ox, oy = self.offset
        return tool_xy - np.array([c * ox - s * oy, s * ox + c * oy])

    def seg_end(self, seg: _Segment, forward: bool, entry: bool) -> np.ndarray:
        """Centre position at a segment's entry or exit for the given travel direction."""
        at_a = (forward and entry) or (not forward and not entry)
        tool = self.frame.xy(seg.u_a if at_a else seg.u_b, seg.r)
        return self.centre_for(tool, self.frame.heading(forward))

    # -- time model
    def row_time(self, q: np.ndarray, h: float, lam: float, s: float) -> float:
        return float(h * np.sum(np.maximum(1.0 / self.vmax, lam * s * q / self.rate)))

    def choose_spacing(self) -> tuple[list[list[_Segment]], float, float]:
        """Rows at the isotropic pitch, widened while gating would waste more than allowed."""
        p = self.p
        area = self.space.region.area if self.space.region is not None else \
            float((p.sdf.values > 0).sum()) * p.sdf.cell_mm ** 2
        if area <= 0:
            raise PlanningError("raster: the effective tool region is empty")
        budget_s = p.n_robots * p.duration_s
        pitch = math.sqrt(area / max(budget_s * self.rate * 0.85, 1.0))
        cross = p.height_mm if self.frame.axis == 0 else p.width_mm
        widest = max(pitch, 0.175 * cross / p.basis.K)
        best = None
        s = pitch
        while True:
            rows, s_used = _build_rows(p, self.space, self.frame, self._extent(self.frame), s, self.settings,
                                         self.coeffs)
            segs = [g for row in rows for g in row]
            if not segs:
                raise PlanningError("raster: no row of the lawnmower fits in the effective tool region")
            q = np.concatenate([g.q for g in segs])
            h = np.concatenate([np.diff(g.u) for g in segs]).mean()
            overhead = len(segs) * self.turn_estimate(s_used) + p.n_robots * 5.0
            lam, eff = self.scale_for(q, h, s_used, budget_s - overhead)
            if lam is not None and (best is None or eff > best[3] + 1e-3):
                best = (rows, s_used, lam, eff)
            if lam is not None and (eff >= self.settings.min_efficiency or s >= widest):
                break
            if lam is None and len(rows) <= 1:
                break
            # wider rows: to waste less time gated off, or (past `widest`) to fit in the duration at all
            s = min(widest, s * 1.25) if lam is not None or s < widest else s * 1.25
        if best is None:
            raise PlanningError(f"raster: the rows cannot be covered in {p.duration_s:g} s even at full speed")
        return best[0], best[1], best[2]

    def scale_for(self, q: np.ndarray, h: float, s: float, time_s: float) -> tuple[float | None, float]:
        """lam with the rows' continuous time equal to time_s, and the share of row time depositing."""
        t_min = self.row_time(q, h, 0.0, s)
        if time_s <= t_min:
            return None, 0.0
        lo, hi = 0.0, 1.0
        while self.row_time(q, h, hi, s) < time_s:
            hi *= 2
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if self.row_time(q, h, mid, s) < time_s:
                lo = mid
            else:
                hi = mid
        deposit_s = lo * s * float(h * q.sum()) / self.rate
        return lo, deposit_s / time_s

    def turn_estimate(self, s: float) -> float:
        run = _Run(np.array([0.0, 0.0, 0.0]), self.p)
        run.rotate_to(math.pi / 2)
        run.straight(s)
        run.rotate_to(math.pi)
        return run.time_s + 2 * self.dt

    # -- bands
    def bands(self, rows: list[list[_Segment]], lam: float, s: float, starts: np.ndarray
              ) -> tuple[list[list[int]], int, np.ndarray]:
        """Contiguous row ranges per robot with equal estimated time (robots ordered across the rows),
        the sweep direction (+1 up the rows, -1 down) and the robot order."""
        turn = self.turn_estimate(s)
        work = np.array([sum(self.row_time(g.q, float(np.diff(g.u).mean()), lam, s) + turn for g in row)
                         for row in rows])
        cross = starts[:, 1] if self.frame.axis == 0 else starts[:, 0]
        along = starts[:, 0] if self.frame.axis == 0 else starts[:, 1]
        order = np.lexsort((np.arange(len(starts)), along, cross))
        r_rows = np.array([self._extent(self.frame)[0] + (j + 0.5) * s for j in range(len(rows))])
        best = None
        for direction in (1, -1):
            split = self.split(work, [0.0] * len(order))
            approach = [abs(cross[order[k]] - r_rows[band[0] if direction == 1 else band[-1]])
                        / (0.5 * self.vmax) + 3.0 if band else 0.0 for k, band in enumerate(split)]
            split = self.split(work, approach)
            cost = sum(approach)
            if best is None or cost < best[0] - 1e-9:
                best = (cost, split, direction)
        _, split, direction = best
        return [band[::direction] for band in split], direction, order

    @staticmethod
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

    # -- ordering within a band
    def order(self, band: list[int], direction: int, rows: list[list[_Segment]], start_centre: np.ndarray,
              s: float) -> tuple[list[_Move], int]:
        """Lawnmower through the band's segments; transits where the sweep cannot continue in a line.
        Returns the moves and how many segments could not be reached."""
        if not band:
            return [], 0
        in_band = set(band)
        unvisited = {g.index: g for j in band for g in rows[j]}
        by_row = {j: rows[j] for j in band}
        moves: list[_Move] = []
        cur = np.asarray(start_centre, float)
        cur_seg, cur_fwd = None, True
        step = direction
        dropped = 0
        first_row = next((j for j in band if rows[j]), None)
        while unvisited:
            nxt = None
            if cur_seg is not None:
                for d in (step, -step):
                    j = cur_seg.row + d
                    if j not in in_band:
                        continue
                    exit_u = cur_seg.u_b if cur_fwd else cur_seg.u_a
                    fwd = not cur_fwd
                    best = None
                    for g in by_row[j]:
                        if g.index not in unvisited:
                            continue
                        entry_u = g.u_a if fwd else g.u_b
                        overlap = min(g.u_b, cur_seg.u_b) - max(g.u_a, cur_seg.u_a)
                        if overlap <= 0 or abs(entry_u - exit_u) > 0.5 * g.length + 2 * s:
                            continue
                        if best is None or abs(entry_u - exit_u) < best[0]:
                            best = (abs(entry_u - exit_u), g)
                    if best is not None:
                        entry = self.seg_end(best[1], fwd, True)
                        link = self.link(cur, entry)
                        if link is not None:
                            nxt = (best[1], fwd)
                            step = d
                            moves.append(_Move("path", points=link))
                            break
            if nxt is None:
                candidates = [g for g in unvisited.values() if cur_seg is not None or g.row == first_row] \
                    or list(unvisited.values())
                found = self.transit(cur, candidates)
                if found is None and cur_seg is None:
                    found = self.transit(cur, list(unvisited.values()))
                if found is None:
                    dropped += len(unvisited)
                    break
                g, fwd, points = found
                moves.append(_Move("path", points=points))
                nxt = (g, fwd)
                # keep sweeping the way that has an unvisited neighbour row
                for d in (step, -step):
                    if any(o.index in unvisited and o is not g for o in by_row.get(g.row + d, [])):
                        step = d
                        break
            g, fwd = nxt
            moves.append(_Move("row", segment=g, forward=fwd))
            del unvisited[g.index]
            cur_seg, cur_fwd = g, fwd
            cur = self.seg_end(g, fwd, False)
        return moves, dropped

    def link(self, a: np.ndarray, b: np.ndarray) -> list[np.ndarray] | None:
        """A clear connection between neighbouring rows' ends: straight, or an L along one row and
        across (around the corner of a hole or a concave edge); None if neither is clear."""
        sp = self.space
        if sp.clear(a, b, sp.reach):
            return [a, b]
        ax = self.frame.axis
        for corner in (np.where(np.arange(2) == ax, b, a), np.where(np.arange(2) == ax, a, b)):
            if sp.clear(a, corner, sp.reach) and sp.clear(corner, b, sp.reach):
                return [a, corner, b]
        return None

    def components(self, rows: list[list[_Segment]], starts_tool: np.ndarray
                   ) -> tuple[list[tuple[np.ndarray, list[list[_Segment]]]], int]:
        """Split the work by connected part of the row region (a tool path cannot leave its part):
        per part, the robots starting in it (nearest part if on none) and its segments; returns the
        groups and the number of segments in parts no robot starts in."""
        n = len(starts_tool)
        region = getattr(self.space, "rows_region", None)
        parts = list(getattr(region, "geoms", [])) if region is not None else []
        if len(parts) < 2:
            return [(np.arange(n), rows)], 0
        starts = shapely.points(starts_tool)
        home = np.array([int(np.argmin([part.distance(pt) for part in parts])) for pt in starts])

        def part_of(g: _Segment) -> int:
            mid = shapely.points(self.frame.xy(0.5 * (g.u_a + g.u_b), g.r))
            return int(np.argmin([part.distance(mid) for part in parts]))

        label = {g.index: part_of(g) for row in rows for g in row}
        groups, dropped = [], 0
        for c in range(len(parts)):
            rows_c = [[g for g in row if label[g.index] == c] for row in rows]
            ids = np.flatnonzero(home == c)
            if len(ids):
                groups.append((ids, rows_c))
            else:
                dropped += sum(len(r) for r in rows_c)
        return groups, dropped

    def transit(self, cur: np.ndarray, candidates: list[_Segment]):
        """Nearest (by path in the region) entry among the candidates' ends, and the path to it."""
        sp = self.space
        ends = []
        for g in candidates:
            for fwd in (True, False):
                ends.append((g, fwd, self.seg_end(g, fwd, True)))
        # a straight clear line to the nearest end needs no grid
        d_line = [float(np.hypot(*(e - cur))) for _, _, e in ends]
        source = sp.attach(cur)
        if source is None:
            for k in np.argsort(d_line, kind="stable"):
                if sp.clear(cur, ends[k][2], sp.reach):
                    return ends[k][0], ends[k][1], [cur, ends[k][2]]
            return None
        dist, pred = sp.shortest(source)
        src_xy = sp.node_xy(source)
        best = None
        for k, (g, fwd, e) in enumerate(ends):
            if best is not None and d_line[k] >= best[0]:
                continue
            if sp.clear(cur, e, sp.reach):
                cost, via = d_line[k], None
            else:
                node = self.attach_cached(e, g, fwd)
                if node is None or not np.isfinite(dist[node]):
                    continue
                cost = float(np.hypot(*(src_xy - cur))) + dist[node] + float(np.hypot(*(sp.node_xy(node) - e)))
                via = node
            if best is None or cost < best[0] - 1e-9:
                best = (cost, k, via)
        if best is None:
            return None
        _, k, via = best
        g, fwd, e = ends[k]
        points = [cur, e] if via is None else sp.path(cur, e, pred, via)
        return g, fwd, points

    def attach_cached(self, point, g, fwd):
        key = (g.index, fwd)
        if key not in self._attach:
            self._attach[key] = self.space.attach(point)
        return self._attach[key]

    # -- execution
    def execute(self, moves: list[_Move], start_pose: np.ndarray, lam: float, s: float) -> _Run:
        """Run the moves; `run.row_s` is the time per row (its segments and the moves leading to them),
        `run.approach_s` the time to reach the first segment."""
        run = _Run(start_pose, self.p)
        run.row_s, run.approach_s = {}, 0.0
        mark = 0
        for move in moves:
            if move.kind == "path":
                for point in move.points[1:]:
                    run.go_to(point)
            else:
                if not run.row_s and run.approach_s == 0.0:
                    run.approach_s, mark = run.time_s, len(run.wheels)
                self.drive_row(run, move.segment, move.forward, lam, s)
                row = move.segment.row
                run.row_s[row] = run.row_s.get(row, 0.0) + (len(run.wheels) - mark) * self.dt
                mark = len(run.wheels)
        return run

    def drive_row(self, run: _Run, g: _Segment, forward: bool, lam: float, s: float) -> None:
        heading = self.frame.heading(forward)
        run.rotate_to(heading)
        q = g.q if forward else g.q[::-1]
        h = g.length / (len(g.u) - 1)
        wanted_per_mm = lam * s * q                     # dimples per mm of row
        with np.errstate(divide="ignore"):
            v_des = np.where(wanted_per_mm > 0, self.rate / np.maximum(wanted_per_mm, 1e-300), np.inf)
        v_des = np.minimum(v_des, self.vmax)
        # backward envelope: w(m)^2 = min_{m' >= m} v_des(m')^2 + 2 a_eff h (m' - m)
        a_eff = self.settings.brake_fraction * self.acc
        m = np.arange(len(v_des))
        z = v_des ** 2 + 2 * a_eff * h * m
        env = np.sqrt(np.maximum(np.minimum.accumulate(z[::-1])[::-1] - 2 * a_eff * h * m, 0.0))
        k0 = len(run.wheels)
        speeds = run.straight(g.length, env.tolist(), h)
        if not speeds:
            return
        # dimples wanted per step: integral of wanted_per_mm over the step's travel (trapezoid cumulative)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (wanted_per_mm[1:] + wanted_per_mm[:-1]) * h)])
        xi = np.concatenate([[0.0], np.cumsum(np.array(speeds) * self.dt)])
        wanted = np.diff(np.interp(xi, m * h, cum))
        counts = run.dimple_counts(k0, len(speeds))
        acc = 0.0
        for i, (want, n) in enumerate(zip(wanted.tolist(), counts.tolist())):
            acc += want
            on = True
            if n > 0:
                on = acc >= 0.5 * n
                if on:
                    acc -= n
            run.tool[k0 + i] = on

    # -- whole problem
    def solve(self, progress=None, output: PlanOutput | None = None) -> PlanResult:
        started = time.perf_counter()
        p = self.p
        check_start(p, 0.0)
        self._attach = {}
        rows, s, lam0 = self.choose_spacing()
        starts_tool = tool_point(p.start_poses, p.robot.tool_offset_mm)
        groups, dropped = self.components(rows, starts_tool)
        # per connected part of the region: its robots, their rows, bands and sweep direction
        plans, plan_robot, plan_group, lost = [], [], [], []
        for gi, (ids, rows_c) in enumerate(groups):
            split, direction, order = self.bands(rows_c, lam0, s, starts_tool[ids])
            groups[gi] = (ids[order], rows_c, split, direction)
            for k, band in enumerate(split):
                moves, n_lost = self.order(band, direction, rows_c, p.start_poses[ids[order][k]][:2], s)
                plans.append(moves)
                plan_robot.append(int(ids[order][k]))
                plan_group.append(gi)
                lost.append(n_lost)
        steps = p.steps
        # lam: largest value with every robot done within the duration (secant in log lam, then bisection)
        evaluations = 0

        def runs_for(lam):
            nonlocal evaluations
            evaluations += 1
            out = [self.execute(plans[k], p.start_poses[plan_robot[k]], lam, s) for k in range(len(plans))]
            return out, max(len(r.wheels) for r in out)

        lam = lam0
        good, bad = None, None
        history = []
        rebalanced = p.n_robots == 1
        for _ in range(self.settings.time_iterations):
            runs, used = runs_for(lam)
            if not rebalanced:
                # re-split the bands on the measured times of rows and approaches, once
                rebalanced = True
                changed = False
                for gi, (ids, rows_c, split, direction) in enumerate(groups):
                    mine = [k for k in range(len(plans)) if plan_group[k] == gi]
                    work = np.zeros(len(rows_c))
                    for k in mine:
                        for j, t in runs[k].row_s.items():
                            work[j] = t
                    fixed = [runs[k].approach_s for k in mine]
                    new_split = [band[::direction] for band in self.split(work, fixed)]
                    if new_split != split:
                        changed = True
                        groups[gi] = (ids, rows_c, new_split, direction)
                        for k, band in zip(mine, new_split):
                            plans[k], lost[k] = self.order(band, direction, rows_c,
                                                           p.start_poses[plan_robot[k]][:2], s)
                if changed:
                    runs, used = runs_for(lam)
            history.append((lam, used))
            if used <= steps:
                if good is None or lam > good[0]:
                    good = (lam, runs)
                if used >= steps - max(2, 0.002 * steps):
                    break
            else:
                bad = lam if bad is None else min(bad, lam)
            # next guess: secant on (log lam, steps used) through the two latest points, bracketed
            if len(history) >= 2 and history[-1][1] != history[-2][1]:
                (l1, t1), (l2, t2) = history[-2], history[-1]
                x = math.log(l2) + (steps - 0.5 * max(2, 0.002 * steps) - t2) * \
                    (math.log(l2) - math.log(l1)) / (t2 - t1)
                nxt = math.exp(x)
            else:
                nxt = lam * (steps / max(used, 1)) ** 1.5
            lo_b = good[0] if good else 0.0
            if bad is not None and not (lo_b < nxt < bad):
                nxt = 0.5 * (lo_b + bad) if good else bad * 0.7
            elif nxt <= lo_b:
                nxt = lo_b * 1.05
            lam = nxt
        while good is None:
            lam *= 0.6
            runs, used = runs_for(lam)
            if used <= steps:
                good = (lam, runs)
            if lam < 1e-12:
                raise PlanningError("raster: the lawnmower path does not fit in the duration")
        lam, runs = good
        trajectories = []
        by_robot = [None] * p.n_robots
        for k, run in enumerate(runs):
            by_robot[plan_robot[k]] = run
        for i in range(p.n_robots):
            run = by_robot[i] if by_robot[i] is not None else _Run(p.start_poses[i], p)
            trajectories.append(self.finish(run, steps))
            if progress is not None:
                progress(p.duration_s * (i + 1) / p.n_robots, p.duration_s, float("nan"))
        self.check(trajectories)
        self.info = {"spacing_mm": s, "rows": len(rows), "lam": lam, "dropped_segments": dropped + sum(lost),
                     "axis": self.frame.axis, "evaluations": evaluations,
                     "finish_s": [len(r.wheels) * p.timestep_s for r in runs]}
        stats = SolverStats(solves=evaluations, failures=0, wall_s=time.perf_counter() - started)
        return trajectory_result(p, trajectories, METHOD, stats, output)

    def finish(self, run: _Run, steps: int):
        """Pad with rest to the duration and build the records."""
        wheels = list(run.wheels[:steps]) + [(0.0, 0.0)] * max(0, steps - len(run.wheels))
        tool = list(run.tool[:steps]) + [False] * max(0, steps - len(run.tool))
        poses = run.poses[:steps + 1]
        poses = [tuple(p) for p in poses] + [tuple(poses[-1])] * (steps + 1 - len(poses))
        return make_trajectory(self.dt, np.array(poses), np.array(wheels), np.array(tool + [False]),
                               self.rate, self.p.robot)

    def check(self, trajectories) -> None:
        """Every record and the tool path densely between records inside the region."""
        sp = self.space
        for i, tr in enumerate(trajectories):
            pts = dense_tool_path(tr, self.p, self.settings.check_spacing_mm)
            d = sp.distance(pts, 0.0)
            if np.any(d < -1e-6):
                k = int(np.argmin(d))
                raise PlanningError(f"raster: internal error, robot {i}'s tool path leaves the region at "
                                    f"({pts[k, 0]:.2f}, {pts[k, 1]:.2f}) mm (distance {d[k]:.3f} mm)")


def dense_tool_path(trajectory, problem: PlanningProblem, spacing_mm: float = 0.25) -> np.ndarray:
    """Tool points on the executed arcs, at most `spacing_mm` apart along each step (records included)."""
    robot = problem.robot
    dt = problem.timestep_s
    wheels = wheel_speeds(trajectory, robot)[:-1]
    length = tool_step_length_mm(wheels, dt, robot)
    n = np.maximum(1, np.ceil(length / spacing_mm).astype(int))
    step = np.repeat(np.arange(len(wheels)), n)
    frac = (np.arange(len(step)) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    poses = step_pose(trajectory.pose[step], wheels[step] * (frac * dt)[:, None], 1.0, robot.wheel_base_mm)
    return np.concatenate([tool_point(poses, robot.tool_offset_mm), trajectory.tool_xy])


def plan(problem: PlanningProblem, progress=None, settings: RasterSettings = RasterSettings(),
         output: PlanOutput | None = None) -> PlanResult:
    """The raster (lawnmower) plan of the problem: method name 'raster'; records go to `output`."""
    return _Planner(problem, settings).solve(progress, output)
