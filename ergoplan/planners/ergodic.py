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

Finishing window (`finish_s`, 20 s; `replan_window` below): a 2 s horizon leaves the metric at the
run's end wherever the last strokes happen to take it (dog, 900 s: between 1.0e-5 and 1.9e-5 over
the last 20 s). The last `finish_s` are planned by the receding horizon as usual, held back, and then
re-planned on the exact final metric, every robot's whole window as one NLP, and only then written.
Measured on the reference job and dog (900 s, three start variants each: bench/variants.py), the
final dimple metric falls from 4.7/9.1/6.1e-6 to 3.7/6.3/5.4e-6 on club and from 1.10/1.90/0.86e-5
to 0.89/0.94/0.70e-5 on dog, for about 4 s of planning (a Gauss-Seidel turn of one robot at a time
gave nearly the same figures in twice the time).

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

import dataclasses
import hashlib
import pickle
import time
from dataclasses import dataclass, field, replace

import numpy as np
import shapely

from ..ergodic import ergodic_metric, sums_per_robot
from ..files import atomic_write_bytes
from ._nlp import HorizonNlp, NlpJob, NlpSettings
from ._separation import conflicts, min_pair_distances
from ._step import ACCEPT_STATUS, FinishTask, RobotStepper, StepTask
from .output import PlanOutput
from .pool import make_pool
from .base import (PlanningError, PlanningProblem, PlanResult, Progress, SafetyChecker, SolverStats, brake,
                   check_start, segment_dimples, tool_point, tool_step_length_mm)

METHOD = "ergodic"
CHECKPOINT_FORMAT = "ergoplan-checkpoint/4"      # 4: the solver counts are a SolverStats (3: a dict)
SEPARATION_LOOKAHEAD_STEPS = 3      # conflicts are looked for this far past the executed segment
FINISH_GROUP = 2                    # robots whose finishing solves run side by side

@dataclass(frozen=True)
class ErgodicSettings:
    """Planner options: the NLP's tuning, how many worker processes solve a round's robots, the
    history gain (alpha) with an optional cap on the known time it scales, and whether the separation
    weight follows the ergodic term (see the module docstring)."""

    nlp: NlpSettings = field(default_factory=NlpSettings)
    workers: int = 1
    history_cap_s: float | None = None
    history_gain: float = 20.0
    scale_separation: bool = False
    cluster: str | None = None
    repair_separation: bool = True
    checkpoint: str | None = None        # file the run's state is saved to between rounds
    checkpoint_every_s: float = 60.0     # wall time between saves
    resume: bool = False                 # start from `checkpoint` instead of the beginning
    finish_s: float = 20.0               # the last finish_s are re-planned on the final metric (0: off)
    finish_passes: int = 2               # ... in this many turns of every robot
    finish_iter: int = 20                # ... each a solve capped at this many iterations


@dataclass
class _State:
    """What a run carries from one round to the next; a checkpoint is this state, pickled, with the
    output's (its sums and where its files end). A solve is a pure function of its inputs, so a run
    resumed from it ends with the same files. Nothing here grows with the run's length."""

    rnd: int
    x_now: np.ndarray          # (N, 3) poses at the round's start
    tool_last: np.ndarray      # (N,) tool flag of the last executed step
    hist_sum: np.ndarray       # (N, K, K) time-weighted tool-on coefficient sums
    hist_time: np.ndarray      # (N,)
    u_prev: np.ndarray         # (N, 2)
    plan_u: list               # current plan per robot: controls (n, 2) from the round's start
    plan_x: list               # ... and the states (n, 3) after each step
    warm: list
    stats: SolverStats
    output: dict | None = None

    @classmethod
    def initial(cls, problem: PlanningProblem) -> "_State":
        """A fresh run; a continuation's history (problem.prior_coefficients over prior_time_s) is known
        history from the start: shared out equally with full communication (the collective sum is the
        whole prior), each robot's own without (each was told, offline, what had been placed)."""
        N, K = problem.n_robots, problem.basis.K
        hist_sum, hist_time = np.zeros((N, K, K)), np.zeros(N)
        prior_s = float(problem.prior_time_s) if problem.prior_coefficients is not None else 0.0
        if prior_s > 0:
            share = prior_s / N if problem.communication == "full" else prior_s
            hist_sum += share * np.asarray(problem.prior_coefficients, float)
            hist_time += share
        return cls(0, np.array(problem.start_poses, float), np.zeros(N, dtype=bool), hist_sum,
                   hist_time, np.zeros((N, 2)), [None] * N, [None] * N, [None] * N, SolverStats())


