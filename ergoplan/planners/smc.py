"""Spectral multiscale coverage (Mathew & Mezic 2011) on the differential drive, with a safety filter.

The feedback law: each robot moves its tool point against

    B = sum_k Lambda_k (c_k - phi_k) grad F_k(p)

where c_k are the known time-average coefficients: the collective history of all robots with
`communication='full'` (coefficient sharing), the robot's own with `'none'`. The unicycle cannot move
along -B at once, so at each step the robot picks, among a grid of wheel-speed commands reachable
within the acceleration limit, the one whose next tool point descends B the most.

Safety filter: a command is admissible only if its step keeps the tool's exact arc inside the
region, keeps the body on the workpiece, AND braking to a stop right after it keeps all of that too,
with the discrete CBF h(p+) >= (1 - gamma) h(p) on every step of the sequence. An arc is inside if the
tool's true distance to the boundary is at least half the arc's length at both ends, or, with the exact
region, if its chord starts inside and keeps farther from the boundary than the arc's sagitta (the two
stages of planners/arc_inside.py). The bound alone rejects every step longer than twice the distance, in any
direction, so a tool that had braked near the edge could not move away from it; the exact test lets it.
Braking from the previous command is always among the candidates, and it is admissible by induction
(it continues the brake sequence checked one step earlier), so a safe command always exists: the
tool's path never leaves the region.

Speed (a step is a few hundred tiny numpy operations, so their count is what costs): the filter works out
every candidate's brake path in one batch, and decides its tests from bounds on the exact distances,
certified to within eps (far above double rounding): for a convex region the half-plane distance, else
plain-numpy distances to the boundary's segments with the side known along the path, shapely's inside
test only after the path nears the boundary. A row whose test a bound cannot settle (a distance within
eps of a threshold) gets the exact distances; the chord test runs as before. The decisions, and so the
plans, are the same bits as deciding every row from the exact distances.
"""

from __future__ import annotations

import time

import numpy as np
import shapely

from ..ergodic import ergodic_metric
from ..region import region_rings
from .arc_inside import arc_sagitta_mm, chords_clear, ends_have_room
from .base import (PlanningProblem, PlanResult, Progress, SafetyChecker, SolverStats, brake_step, check_start,
                   make_trajectory)
from .kinematics import (arc_displacement, body_speeds, tool_arc_length_mm, tool_point, tool_step_length_mm,
                         tool_xy, unicycle_speeds)
from .output import PlanOutput, trajectory_result

METHOD = "smc"
GAMMA = 0.3
GRID = 7               # candidate values per wheel within the reachable acceleration box
# Short straight steps (mm/s) besides the grid, whose shortest straight step from rest is a_dt dt / 3
# (2.7 mm for the jobs' robots): the CBF lets the tool's distance to the edge shrink by at most GAMMA
# per step, so near the edge only steps of a fraction of a millimetre may head towards it.
CREEP_MM_S = (0.5, 2.0, 6.0)
SEGMENT_SCAN = 64     # boundary segments measured against every tool point; beyond, only those near the robots


