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
tool's true distance to the boundary is at least half the arc's length at both ends (the distance is
1-Lipschitz), or, with the exact region, if its chord starts inside and keeps farther from the boundary
than the arc's sagitta. The bound alone rejects every step longer than twice the distance, in any
direction, so a tool that had braked near the edge could not move away from it; the exact test lets it.
Braking from the previous command is always among the candidates, and it is admissible by induction
(it continues the brake sequence checked one step earlier), so a safe command always exists: the
tool's path never leaves the region.
"""

from __future__ import annotations

import time

import numpy as np
import shapely

from ..ergodic import axis_cosines, ergodic_metric
from .base import (PlanningProblem, PlanResult, Progress, SafetyChecker, SolverStats, body_speeds, brake_step,
                   check_start, make_trajectory, step_pose, tool_point, tool_step_length_mm)
from .output import PlanOutput, trajectory_result

METHOD = "smc"
GAMMA = 0.3
GRID = 7               # candidate values per wheel within the reachable acceleration box
# Short straight steps (mm/s) besides the grid, whose shortest straight step from rest is a_dt dt / 3
# (2.7 mm for the jobs' robots): the CBF lets the tool's distance to the edge shrink by at most GAMMA
# per step, so near the edge only steps of a fraction of a millimetre may head towards it.
CREEP_MM_S = (0.5, 2.0, 6.0)


def _descent_direction(points: np.ndarray, cx: np.ndarray, cy: np.ndarray, weights: np.ndarray, basis
                       ) -> np.ndarray:
    """B (n, 2) at points (n, 2), given their axis cosines cx, cy (n, K), for per-robot weights (n, K, K) =
    Lambda (c - phi) / h_k."""
    K, W, H = basis.K, basis.width_mm, basis.height_mm
    ax = np.arange(K) * np.pi / W
    ay = np.arange(K) * np.pi / H
    sx = -np.sin(np.outer(points[:, 0], ax)) * ax
    sy = -np.sin(np.outer(points[:, 1], ay)) * ay
    bx = np.einsum("na,nab,nb->n", sx, weights, cy)
    by = np.einsum("na,nab,nb->n", cx, weights, sy)
    return np.column_stack([bx, by])


def _candidates(u_prev: np.ndarray, a_dt: float, vmax: float) -> tuple[np.ndarray, np.ndarray]:
    """Every robot's candidates (M, 2) and the robot owning each row (M,), robot by robot: braking first
    (the guaranteed fallback), then a grid over the reachable wheel-speed box within +-vmax (vmax
    shrinks to a stop at the end of the run; braking always stays within it), then the creeping steps
    that lie in the box. u_prev: (N, 2)."""
    N = len(u_prev)
    lo = np.minimum(np.maximum(u_prev - a_dt, -vmax), vmax)
    hi = np.maximum(np.minimum(u_prev + a_dt, vmax), -vmax)
    gl = np.linspace(lo[:, 0], hi[:, 0], GRID, axis=1)
    gr = np.linspace(lo[:, 1], hi[:, 1], GRID, axis=1)
    grid = np.stack([np.repeat(gl, GRID, axis=1), np.tile(gr, (1, GRID))], axis=2)     # (N, G*G, 2), 'ij'
    brakes = brake_step(u_prev, a_dt)
    creep = np.array([[s, s] for s in CREEP_MM_S] + [[-s, -s] for s in CREEP_MM_S]).reshape(-1, 2)
    in_box = np.all((creep[None] >= lo[:, None] - 1e-12) & (creep[None] <= hi[:, None] + 1e-12), axis=2)
    every = np.concatenate([brakes[:, None], grid, np.broadcast_to(creep, (N,) + creep.shape)], axis=1)
    keep = np.concatenate([np.ones((N, 1 + GRID * GRID), dtype=bool), in_box], axis=1)
    return every[keep], np.nonzero(keep)[0]


class _Filter:
    """Admissibility of one-step commands followed by braking."""

    def __init__(self, problem: PlanningProblem, checker: SafetyChecker):
        self.p, self.c = problem, checker
        self.brake_steps = int(np.ceil(problem.robot.max_wheel_speed_mm_s / checker.a_dt)) + 1

    def admissible(self, poses: np.ndarray, cands: np.ndarray, tool_on: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For candidate commands (m, 2) from poses (m, 3) with tool flags (m,): admissible or not, and the
        pose (m, 3) each one reaches."""
        c, robot, dt = self.c, self.p.robot, self.p.timestep_s
        m, S = len(cands), self.brake_steps
        seq = np.empty((m, S + 1, 2))
        seq[:, 0] = cands
        last = cands
        for s in range(1, S + 1):
            last = seq[:, s] = brake_step(last, c.a_dt)
        states = np.empty((m, S + 2, 3))
        states[:, 0] = poses
        for s in range(S + 1):
            states[:, s + 1] = step_pose(states[:, s], seq[:, s], dt, robot.wheel_base_mm)
        centres = states[:, 1:, :2]
        ok = np.all((centres >= c.lo - 1e-9) & (centres <= c.hi + 1e-9), axis=(1, 2))
        if not np.any(tool_on):
            return ok, states[:, 1]
        tools = tool_point(states[tool_on], robot.tool_offset_mm)        # (m_on, S+2, 2)
        d = c.distance(tools.reshape(-1, 2)).reshape(len(tools), S + 2)
        half = 0.5 * tool_step_length_mm(seq[tool_on], dt, robot)        # (m_on, S+1)
        arc_inside = (d[:, :-1] >= half) & (d[:, 1:] >= half)
        cbf = np.all(d[:, 1:] >= (1 - GAMMA) * d[:, :-1] - 1e-9, axis=1)
        if c.boundary is not None:
            # the bound above rejects every step longer than twice the tool's distance, whatever its
            # direction: a tool near the edge could not even move away from it. Decide those exactly.
            undecided = ~arc_inside & (d[:, :-1] >= 0) & cbf[:, None]
            if np.any(undecided):
                arc_inside[undecided] = self._chords_clear(tools[:, :-1][undecided], tools[:, 1:][undecided],
                                                           seq[tool_on][undecided])
        ok[tool_on] &= np.all(arc_inside, axis=1) & cbf
        return ok, states[:, 1]

    def _chords_clear(self, starts: np.ndarray, ends: np.ndarray, wheels: np.ndarray) -> np.ndarray:
        """Whether each one-step tool arc (from starts to ends (n, 2) under wheels (n, 2)) is inside the
        exact region: its chord stays farther from the boundary than the arc's sagitta (the arc turns
        by |w| dt <= pi, so each of its points lies within the sagitta of the chord), and the chord
        starts inside."""
        robot, dt = self.p.robot, self.p.timestep_s
        _, w = body_speeds(wheels, robot.wheel_base_mm)
        turn = np.abs(w) * dt
        length = tool_step_length_mm(wheels, dt, robot)
        with np.errstate(divide="ignore", invalid="ignore"):
            sagitta = np.where(turn > 1e-12, length * 2.0 * np.sin(0.25 * turn) ** 2 / turn, 0.0)
        gap = shapely.distance(shapely.linestrings(np.stack([starts, ends], axis=1)), self.c.boundary)
        return gap > sagitta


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
    u_prev = np.zeros((N, 2))
    on = checker.distance(tool_point(poses[:, 0], robot.tool_offset_mm)) >= 0
    fallbacks = 0
    report_every = max(1, int(round(1.0 / dt)))
    # both axes' cosines in one recurrence: x values against the width, y values against the height
    axis_length_mm = np.repeat([basis.width_mm, basis.height_mm], N)
    tools = tool_point(poses[:, 0], robot.tool_offset_mm)
    cx, cy = np.split(axis_cosines(tools.T.reshape(-1), K, axis_length_mm), 2)

    for k in range(total):
        x = poses[:, k]
        if problem.communication == "full":
            t_all = hist_time.sum()
            c = np.broadcast_to(hist_sum.sum(0) / t_all if t_all > 0 else np.zeros((K, K)), (N, K, K))
        else:
            c = np.where(hist_time[:, None, None] > 0, hist_sum / np.maximum(hist_time, 1e-12)[:, None, None], 0.0)
        B = _descent_direction(tools, cx, cy, weight * (c - phi), basis)
        # every robot's candidates in one batch: robot i owns rows owner == i
        vlim = min(checker.vmax, (total - k) * checker.a_dt)
        cands, owner = _candidates(u_prev, checker.a_dt, vlim)
        ok, nxt = filt.admissible(x[owner], cands, on[owner])
        move = tool_point(nxt, robot.tool_offset_mm) - tools[owner]
        score = np.where(ok, move[:, 0] * B[owner, 0] + move[:, 1] * B[owner, 1], np.inf)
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
        # the robots' new tool points enter their histories together (each one point: an outer product);
        # their cosines serve the next step's descent direction too
        tools = tool_point(poses[:, k + 1], robot.tool_offset_mm)
        cx, cy = np.split(axis_cosines(tools.T.reshape(-1), K, axis_length_mm), 2)
        hist_sum[on] += dt * ((cx[:, :, None] * cy[:, None, :]) / basis.h_k)[on]
        hist_time[on] += dt
        if progress is not None and (k + 1) % report_every == 0:
            t_all = hist_time.sum()
            progress((k + 1) * dt, problem.duration_s,
                     ergodic_metric(hist_sum.sum(0) / t_all, phi, basis) if t_all > 0 else float("nan"))
    tool_on[:, -1] = tool_on[:, -2] if total > 0 else on
    trajectories = [make_trajectory(dt, poses[i], wheels[i], tool_on[i], problem.rate_hz, robot)
                    for i in range(N)]
    stats = SolverStats(solves=0, failures=fallbacks, wall_s=time.perf_counter() - wall0)
    return trajectory_result(problem, trajectories, METHOD, stats, output)