def run_fingerprint(problem: PlanningProblem, settings: ErgodicSettings) -> str:
    """Hash of what the plan depends on (not where it is solved or how often it is saved), from the
    values themselves: pickle's bytes also depend on which equal objects happen to be shared and on
    state a geometry carries (a prepared region), so the same job could fingerprint differently."""
    relevant = replace(settings, workers=1, cluster=None, checkpoint=None, resume=False, checkpoint_every_s=0.0)
    return hashlib.sha256(repr(_canonical((problem, relevant))).encode()).hexdigest()


def _canonical(value):
    """A plain, deterministic description of a value: dataclasses field by field, arrays by their bytes."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value).__name__,) + tuple((f.name, _canonical(getattr(value, f.name)))
                                               for f in dataclasses.fields(value))
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return ("array", str(data.dtype), data.shape, hashlib.sha256(data.tobytes()).hexdigest())
    if isinstance(value, shapely.Geometry):
        return ("geometry", shapely.to_wkb(value, hex=True))
    if isinstance(value, (list, tuple)):
        return tuple(_canonical(v) for v in value)
    if isinstance(value, dict):
        return tuple(sorted((str(k), _canonical(v)) for k, v in value.items()))
    if isinstance(value, (bool, int, float, str, type(None))):
        return value
    raise TypeError(f"run_fingerprint: no canonical form for {type(value).__name__}")


def save_checkpoint(path: str, fingerprint: str, state: _State) -> None:
    """Written to a temporary file and renamed: an interrupt never leaves half a checkpoint."""
    atomic_write_bytes(path, pickle.dumps({"format": CHECKPOINT_FORMAT, "fingerprint": fingerprint,
                                           "state": state}, protocol=4))


def load_checkpoint(path: str, fingerprint: str) -> _State:
    """The saved state, if it is a checkpoint of this very problem and these settings."""
    try:
        with open(path, "rb") as fh:
            saved = pickle.load(fh)
    except FileNotFoundError:
        raise PlanningError(f"{path}: no checkpoint to resume from") from None
    except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ValueError) as exc:
        raise PlanningError(f"{path}: not a readable checkpoint ({exc})") from None
    if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
        raise PlanningError(f"{path}: not an ergoplan checkpoint of this version")
    if saved["fingerprint"] != fingerprint:
        raise PlanningError(f"{path}: the checkpoint is of a different job or planner settings")
    return saved["state"]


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
    state = load_checkpoint(settings.checkpoint, fingerprint) if settings.resume else _State.initial(problem)
    if settings.resume:
        output.restore(state.output)
    hist_sum, hist_time, u_prev = state.hist_sum, state.hist_time, state.u_prev
    plan_u, plan_x, warm = state.plan_u, state.plan_x, state.warm
    saved_at = time.perf_counter()

    rounds = -(-total // E)
    window = finishing_window(problem, settings)
    k_window = total - window
    held, at_window = [], None        # the window's rounds, emitted after its re-planning
    for rnd in range(state.rnd, rounds):
        k0 = rnd * E
        steps = min(E, total - k0)
        x_now = state.x_now
        if window and k0 == k_window:
            at_window = (x_now.copy(), u_prev.copy(), hist_sum.copy(), hist_time.copy())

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
            state.stats += _repair_separation(problem, stepper, x_now, u_prev, offsets, scales, jobs, decided,
                                              plan_u, plan_x, warm, steps, rnd)
        seg_wheels = np.stack([decided[i][0][:steps] for i in range(N)])
        seg_poses = np.concatenate([x_now[:, None], np.stack([decided[i][1][:steps] for i in range(N)])], axis=1)
        seg_tool = np.array([bool(decided[i][2]) for i in range(N)])
        seg_tools = np.repeat(seg_tool[:, None], steps, axis=1)
        if at_window is None:
            output.add_steps(k0, seg_poses, seg_wheels, seg_tools)
        else:
            held.append((seg_poses, seg_wheels, seg_tools))
        u_prev[:] = seg_wheels[:, -1]
        pts = tool_point(seg_poses[:, 1:], robot.tool_offset_mm)
        hist_sum += (dt * seg_tool)[:, None, None] * sums_per_robot(pts, basis)
        hist_time += dt * steps * seg_tool
        state.x_now, state.tool_last = seg_poses[:, -1].copy(), seg_tool
        state.rnd = rnd + 1
        if settings.checkpoint and at_window is None and time.perf_counter() - saved_at >= settings.checkpoint_every_s:
            state.output = output.snapshot()
            save_checkpoint(settings.checkpoint, fingerprint, state)
            saved_at = time.perf_counter()
        if progress is not None:
            done = (k0 + steps) * dt
            metric = ergodic_metric(hist_sum.sum(0) / hist_time.sum(), phi, basis) \
                if hist_time.sum() > 0 else float("nan")
            progress(done, problem.duration_s, metric)

    if held:
        poses = np.concatenate([held[0][0][:, :1]] + [seg[0][:, 1:] for seg in held], axis=1)
        wheels = np.concatenate([seg[1] for seg in held], axis=1)
        tools = np.concatenate([seg[2] for seg in held], axis=1)
        poses, wheels, window_stats = replan_window(problem, stepper, pool, settings, at_window,
                                                    (output.dimple_sums.copy(), output.dimple_counts.copy()),
                                                    poses, wheels, tools)
        state.stats += window_stats
        output.add_steps(k_window, poses, wheels, tools)
        state.x_now = poses[:, -1].copy()
    # last record: tool flag as it would be for a next step
    tools_end = tool_point(state.x_now, robot.tool_offset_mm)
    output.finish(state.x_now, state.tool_last & (checker.distance(tools_end) >= 0))
    return state.stats


def finishing_window(problem: PlanningProblem, settings: ErgodicSettings) -> int:
    """Steps of the finishing window: `finish_s` rounded up to whole rounds (it starts at a round's
    start); 0 (no window) when off, shorter than the horizon, or longer than a fifth of the run."""
    E, total = problem.execute_steps, problem.steps
    if settings.finish_s <= 0:
        return 0
    steps = E * -(-int(round(settings.finish_s / problem.timestep_s)) // E)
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


def _repair_separation(problem, stepper: RobotStepper, x_now, u_prev, offsets, scales, jobs: list[NlpJob], decided, plan_u,
                       plan_x, warm, steps, rnd) -> SolverStats:
    """Robots replan at the same instant against each other's previous plans, so two may both head
    into the same free space. For each pair whose new plans, over the executed segment and a few steps
    beyond it, come closer than the separation (and closer than they already were), the robot of lower
    priority this round (priorities rotate) solves again against every peer's *new* plan, warm-started
    from its first answer; with full communication, if that still conflicts, it brakes. Without
    communication the robots share one goal and braking makes them stand each other off for good
    (measured on club, 120 s: dimple metric 0.15 against 0.0012), so there the re-plan is kept. The order is fixed, so the result does
    not depend on where the round's solves ran. Measured on club, 900 s, K = 24: no contacts, dimple
    metric 8.6e-6 (7.3e-6 without the repair, which left three body contacts of up to 3.8 mm).
    Returns the repair's solver counts."""
    nlp, checker = stepper.nlp, stepper.checker
    N = len(decided)
    limit = problem.separation_mm

    def centres(i, upto):
        cmd, states, _ = decided[i]
        return np.vstack([x_now[i][None, :2], states[:upto, :2]])

    start = min_pair_distances(np.stack([np.repeat(x_now[i][None, :2], 2, axis=0) for i in range(N)]))
    reach = min(nlp.n, steps + SEPARATION_LOOKAHEAD_STEPS)
    may_brake = problem.communication == "full"
    braked: set[int] = set()
    stats = SolverStats()
    for _ in range(3 * N):
        pending = conflicts(np.stack([centres(k, reach) for k in range(N)]), limit, start)
        if not pending:
            return stats
        i, j = pending[0]
        order = sorted((i, j), key=lambda r: (r - rnd) % N, reverse=True)
        yielder = order[1] if order[0] in braked else order[0]
        if yielder in braked:
            return stats    # both already stopped: their remaining approach is braking distance only
        stats += SolverStats(separation_repairs=1)
        n = nlp.n
        peers = np.stack([decided[k][1][:n, :2] for k in nearest_peers(x_now, yielder, nlp.n_peers)])
        params = nlp.params(x_now[yielder], u_prev[yielder], offsets[yielder], peers, scales[yielder])
        first_cmd, first_states, _ = decided[yielder]
        job = replace(jobs[yielder], params=params, w0=nlp.pack(first_cmd, first_states),
                      lam_x0=np.zeros(nlp.nw), lam_g0=np.zeros(nlp.ng))
        sol = nlp.solve(job, max_iter=nlp.settings.repair_iter)
        stats += SolverStats(solves=1, iterations=sol.iterations)
        tool = decided[yielder][2]
        accepted = stepper.checked(sol.w, sol.status, x_now[yielder], u_prev[yielder], steps, tool)
        candidate = None if accepted is None else (*accepted, tool)
        if candidate is not None:
            saved = decided[yielder]
            decided[yielder] = candidate
            others = [k for k in range(N) if k != yielder]
            segs = np.stack([centres(yielder, reach)] + [centres(k, reach) for k in others])
            idx = [yielder] + others
            if may_brake and any(0 in pair for pair in conflicts(segs, limit, start[np.ix_(idx, idx)])):
                decided[yielder] = saved
                candidate = None
        if candidate is None:
            cmd = brake(u_prev[yielder], nlp.n, checker.a_dt)
            states = checker.simulate(x_now[yielder], cmd)
            if not checker.safe(x_now[yielder], cmd[:steps], states[:steps], tool):
                tool = False
            candidate = (cmd, states, tool)
            stats += SolverStats(separation_brakes=1)
            decided[yielder] = candidate
            braked.add(yielder)
        cmd, states, _ = candidate
        plan_u[yielder], plan_x[yielder] = cmd, states
        warm[yielder] = None
    return stats