def _descent_direction(points: np.ndarray, cx: np.ndarray, cy: np.ndarray, weights: np.ndarray, ax: np.ndarray,
                       ay: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B's components bx, by (n,) at points (n, 2), given their axis cosines cx, cy (n, K) and the axes'
    wave numbers ax, ay (K,) = k pi / W, k pi / H, for per-robot weights (n, K, K) = Lambda (c - phi) / h_k."""
    sx = -np.sin(points[:, 0, None] * ax) * ax
    sy = -np.sin(points[:, 1, None] * ay) * ay
    return np.einsum("na,nab,nb->n", sx, weights, cy), np.einsum("na,nab,nb->n", cx, weights, sy)


def _axis_cosines(values_mm: np.ndarray, K: int, length_mm: np.ndarray) -> np.ndarray:
    """ergodic.axis_cosines (n, K), the same numbers in the same memory layout, with its Chebyshev
    recurrence in Python floats: for the planner's few values a step, much faster than K tiny numpy
    operations."""
    first = np.cos(values_mm * (np.pi / length_mm)).tolist()
    table = []
    for c1 in first:
        twice, a0, a1 = 2.0 * c1, 1.0, c1
        column = [1.0, c1]
        for _ in range(2, K):
            a0, a1 = a1, twice * a1 - a0
            column.append(a1)
        table.append(column[:K])
    return np.ascontiguousarray(np.array(table).T).T


def _grid_axis(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """GRID values from lo to hi (N, 2) per robot and wheel, (N, GRID, 2): np.linspace's arithmetic on
    each wheel column (including its fallback, column-wide, when a step is zero) without its
    per-call overhead."""
    step = (hi - lo) / (GRID - 1)
    if np.any(step == 0):
        y = np.where(np.any(step == 0, axis=0), (_GRID_STEPS / (GRID - 1)) * (hi - lo), _GRID_STEPS * step) + lo
    else:
        y = _GRID_STEPS * step + lo
    y[-1] = hi
    return y.transpose(1, 0, 2)


_GRID_STEPS = np.arange(GRID, dtype=float)[:, None, None]
_GRID_LEFT, _GRID_RIGHT = np.repeat(np.arange(GRID), GRID), np.tile(np.arange(GRID), GRID)    # 'ij' order
_CREEP = np.array([[s, s] for s in CREEP_MM_S] + [[-s, -s] for s in CREEP_MM_S])


def _candidates(u_prev: np.ndarray, a_dt: float, vmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's candidates (M, 2) and the robot owning each row (M,), robot by robot: braking first
    (the guaranteed fallback), then a grid over the reachable wheel-speed box within +-vmax (vmax
    shrinks to a stop at the end of the run; braking always stays within it), then the creeping steps
    that lie in the box. u_prev: (N, 2)."""
    N, G2 = len(u_prev), GRID * GRID
    lo = np.minimum(np.maximum(u_prev - a_dt, -vmax), vmax)
    hi = np.maximum(np.minimum(u_prev + a_dt, vmax), -vmax)
    axis = _grid_axis(lo, hi)
    every = np.empty((N, 1 + G2 + len(_CREEP), 2))
    every[:, 0] = brake_step(u_prev, a_dt)
    every[:, 1:1 + G2, 0] = axis[:, _GRID_LEFT, 0]
    every[:, 1:1 + G2, 1] = axis[:, _GRID_RIGHT, 1]
    every[:, 1 + G2:] = _CREEP
    keep = np.ones(every.shape[:2], dtype=bool)
    in_box = (_CREEP >= lo[:, None] - 1e-12) & (_CREEP <= hi[:, None] + 1e-12)
    np.logical_and(in_box[..., 0], in_box[..., 1], out=keep[:, 1 + G2:])
    return every[keep], np.nonzero(keep)[0]


def _half_planes(region) -> np.ndarray | None:
    """For a convex polygon without holes, its edges' inward unit normals and offsets (G, 3) [nx, ny, c]:
    inside it, the distance to the boundary is min(n . p - c) exactly; else None."""
    if region.geom_type != "Polygon" or len(region.interiors) > 0:
        return None
    ring = np.asarray(shapely.geometry.polygon.orient(region, 1.0).exterior.coords)[:-1]
    edges = np.roll(ring, -1, axis=0) - ring
    edges_ok = np.einsum("gi,gi->g", edges, edges) > 0
    ring, edges = ring[edges_ok], edges[edges_ok]
    turns = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    if len(ring) < 3 or np.any(turns < 0):
        return None
    normals = np.column_stack([-edges[:, 1], edges[:, 0]]) / np.hypot(edges[:, 0], edges[:, 1])[:, None]
    return np.column_stack([normals, np.einsum("gi,gi->g", normals, ring)])


def _boundary_segments(region) -> tuple[np.ndarray, np.ndarray]:
    """Starts (G, 2) and vectors (G, 2) of the region boundary's segments of non-zero length."""
    rings = [points for _, points in region_rings(region)]
    starts = np.concatenate(rings)
    vectors = np.concatenate([np.roll(points, -1, axis=0) - points for points in rings])
    keep = np.einsum("gi,gi->g", vectors, vectors) > 0
    return starts[keep], vectors[keep]


def _segment_distances(px: np.ndarray, py: np.ndarray, starts: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Distances (n, G) of points px, py (n,) to segments starts + [0, 1] vectors (G, 2), in plain numpy:
    within a few units in the last place of the coordinates of GEOS's values."""
    dx = px[:, None] - starts[:, 0]
    dy = py[:, None] - starts[:, 1]
    ex, ey = vectors[:, 0], vectors[:, 1]
    t = np.clip((dx * ex + dy * ey) / (ex * ex + ey * ey), 0.0, 1.0)
    dx -= t * ex
    dy -= t * ey
    return np.sqrt(dx * dx + dy * dy)


def _unsigned_distance(px: np.ndarray, py: np.ndarray, starts: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Distance (n,) of points px, py (n,) to the nearest of the segments (_segment_distances)."""
    return np.minimum.reduce(_segment_distances(px, py, starts, vectors), axis=1)


def _arc_decisions(lo: np.ndarray, hi: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The filter's tool test from bounds lo <= d <= hi on the distances (n, S+2) along each path with
    half arc lengths half (n, S+1): rows surely rejected (n,), rows admitted if their chord tests pass
    (n,), and those chord tests (n, S+1). With lo = hi = d every row is one or the other, as the exact
    test decides: an arc is inside if d >= half at both ends, or else if it starts at d >= 0 and its
    chord clears the boundary by its sagitta, and the CBF must hold on every step."""
    a_yes = ends_have_room(lo[:, :-1], lo[:, 1:], half)
    cbf_yes = np.logical_and.reduce(lo[:, 1:] >= (1 - GAMMA) * hi[:, :-1] - 1e-9, axis=1)
    if a_yes.all() and cbf_yes.all():
        return np.zeros(len(lo), dtype=bool), cbf_yes, np.zeros(half.shape, dtype=bool)
    a_no = ~ends_have_room(hi[:, :-1], hi[:, 1:], half)
    cbf_no = np.logical_or.reduce(hi[:, 1:] < (1 - GAMMA) * lo[:, :-1] - 1e-9, axis=1)
    chord = a_no & (lo[:, :-1] >= 0) & cbf_yes[:, None]
    rejected = cbf_no | np.logical_or.reduce(a_no & (hi[:, :-1] < 0), axis=1)
    pending = ~rejected & cbf_yes & np.logical_and.reduce(a_yes | chord, axis=1)
    return rejected, pending, chord & pending[:, None]


class _Filter:
    """Admissibility of one-step commands followed by braking."""

    def __init__(self, problem: PlanningProblem, checker: SafetyChecker):
        self.p, self.c = problem, checker
        self.brake_steps = int(np.ceil(problem.robot.max_wheel_speed_mm_s / checker.a_dt)) + 1
        self.centre_lo, self.centre_hi = checker.lo - 1e-9, checker.hi + 1e-9
        # bound on how far two double-precision distance computations (GEOS's, _unsigned_distance) can
        # disagree: a thousand times their rounding error on coordinates up to the workpiece's size
        self.eps = 1e-9 * max(1.0, problem.width_mm, problem.height_mm)
        self.segments = self.planes = None
        if checker.boundary is not None:
            self.planes = _half_planes(checker.region)
            if self.planes is None:
                self.segments = _boundary_segments(checker.region)

    def admissible(self, poses: np.ndarray, cands: np.ndarray, tool_on: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """For candidate commands (m, 2) from poses (m, 3) with tool flags (m,): admissible or not, the pose
        (m, 3) each one reaches and, where admissible, its tool point (x (m,), y (m,)). A tool-on pose has
        its tool in the region (every admitted step ends there)."""
        seq = self._brake_sequences(cands)
        xy, th, v, w = self._paths(poses, seq)
        x, y = xy
        centres = (xy[:, :, 1:] >= self.centre_lo) & (xy[:, :, 1:] <= self.centre_hi[:, None, None])
        ok = np.logical_and.reduce(centres, axis=(0, 2))
        nxt = np.empty((len(cands), 3))
        nxt[:, 0], nxt[:, 1], nxt[:, 2] = x[:, 1], y[:, 1], th[:, 1]
        tx, ty, half = self._tool_paths(x, y, th, v, w)
        test = tool_on & ok       # a row the body test rejects needs no tool test
        if test.all():
            ok = self._tool_paths_inside(tx, ty, seq, half)
        elif test.any():
            ok[test] = self._tool_paths_inside(tx[test], ty[test], seq[test], half[test])
        return ok, nxt, (tx[:, 1], ty[:, 1])

    def _brake_sequences(self, cands: np.ndarray) -> np.ndarray:
        """Each candidate (m, 2) followed by braking to a stop, (m, S+1, 2): brake_step's numbers, but for
        the sign of some zeros (the sign of a braked wheel is kept once it reaches zero; no position,
        length or test changes with it)."""
        seq = np.empty((len(cands), self.brake_steps + 1, 2))
        seq[:, 0] = cands
        size = np.abs(cands)
        for s in range(1, self.brake_steps + 1):
            size = np.maximum(size - self.c.a_dt, 0.0)
            np.copysign(size, cands, out=seq[:, s])
        return seq

    def _paths(self, poses: np.ndarray, seq: np.ndarray) -> tuple[np.ndarray, ...]:
        """x, y (2, m, S+2) and heading (m, S+2) along wheel sequences (m, S+1, 2) from poses (m, 3), and
        the body speeds v, w (m, S+1): step_pose's arithmetic for all steps at once, headings and
        positions summed in step order."""
        dt = self.p.timestep_s
        v, w = unicycle_speeds(seq[..., 0], seq[..., 1], self.p.robot.wheel_base_mm)
        m, P = len(poses), seq.shape[1] + 1
        th, xy = np.empty((m, P)), np.empty((2, m, P))
        th[:, 0], th[:, 1:] = poses[:, 2], w * dt
        np.add.accumulate(th, axis=1, out=th)
        # the arcs from the headings before each step (the turn is summed in step order above)
        xy[0, :, 1:], xy[1, :, 1:], _ = arc_displacement(th[:, :-1], v, w, dt)
        xy[:, :, 0] = poses[:, :2].T
        np.add.accumulate(xy, axis=2, out=xy)
        return xy, th, v, w

    def _tool_paths(self, x, y, th, v, w) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool points x, y (m, S+2) along the paths and half of each step's tool arc length (m, S+1)."""
        offset = self.p.robot.tool_offset_mm
        return (*tool_xy(x, y, th, offset), 0.5 * tool_arc_length_mm(v, w, self.p.timestep_s, offset))

    def _tool_paths_inside(self, tx, ty, seq, half) -> np.ndarray:
        """Whether each tool path (n, S+2) passes the arc and CBF tests: decided from certified distance
        bounds where they suffice, from the exact distances for the few rows they leave open."""
        if self.c.boundary is None:
            d = self.c.distance(np.stack([tx, ty], axis=-1).reshape(-1, 2)).reshape(tx.shape)
            return self._decide(tx, ty, seq, half, d, d)[0]
        bounds = self._convex_bounds(tx, ty) if self.planes is not None else self._distance_bounds(tx, ty)
        ok, decided = self._decide(tx, ty, seq, half, *bounds)
        if not decided.all():
            open_ = ~decided
            d = self.c.distance(np.stack([tx[open_], ty[open_]], axis=-1).reshape(-1, 2)).reshape(-1, tx.shape[1])
            ok[open_] = self._decide(tx[open_], ty[open_], seq[open_], half[open_], d, d)[0]
        return ok

    def _decide(self, tx, ty, seq, half, lo, hi) -> tuple[np.ndarray, np.ndarray]:
        """(admitted, decided) per row from distance bounds (_arc_decisions), running the chord tests."""
        rejected, pending, chord = _arc_decisions(lo, hi, half)
        if not chord.any():
            return pending, rejected | pending
        clear = np.zeros(chord.shape, dtype=bool)
        if self.c.boundary is not None:
            starts = np.column_stack([tx[:, :-1][chord], ty[:, :-1][chord]])
            ends = np.column_stack([tx[:, 1:][chord], ty[:, 1:][chord]])
            clear[chord] = self._chords_clear(starts, ends, seq[chord])
        return pending & ~np.logical_or.reduce(chord & ~clear, axis=1), rejected | pending

    def _convex_bounds(self, tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds lo <= d <= hi (n, P) on the checker's signed distances of points x, y (n, P) to a convex
        region's boundary: h = min(n . p - c) is the distance inside and at least it outside, so
        d <= h + eps everywhere and d >= h - eps where h >= eps (the point is surely inside)."""
        nx, ny, c = self.planes[:, 0], self.planes[:, 1], self.planes[:, 2]
        h = np.minimum.reduce(tx[..., None] * nx + (ty[..., None] * ny - c), axis=2)
        return np.where(h >= self.eps, h - self.eps, -np.inf), h + self.eps

    def _distance_bounds(self, tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds lo <= d <= hi (n, P) on the checker's signed distances of tool paths x, y (n, P) that start
        in the region: |d| from _unsigned_distance +- eps; d > 0 along a path while consecutive points'
        balls clear of the boundary overlap (both points are then on the same side), the start being in
        the closed region; shapely's exact inside test for the points after the first gap."""
        u = _unsigned_distance(tx.ravel(), ty.ravel(), *self._segments_near(tx, ty)).reshape(tx.shape)
        r = np.maximum(u - self.eps, 0.0)
        inside = np.empty(tx.shape, dtype=bool)
        np.greater(r[:, :-1] + r[:, 1:], np.hypot(np.diff(tx, axis=1), np.diff(ty, axis=1)) + self.eps,
                   out=inside[:, 1:])
        inside[:, 0] = inside[:, 1]
        np.logical_and.accumulate(inside, axis=1, out=inside)
        d = np.where(inside, u, -u)
        if not inside.all():
            unknown = ~inside
            d[unknown] = np.where(shapely.contains_xy(self.c.region, tx[unknown], ty[unknown]), u[unknown],
                                  -u[unknown])
        return d - self.eps, d + self.eps

    def _segments_near(self, tx: np.ndarray, ty: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The boundary segments that can be nearest to any of the tool points x, y (n, P): all of them for
        a small boundary, else those within a start's distance plus twice the paths' reach of a start
        (the distance is 1-Lipschitz, so the nearest boundary point lies there)."""
        starts, vectors = self.segments
        if len(starts) <= SEGMENT_SCAN:
            return starts, vectors
        reach = np.max(np.hypot(tx - tx[:, :1], ty - ty[:, :1]))
        new = np.r_[True, (tx[1:, 0] != tx[:-1, 0]) | (ty[1:, 0] != ty[:-1, 0])]
        dist = _segment_distances(tx[new, 0], ty[new, 0], starts, vectors)
        near = np.any(dist <= dist.min(axis=1, keepdims=True) + 2 * reach + 4 * self.eps, axis=0)
        return starts[near], vectors[near]

    def _chords_clear(self, starts: np.ndarray, ends: np.ndarray, wheels: np.ndarray) -> np.ndarray:
        """Whether each one-step tool arc (from starts to ends (n, 2) under wheels (n, 2)), which starts
        inside, passes the chord test (planners/arc_inside.py, stage 2)."""
        robot, dt = self.p.robot, self.p.timestep_s
        _, w = body_speeds(wheels, robot.wheel_base_mm)
        sagitta = arc_sagitta_mm(tool_step_length_mm(wheels, dt, robot), w * dt)
        return chords_clear(self.c.boundary, starts, ends, sagitta)


def plan(problem: PlanningProblem, progress: Progress | None = None, output: PlanOutput | None = None) -> PlanResult:
    """SMC trajectories for every robot (records to `output`); see the module docstring."""
    wall0 = time.perf_counter()
    check_start(problem, 0.0)
    checker = SafetyChecker(problem)
    filt = _Filter(problem, checker)
    N, dt, total = problem.n_robots, problem.timestep_s, problem.steps
    basis, phi, robot = problem.basis, np.asarray(problem.phi_k, float), problem.robot
    K = basis.K
    weight = basis.lambda_k / basis.h_k

    poses = np.zeros((N, total + 1, 3))
    poses[:, 0] = problem.start_poses
    wheels = np.zeros((N, total, 2))
    tool_on = np.zeros((N, total + 1), dtype=bool)
    hist_sum = np.zeros((N, K, K))
    hist_time = np.zeros(N)
    prior_time = float(problem.prior_time_s) if problem.prior_coefficients is not None else 0.0
    prior_sum = prior_time * np.asarray(problem.prior_coefficients, float) if prior_time > 0 else np.zeros((K, K))
    u_prev = np.zeros((N, 2))
    on = checker.distance(tool_point(poses[:, 0], robot.tool_offset_mm)) >= 0
    fallbacks = 0
    report_every = max(1, int(round(1.0 / dt)))
    # both axes' cosines in one recurrence: x values against the width, y values against the height
    axis_length_mm = np.repeat([basis.width_mm, basis.height_mm], N)
    tools = tool_point(poses[:, 0], robot.tool_offset_mm)
    cos = _axis_cosines(tools.T.reshape(-1), K, axis_length_mm)
    cx, cy = cos[:N], cos[N:]
    ax, ay = np.arange(K) * np.pi / basis.width_mm, np.arange(K) * np.pi / basis.height_mm

    for k in range(total):
        x = poses[:, k]
        if problem.communication == "full":
            # a continuation plan's history (what was placed) counts as the robots' shared past
            t_all = hist_time.sum() + prior_time
            c = np.broadcast_to((hist_sum.sum(0) + prior_sum) / t_all if t_all > 0 else np.zeros((K, K)), (N, K, K))
        else:
            t_own = hist_time + prior_time
            c = np.where(t_own[:, None, None] > 0,
                         (hist_sum + prior_sum) / np.maximum(t_own, 1e-12)[:, None, None], 0.0)
        bx, by = _descent_direction(tools, cx, cy, weight * (c - phi), ax, ay)
        # every robot's candidates in one batch: robot i owns rows owner == i
        vlim = min(checker.vmax, (total - k) * checker.a_dt)
        cands, owner = _candidates(u_prev, checker.a_dt, vlim)
        ok, nxt, (tx, ty) = filt.admissible(x[owner], cands, on[owner])
        score = np.where(ok, (tx - tools[owner, 0]) * bx[owner] + (ty - tools[owner, 1]) * by[owner], np.inf)
        bounds = np.searchsorted(owner, np.arange(N + 1))
        for i in range(N):
            rows = slice(bounds[i], bounds[i + 1])
            j = int(np.argmin(score[rows]))
            if not ok[rows][j]:
                # nothing admissible (only if the start itself was unsafe at speed): brake, tool up
                j, on[i] = 0, False
                fallbacks += 1
            u = cands[rows][j]
            wheels[i, k] = u
            poses[i, k + 1] = nxt[rows][j]
            tool_on[i, k] = on[i]
            u_prev[i] = u
            tools[i] = (tx[rows][j], ty[rows][j]) if ok[rows][j] else tool_point(nxt[rows][j], robot.tool_offset_mm)
        # the robots' new tool points enter their histories together (each one point: an outer product);
        # their cosines serve the next step's descent direction too
        cos = _axis_cosines(tools.T.reshape(-1), K, axis_length_mm)
        cx, cy = cos[:N], cos[N:]
        if on.all():
            hist_sum += dt * ((cx[:, :, None] * cy[:, None, :]) / basis.h_k)
            hist_time += dt
        else:
            hist_sum[on] += dt * ((cx[:, :, None] * cy[:, None, :]) / basis.h_k)[on]
            hist_time[on] += dt
        if progress is not None and (k + 1) % report_every == 0:
            t_all = hist_time.sum()
            progress((k + 1) * dt, problem.duration_s,
                     ergodic_metric(hist_sum.sum(0) / t_all, phi, basis) if t_all > 0 else float("nan"))
    tool_on[:, -1] = tool_on[:, -2] if total > 0 else on
    trajectories = [make_trajectory(dt, poses[i], wheels[i], tool_on[i], problem.rate_hz, robot)
                    for i in range(N)]
    stats = SolverStats(failures=fallbacks, wall_s=time.perf_counter() - wall0)
    return trajectory_result(problem, trajectories, METHOD, stats, output)
