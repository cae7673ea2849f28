"""Decentralized receding-horizon ergodic planner (Abraham & Murphey 2018), run offline.

Every `execute_s` (a round) each robot solves its horizon NLP (planners/_nlp.py) for its own wheel
speeds over `horizon_s`, executes the first `execute_s`, and the next round starts. Rounds are
synchronous: in round r every robot sees its peers' histories and plans as of the end of round r-1, so
the result does not depend on the order (or the process) in which a round's robots are solved.

Known coefficients (paper eq. 2, with F~_k the robots' average):
- `full`: the collective tool-on history of all robots plus the peers' latest planned horizons (the
  part overlapping this robot's horizon);
- `none`: the robot's own history only.
Both use the same NLP; only its parameter P changes.

History gain (`history_gain`, alpha in planners/_nlp.py): P = alpha (S - phi M) / T_h - phi. With
alpha = 1 the NLP minimizes the metric at the horizon's end exactly; alpha > 1 weights the known
deficit more than the horizon's own coefficients (as if the horizon were alpha times shorter), which
keeps a 2 s horizon from trading the collective's deficit for its own short-term spread. Measured on
the reference job (K = 24, full, 900 s) the dimple metric is 2.4e-5 with alpha = 1, 7.8e-6 with 10,
6.0e-6 with 20 (the default) and 5.7e-6 with 40, where robots start to press into each other (the
separation is soft); capping the history (`history_cap_s`, alpha < 1) is much worse. Optionally
(`scale_separation`, off: measured to slow the robots and raise the metric) the separation weight
follows the ergodic term, sum Lambda P^2 (at least 1).

Finishing window (`finish_s`, 60 s, or a fifth of a shorter run but at least 20 s; `replan_blocks` in
planners/_finish.py): a 2 s horizon leaves the metric at the run's end wherever the last strokes happen
to take it (dog, 900 s: between 1.0e-5 and 1.9e-5 over the last 20 s). The last `finish_s` are planned
by the receding horizon as usual, held back, and then re-planned on the exact final metric, every
robot's whole window as one NLP (`finish_passes` 3 turns, each solve capped at `finish_iter` 300
iterations), and only then written. With a 20 s window (2 turns of 20 iterations), on the reference job
and dog (900 s, three start variants each: bench/variants.py), the final dimple metric fell from
4.7/9.1/6.1e-6 to 3.7/6.3/5.4e-6 on club and from 1.10/1.90/0.86e-5 to 0.89/0.94/0.70e-5 on dog. The
longer window weighs more of the run: on the suite's jobs at their full durations (300-1800 s; the
metric at the job's K, 20 s window with 2 turns of 20 iterations -> 60 s, 3 turns of 100) 02 1.16e-4 ->
8.85e-5, 04 8.05e-5 -> 6.87e-5, 05 8.80e-5 -> 4.31e-5, 06 1.65e-4 -> 1.29e-4, 07 2.04e-4 -> 1.11e-4,
08 1.80e-4 -> 1.04e-4, 09 6.85e-4 -> 2.77e-4, for 50-200 s more planning. Measured and left: on 02
200 iterations gave the same plan, 6 turns 8.40e-5, and a 100 s window 9.05e-5 in 1,158 s; on 05 40
iterations 4.89e-5 in the same time.

Refinement (`refine_sweeps` 1, blocks of about `refine_s` 60 s, `refine_iter` 300; runs with a finishing
window; `replan_blocks` in planners/_finish.py): after the window, the whole run is held and re-planned
the same way, block by block in time order, each robot's block one NLP on the exact final metric with
its last pose and the next command pinned (bounds of the solve), the rest of its plan driven again by
its own commands from where the block ends. The receding horizon weighs the run's deficits only 2 s
ahead; here every block answers the final metric. Block solves (and the window's) use IPOPT's
limited-memory Hessian (planners/_step.py: a Gauss-Newton one is dense over the block). Measured (the
metric at the job's K, 60 s blocks), against the window alone with Gauss-Newton solves of 100
iterations: suite-7-02-photo (4 robots, 300 s) 8.85e-5 -> 3.39e-5 with one sweep, 1.84e-5 with three;
suite-7-09-photo (1 robot, 300 s) 2.77e-4 -> 1.40e-4 with one, 1.11e-4 with three (the window alone
with L-BFGS: 2.56e-4). With Gauss-Newton block solves one sweep gave 02 4.52e-5 and 09 2.03e-4, in
twice the time; 1,000 iterations instead of 300 gave the same plan on 09.

Escape (`escape_stand_s`, planners/_escape.py): a robot whose tool point went less than 30 mm in 6 s
with the tool on (pressed against a keep-out by a deficit across it) gets, for at most 20 s, a point
target moving along the shortest path in the region to the largest coverage deficit. On
suite-7-09-photo with history gain 10 the metric went from 0.17 (100 s at one spot) to 4.7e-4; the
shipped jobs never trigger it (their plans are unchanged).

A robot's tool is on for a round when the tool point's exact distance to the region boundary is at
least half the last step's arc length; where the planner's (conservative) distance spline is below
that, the NLP's barrier and path bounds are relaxed by exactly the gap (the exact check below still
decides what is executed).

Every emitted step is checked before it is accepted: wheel limits, acceleration (also across solves),
body on the workpiece, and, with the tool on, the tool point's exact distance to the region boundary
at least half the step's arc length at both ends (so the continuous path stays inside). A rejected step
(a solve stopped at its iteration cap with the path not yet feasible, typically heading for the
region's edge at speed) is solved again with `retry_iter` iterations from the same warm start; if
that fails too, the robot falls back to the previous plan's tail, then to braking; if even braking is
not provably safe the tool is lifted for that round (counted; not expected in practice). Solve, check,
retry and fallback are one robot's step (planners/_step.py), run by whichever solver has the robot.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..ergodic import ergodic_metric, sums_per_robot
from ._checkpoint import RunState, load_checkpoint, run_fingerprint, save_checkpoint
from ._escape import Escapes
from ._finish import Known, finishing_window, refine_blocks, replan_blocks
from ._nlp import HorizonNlp
from ._separation import nearest_peers, repair_separation
from ._step import RobotStepper, StepTask
from .output import PlanOutput
from .pool import make_pool
from .base import (PlanningProblem, PlanResult, Progress, SafetyChecker, SolverStats, brake, check_start, tool_point,
                   tool_step_length_mm)
from .ergodic_settings import ErgodicSettings

METHOD = "ergodic"


def plan(problem: PlanningProblem, progress: Progress | None = None,
         settings: ErgodicSettings | None = None, output: PlanOutput | None = None) -> PlanResult:
    """Plan every robot's trajectory for `problem.duration_s`; see the module docstring. The executed
    steps go to `output` round by round (by default kept in memory and returned as trajectories)."""
    settings = settings or ErgodicSettings()
    output = output or PlanOutput(problem)
    wall0 = time.perf_counter()
    check_start(problem, 0.0)
    stepper = RobotStepper(problem, settings.nlp)
    pool = make_pool(problem, settings.nlp, stepper, settings.workers, settings.cluster)
    try:
        stats = _run(problem, progress, stepper, pool, settings, output)
    finally:
        pool.shutdown()
    return output.result(METHOD, replace(stats, wall_s=time.perf_counter() - wall0))


def _run(problem, progress, stepper: RobotStepper, pool, settings, output: PlanOutput) -> SolverStats:
    """The rounds, the finishing window and the last record; the run's solver counts."""
    nlp, checker = stepper.nlp, stepper.checker
    N, n, E, dt = problem.n_robots, problem.horizon_steps, problem.execute_steps, problem.timestep_s
    basis, phi = problem.basis, np.asarray(problem.phi_k, float)
    total = problem.steps
    T_h = n * dt
    gamma = settings.nlp.gamma
    robot = problem.robot

    spline_all = nlp.spline.map(N)
    fingerprint = run_fingerprint(problem, settings) if settings.checkpoint else ""
    state = load_checkpoint(settings.checkpoint, fingerprint) if settings.resume else RunState.initial(problem)
    if settings.resume:
        output.restore(state.output)
    hist_sum, hist_time, u_prev = state.hist_sum, state.hist_time, state.u_prev
    plan_u, plan_x, warm = state.plan_u, state.plan_x, state.warm
    escapes = Escapes(problem, settings, state.escapes)
    state.escapes = escapes.state
    saved_at = time.perf_counter()

    rounds = -(-total // E)
    window = finishing_window(problem, settings)
    k_window = total - window
    refine = refine_blocks(problem, settings)
    k_hold = 0 if refine else k_window      # rounds from here on are held, re-planned, then written
    for rnd in range(state.rnd, rounds):
        k0 = rnd * E
        steps = min(E, total - k0)
        x_now = state.x_now
        if k0 == k_hold:                      # never without a window: k_hold is then the run's end
            state.held_known = Known(hist_sum.copy(), hist_time.copy(), output.dimple_sums.copy(),
                                     output.dimple_counts.copy(), u_prev.copy())

        # ---- what each robot knows (from the end of the previous round)
        tools_now = tool_point(x_now, robot.tool_offset_mm)
        h_plan = np.asarray(spline_all(tools_now.T)).ravel() - nlp.m0
        d_true = checker.distance(tools_now)
        ell_prev = tool_step_length_mm(u_prev, dt, robot)
        # tool on when the exact distance allows the last step's arc; where the (conservative) spline
        # disagrees, the NLP's path bounds are relaxed by that gap: the exact check still applies
        on_now = d_true >= 0.5 * ell_prev
        spline_gap = np.maximum(0.5 * ell_prev - h_plan, 0.0)
        pred_centres = np.repeat(x_now[:, None, :2], n, axis=1)
        pred_time = np.zeros(N)
        tails = np.repeat(x_now[:, None, :], max(n - E, 1), axis=1)
        for j in range(N):
            if plan_x[j] is not None and n > E:
                tails[j] = plan_x[j][E:]
                pred_centres[j, :n - E] = tails[j, :, :2]
                pred_centres[j, n - E:] = tails[j, -1, :2]
                pred_time[j] = dt * (n - E) if on_now[j] else 0.0
        pred_sum = (dt * (pred_time > 0))[:, None, None] * \
            sums_per_robot(tool_point(tails, robot.tool_offset_mm), basis)

        # wheel speeds within reach of a stop at the run's end: the last record's command is zero
        speed_limit = np.clip((total - k0 - np.arange(n)) * checker.a_dt, 0.0, checker.vmax)
        speed_limit = None if speed_limit.min() >= checker.vmax else speed_limit
        jobs, offsets, scales = [], [], []
        for i in range(N):
            if problem.communication == "full":
                S = hist_sum.sum(0) + pred_sum.sum(0) - pred_sum[i]
                M = hist_time.sum() + pred_time.sum() - pred_time[i] + T_h
            else:
                S, M = hist_sum[i], hist_time[i] + T_h
            P = known_offset(S, M - T_h, phi, T_h, settings)
            guide = escapes.offset(i, tools_now[i])
            P = P if guide is None else guide
            peers = pred_centres[nearest_peers(x_now, i, nlp.n_peers)]
            sep_scale = max(1.0, float(np.sum(basis.lambda_k * P * P))) if settings.scale_separation else 1.0
            params = nlp.params(x_now[i], u_prev[i], P, peers, sep_scale)
            offsets.append(P)
            scales.append(sep_scale)
            if on_now[i]:
                relax = -spline_gap[i] - 1e-3 if spline_gap[i] > 0 else 0.0
                lbg = nlp.lbg(min(relax, gamma * min(h_plan[i], 0.0) - 1e-3) if relax else 0.0, relax)
            else:
                lbg = nlp.lbg(gamma * min(h_plan[i], 0.0) - 1e-3, -1e9)
            if warm[i] is None:
                jobs.append(nlp.job(params, _cold_start(nlp, checker, x_now[i], u_prev[i]), lbg,
                                    speed_limit=speed_limit))
            else:
                jobs.append(nlp.job(params, warm[i].w, lbg, warm[i].lam_x, warm[i].lam_g, speed_limit))

        tasks = [StepTask(jobs[i], x_now[i], u_prev[i], bool(on_now[i]), steps, plan_u[i]) for i in range(N)]
        decided = []
        for i, (cmd, states, tool, warm_next, step_stats) in enumerate(pool.solve_all(tasks)):
            plan_u[i], plan_x[i], warm[i] = cmd, states, warm_next
            decided.append((cmd, states, tool))
            state.stats += step_stats
        if settings.repair_separation and N > 1:
            state.stats += repair_separation(problem, stepper, x_now, u_prev, offsets, scales, jobs, decided,
                                              plan_u, plan_x, warm, steps, rnd)
        seg_wheels = np.stack([decided[i][0][:steps] for i in range(N)])
        seg_poses = np.concatenate([x_now[:, None], np.stack([decided[i][1][:steps] for i in range(N)])], axis=1)
        seg_tool = np.array([bool(decided[i][2]) for i in range(N)])
        seg_tools = np.repeat(seg_tool[:, None], steps, axis=1)
        if state.held_known is None:
            output.add_steps(k0, seg_poses, seg_wheels, seg_tools)
        else:
            state.held.append((seg_poses, seg_wheels, seg_tools))
        u_prev[:] = seg_wheels[:, -1]
        pts = tool_point(seg_poses[:, 1:], robot.tool_offset_mm)
        hist_sum += (dt * seg_tool)[:, None, None] * sums_per_robot(pts, basis)
        hist_time += dt * steps * seg_tool
        state.x_now, state.tool_last = seg_poses[:, -1].copy(), seg_tool
        escapes.observe(rnd, pts[:, -1], seg_tool, lambda i: known_coverage(problem, hist_sum, hist_time, i))
        state.rnd = rnd + 1
        if settings.checkpoint and time.perf_counter() - saved_at >= settings.checkpoint_every_s:
            state.output = output.snapshot()
            save_checkpoint(settings.checkpoint, fingerprint, state)
            saved_at = time.perf_counter()
        if progress is not None:
            done = (k0 + steps) * dt
            metric = ergodic_metric(hist_sum.sum(0) / hist_time.sum(), phi, basis) \
                if hist_time.sum() > 0 else float("nan")
            progress(done, problem.duration_s, metric)

    if state.held:
        state.x_now = _replan_held(problem, stepper, pool, settings, state, output, k_hold, window, refine)
    # last record: tool flag as it would be for a next step
    tools_end = tool_point(state.x_now, robot.tool_offset_mm)
    output.finish(state.x_now, state.tool_last & (checker.distance(tools_end) >= 0))
    if escapes.state.count:
        state.stats += SolverStats(notes=(f"ergodic: {escapes.state.count} escapes of a robot standing with "
                                          f"its tool on (planners/_escape.py)",))
    return state.stats


def _replan_held(problem, stepper, pool, settings, state, output: PlanOutput, k_hold: int, window: int,
                 refine: list) -> np.ndarray:
    """The held rounds re-planned (the finishing window, then the refinement sweeps) and written;
    the poses at the run's end."""
    held = state.held
    poses = np.concatenate([held[0][0][:, :1]] + [seg[0][:, 1:] for seg in held], axis=1)
    wheels = np.concatenate([seg[1] for seg in held], axis=1)
    tools = np.concatenate([seg[2] for seg in held], axis=1)
    m = wheels.shape[1]
    if window:
        poses, wheels, stats = replan_blocks(problem, stepper, pool, state.held_known, k_hold, poses, wheels,
                                             tools, [(m - window, m)], settings.finish_passes, settings.finish_iter)
        state.stats += stats
    if refine:
        poses, wheels, stats = replan_blocks(problem, stepper, pool, state.held_known, k_hold, poses, wheels,
                                             tools, refine, settings.refine_sweeps, settings.refine_iter)
        state.stats += stats
    output.add_steps(k_hold, poses, wheels, tools)
    return poses[:, -1].copy()


def known_offset(S: np.ndarray, known_s: float, phi: np.ndarray, horizon_s: float,
                 settings: ErgodicSettings) -> np.ndarray:
    """The NLP's P = alpha (S - phi M) / T_h - phi for known sums S over known_s = M seconds; alpha is
    the history gain, reduced so that alpha M <= gain * cap when a cap is set."""
    alpha = settings.history_gain
    if settings.history_cap_s is not None and known_s > settings.history_cap_s:
        alpha *= settings.history_cap_s / known_s
    return alpha * (S - phi * known_s) / horizon_s - phi


def known_coverage(problem: PlanningProblem, hist_sum: np.ndarray, hist_time: np.ndarray, i: int) -> np.ndarray:
    """The coverage coefficients robot i knows: the collective's with full communication, its own
    without (the target's where nothing is known yet)."""
    S, M = (hist_sum.sum(0), hist_time.sum()) if problem.communication == "full" else (hist_sum[i], hist_time[i])
    return S / M if M > 0 else np.asarray(problem.phi_k, float)


def _cold_start(nlp: HorizonNlp, checker: SafetyChecker, x0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """Initial guess without a previous plan: brake to a stop and stay (feasible from any safe state
    the previous step left, so IPOPT starts inside the constraints)."""
    ctrl = brake(u_prev, nlp.n, checker.a_dt)
    return nlp.pack(ctrl, checker.simulate(x0, ctrl))
