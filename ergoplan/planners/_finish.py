"""Re-planning blocks of a planned run on the exact final metric: the finishing window (the last
`finish_s`) and the refinement sweeps over the whole run (`refine_sweeps` of `refine_s` blocks); see
planners/ergodic.py's docstring for what each gained."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..ergodic import ergodic_metric, sums_per_robot
from ._separation import min_pair_distances, nearest_peers
from ._step import ACCEPT_STATUS, FinishTask, RobotStepper
from .base import PlanningProblem, segment_dimples, tool_point
from .ergodic_settings import ErgodicSettings
from .stats import SolverStats

FINISH_GROUP = 2                    # robots whose block solves run side by side
MIN_FINISH_S = 20.0                 # the window a run shorter than five times finish_s gets, at least
END_POSE_TOL_MM = 0.5               # a pinned block end the solve missed by more is refused


def finishing_window(problem: PlanningProblem, settings: ErgodicSettings) -> int:
    """Steps of the finishing window: `finish_s`, or a fifth of the run when that is shorter (but not
    under MIN_FINISH_S), rounded up to whole rounds (it starts at a round's start); 0 (no window) when
    off, shorter than the horizon, or longer than a fifth of the run."""
    E, total = problem.execute_steps, problem.steps
    if settings.finish_s <= 0:
        return 0
    window_s = min(settings.finish_s, max(problem.duration_s / 5.0, MIN_FINISH_S))
    steps = E * -(-int(round(window_s / problem.timestep_s)) // E)
    steps += (total - steps) % E
    return steps if problem.horizon_steps <= steps and 5 * steps <= total else 0


def refine_blocks(problem: PlanningProblem, settings: ErgodicSettings) -> list[tuple[int, int]]:
    """The refinement's blocks (first step, end step) tiling the whole run in near-equal lengths of
    about `refine_s`; none when the sweeps are off or the run has no finishing window (too short)."""
    if settings.refine_sweeps <= 0 or settings.refine_s <= 0 or not finishing_window(problem, settings):
        return []
    total = problem.steps
    count = max(1, int(round(total * problem.timestep_s / settings.refine_s)))
    edges = np.linspace(0, total, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]


class Known(NamedTuple):
    """What lies before the re-planned steps: per robot the tool-on path sums (N, K, K) and seconds
    (N,), the dimple sums (N, K, K) and counts (N,), and the command held before them (N, 2)."""

    path_sums: np.ndarray
    path_time: np.ndarray
    dimple_sums: np.ndarray
    dimple_counts: np.ndarray
    u_before: np.ndarray


def replan_blocks(problem: PlanningProblem, stepper: RobotStepper, pool, known: Known, k_start: int,
                  poses: np.ndarray, wheels: np.ndarray, tools: np.ndarray, blocks: list[tuple[int, int]],
                  passes: int, max_iter: int):
    """The run's steps from `k_start` to its end (poses (N, m+1, 3), wheels (N, m, 2), tools (N, m)),
    each block (first, end step, counted from k_start) re-planned `passes` times over on the exact final
    metric; returns the new poses, wheels and the solver counts.

    The receding horizon sees 2 s ahead, so the metric at the run's end is the level its strokes happen
    to leave. Here, block by block in time order, the robots two at a time (the pair's solves run in
    parallel) each solve one NLP over the whole block, warm-started from their current plans, with
    alpha = 1 and P from everything else planned (before, after and the other robots): the residual is
    then exactly the final coefficients' error (times the run's tool-on time over the block's). A block
    before the run's end keeps its end: the last pose and the next command within one acceleration step
    are bounds of the solve, and the rest of the robot's plan is driven again, by its own commands, from
    the pose the solve reached (within END_POSE_TOL_MM). A new block is kept only if the tool was on
    over all of it, the exact safety check passes on every step it changes, the final metric of the
    dimples falls, and it comes no closer to any peer than the separation limit or its previous plan
    did; otherwise the previous plan stays. The dimples decide, not the NLP's 0.2 s samples: on the
    one-robot gradient job, whose K = 24 modes over 200 mm are finer than a step's 15 mm, a window
    better at its samples left the dimples worse (2.35e-6 -> 2.64e-6). The pairs are fixed, so the plan
    does not depend on where the solves ran."""
    N, m = wheels.shape[:2]
    dt, robot, basis = problem.timestep_s, problem.robot, problem.basis
    phi = np.asarray(problem.phi_k, float)
    checker = stepper.checker
    n_peers = min(N - 1, stepper.nlp.settings.max_peers)
    poses, wheels = poses.copy(), wheels.copy()
    t_s = (k_start + np.arange(m + 1)) * dt
    full = problem.communication == "full"

    def path_sums(i, a, b, pose):
        """dt-weighted sums of robot i's tool-on end points over steps a..b-1 of a plan `pose` from a."""
        return dt * sums_per_robot(tool_point(pose[None, 1:], robot.tool_offset_mm), basis, tools[i:i + 1, a:b])[0]

    def dimples(i, a, pose, wheel):
        """Sums and count of robot i's dimples from step a to the end, on a plan from a."""
        _, xy, placed = segment_dimples(t_s[a:], pose[None], wheel[None], tools[i:i + 1, a:], problem.rate_hz, robot)
        return sums_per_robot(xy, basis, placed)[0], int(placed.sum())

    p_sums = np.stack([path_sums(i, 0, m, poses[i]) for i in range(N)])
    p_time = dt * tools.sum(axis=1)
    d_sums, d_counts = map(np.array, zip(*(dimples(i, 0, poses[i], wheels[i]) for i in range(N))))

    def final_metric(i, sum_i, count_i):
        """The dimples' final metric with robot i's held dimples replaced (the collective's with full
        communication, its own without)."""
        if full:
            S = known.dimple_sums.sum(0) + d_sums.sum(0) - d_sums[i] + sum_i
            C = known.dimple_counts.sum() + d_counts.sum() - d_counts[i] + count_i
        else:
            S, C = known.dimple_sums[i] + sum_i, known.dimple_counts[i] + count_i
        return ergodic_metric(S / max(C, 1), phi, basis)

    def task(i, a, b):
        block = path_sums(i, a, b, poses[i, a:b + 1])
        if full:
            S = known.path_sums.sum(0) + p_sums.sum(0) - block
            M = known.path_time.sum() + p_time.sum() - dt * tools[i, a:b].sum()
        else:
            S, M = known.path_sums[i] + p_sums[i] - block, known.path_time[i] + p_time[i] - dt * tools[i, a:b].sum()
        peers = poses[nearest_peers(poses[:, a], i, n_peers), a + 1:b + 1, :2]
        end = None if b == m else (poses[i, b].copy(), wheels[i, b].copy())
        return FinishTask(poses[i, a], u_at(i, a), (S - phi * M) / ((b - a) * dt) - phi, peers, wheels[i, a:b],
                          poses[i, a + 1:b + 1], max_iter, end)

    def u_at(i, a):
        return wheels[i, a - 1] if a > 0 else known.u_before[i]

    stats = SolverStats()
    for _ in range(passes):
        for a, b in blocks:
            order = [i for i in range(N) if np.all(tools[i, a:b])]
            for g in range(0, len(order), FINISH_GROUP):
                group = order[g:g + FINISH_GROUP]
                for i, (controls, status, iters) in zip(group, pool.solve_all([task(i, a, b) for i in group])):
                    stats += SolverStats(solves=1, iterations=iters)
                    if controls is None or status not in ACCEPT_STATUS:
                        continue
                    cmd = checker.clip(u_at(i, a), controls)
                    states = checker.simulate(poses[i, a], cmd)
                    if b < m:
                        if (np.abs(cmd[-1] - wheels[i, b]).max() > checker.a_dt + 1e-9
                                or np.abs(states[-1] - poses[i, b]).max() > END_POSE_TOL_MM):
                            continue
                        cmd = np.vstack([cmd, wheels[i, b:]])
                        states = np.vstack([states, checker.simulate(states[-1], wheels[i, b:])])
                    if not checker.safe(poses[i, a], cmd, states, tools[i, a:]):
                        continue
                    new_pose = np.vstack([poses[i, a][None], states])
                    sum_i, count_i = dimples(i, a, new_pose, cmd)
                    old_sum, old_count = dimples(i, a, poses[i, a:], wheels[i, a:])
                    sum_i, count_i = d_sums[i] - old_sum + sum_i, d_counts[i] - old_count + count_i
                    if final_metric(i, sum_i, count_i) >= final_metric(i, d_sums[i], d_counts[i]):
                        continue
                    trial = poses[:, a:, :2].copy()
                    trial[i, 1:] = states[:, :2]
                    before, after = min_pair_distances(poses[:, a:, :2])[i], min_pair_distances(trial)[i]
                    if np.any(after < np.minimum(problem.separation_mm, before)):
                        continue
                    p_sums[i] += path_sums(i, a, m, new_pose) - path_sums(i, a, m, poses[i, a:])
                    wheels[i, a:], poses[i, a + 1:] = cmd, states
                    d_sums[i], d_counts[i] = sum_i, count_i
    return poses, wheels, stats
