"""The ergodic planner's finishing window: the last `finish_s` of the run, planned by the receding
horizon, held back and re-planned on the exact final metric before they are written (see
planners/ergodic.py's docstring for the measured gain)."""

from __future__ import annotations

import numpy as np

from ..ergodic import ergodic_metric, sums_per_robot
from ._separation import min_pair_distances, nearest_peers
from ._step import ACCEPT_STATUS, FinishTask, RobotStepper
from .base import PlanningProblem, segment_dimples, tool_point
from .ergodic_settings import ErgodicSettings
from .stats import SolverStats

FINISH_GROUP = 2                    # robots whose finishing solves run side by side
MIN_FINISH_S = 20.0                 # the window a run shorter than five times finish_s gets, at least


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


def replan_window(problem: PlanningProblem, stepper: RobotStepper, pool, settings: ErgodicSettings, start,
                  dimples_before, poses: np.ndarray, wheels: np.ndarray, tools: np.ndarray):
    """The window's plans (poses (N, m+1, 3), wheels (N, m, 2)) re-planned on the exact final metric, and
    the solver counts of the re-planning.

    The receding horizon sees 2 s ahead, so the metric at the run's end is the level its last strokes
    happen to leave (on dog it swings 1.0-1.9e-5 over the last 20 s). Here the robots, two at a time
    (the pair's solves run in parallel), `finish_passes` times over, each solve one NLP over the whole
    window, warm-started from their current window plans, with alpha = 1 and P from the history before
    the window plus the other robots' current window plans: the residual is then exactly the final
    coefficients' error (times the run's tool-on time over the window's). A new plan is kept only if
    the tool was on over the robot's whole window, the exact safety check passes on every step, the
    final metric of the dimples (`dimples_before`: their sums and counts before the window, per robot;
    with every plan kept so far) falls, and it comes no closer to any peer than the separation limit
    or its previous plan did; otherwise the previous plan stays. The dimples decide, not the NLP's
    0.2 s samples: on the one-robot gradient job, whose K = 24 modes over 200 mm are finer than a
    step's 15 mm, a window better at its samples left the dimples worse (2.35e-6 -> 2.64e-6). The
    pairs are fixed, so the plan does not depend on where the solves ran."""
    x_start, u_start, hist_sum, hist_time = start
    N, m = wheels.shape[:2]
    dt, robot, basis = problem.timestep_s, problem.robot, problem.basis
    phi = np.asarray(problem.phi_k, float)
    T_w = m * dt
    checker = stepper.checker
    n_peers = min(N - 1, settings.nlp.max_peers)
    poses, wheels = poses.copy(), wheels.copy()
    sums = dt * sums_per_robot(tool_point(poses[:, 1:], robot.tool_offset_mm), basis, tools)
    times = dt * tools.sum(axis=1)
    t_s = (problem.steps - m + np.arange(m + 1)) * dt
    dimple_sums_before, dimple_counts_before = dimples_before

    def window_dimples(pose, wheel, tool):
        """Sums (N', K, K) and counts (N',) of the window's dimples of plans (N', m + 1, 3), (N', m, 2)."""
        _, xy, placed = segment_dimples(t_s, pose, wheel, tool, problem.rate_hz, robot)
        return sums_per_robot(xy, basis, placed), placed.sum(axis=1)

    d_sums, d_counts = window_dimples(poses, wheels, tools)

    def dimple_metric(i, sum_i, count_i):
        """The final dimple metric with robot i's window dimples replaced (collective with full
        communication, its own without)."""
        if problem.communication == "full":
            S = dimple_sums_before.sum(0) + d_sums.sum(0) - d_sums[i] + sum_i
            C = dimple_counts_before.sum() + d_counts.sum() - d_counts[i] + count_i
        else:
            S, C = dimple_sums_before[i] + sum_i, dimple_counts_before[i] + count_i
        return ergodic_metric(S / max(C, 1), phi, basis)

    def known(i):
        if problem.communication == "full":
            return hist_sum.sum(0) + sums.sum(0) - sums[i], hist_time.sum() + times.sum() - times[i]
        return hist_sum[i], hist_time[i]

    def task(i):
        S, M = known(i)
        peers = poses[nearest_peers(x_start, i, n_peers), 1:, :2]
        return FinishTask(x_start[i], u_start[i], (S - phi * M) / T_w - phi, peers, wheels[i], poses[i, 1:],
                          settings.finish_iter)

    order = [int(i) for i in np.nonzero(np.all(tools, axis=1))[0]]
    groups = [order[g:g + FINISH_GROUP] for g in range(0, len(order), FINISH_GROUP)]
    stats = SolverStats()
    for _ in range(settings.finish_passes):
        for group in groups:
            for i, (controls, status, iters) in zip(group, pool.solve_all([task(i) for i in group])):
                stats += SolverStats(solves=1, iterations=iters)
                if controls is None or status not in ACCEPT_STATUS:
                    continue
                cmd = checker.clip(u_start[i], controls)
                states = checker.simulate(x_start[i], cmd)
                if not checker.safe(x_start[i], cmd, states, True):
                    continue
                new_poses = np.vstack([x_start[i][None], states])[None]
                new_d_sum, new_d_count = window_dimples(new_poses, cmd[None], tools[i][None])
                if dimple_metric(i, new_d_sum[0], new_d_count[0]) >= dimple_metric(i, d_sums[i], d_counts[i]):
                    continue
                trial = poses[:, :, :2].copy()
                trial[i, 1:] = states[:, :2]
                before, after = min_pair_distances(poses[:, :, :2])[i], min_pair_distances(trial)[i]
                if np.any(after < np.minimum(problem.separation_mm, before)):
                    continue
                wheels[i], poses[i, 1:] = cmd, states
                sums[i] = dt * sums_per_robot(tool_point(states[None], robot.tool_offset_mm), basis)[0]
                d_sums[i], d_counts[i] = new_d_sum[0], new_d_count[0]
    return poses, wheels, stats