def nearest_peers(poses: np.ndarray, i: int, count: int) -> np.ndarray:
    """Indices, ascending, of the `count` robots closest to robot i at the round's start (ties by
    index): the peers its NLP keeps clear of. A robot's NLP thus has a fixed size however large the fleet; the
    separation repair still checks every pair."""
    d = np.hypot(*(poses[:, :2] - poses[i, :2]).T)
    d[i] = np.inf
    return np.sort(np.argsort(d, kind="stable")[:count])


def known_offset(S: np.ndarray, known_s: float, phi: np.ndarray, horizon_s: float,
                 settings: ErgodicSettings) -> np.ndarray:
    """The NLP's P = alpha (S - phi M) / T_h - phi for known sums S over known_s = M seconds; alpha is
    the history gain, reduced so that alpha M <= gain * cap when a cap is set."""
    alpha = settings.history_gain
    if settings.history_cap_s is not None and known_s > settings.history_cap_s:
        alpha *= settings.history_cap_s / known_s
    return alpha * (S - phi * known_s) / horizon_s - phi


def _cold_start(nlp: HorizonNlp, checker: SafetyChecker, x0: np.ndarray, u_prev: np.ndarray) -> np.ndarray:
    """Initial guess without a previous plan: brake to a stop and stay (feasible from any safe state
    the previous step left, so IPOPT starts inside the constraints)."""
    ctrl = brake(u_prev, nlp.n, checker.a_dt)
    return nlp.pack(ctrl, checker.simulate(x0, ctrl))
