"""Robot-robot separation between the robots' executed segments of one round.

Robots replan at the same instant against each other's previous plans, so two of them can both move
into the same free space. After a round's solves the planner checks every pair's executed segments
here; conflicting robots re-solve in a fixed priority order against the others' *new* plans (and brake
if that does not clear it), which keeps the result independent of the order of the parallel solves.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ._nlp import NlpJob
from ._step import RobotStepper
from .base import brake
from .stats import SolverStats

SEPARATION_LOOKAHEAD_STEPS = 3      # conflicts are looked for this far past the executed segment
YIELD_SEPARATION_GAIN = 30.0        # without communication: the separation's weight in a yielding robot's re-solve


def segment_pair_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> np.ndarray:
    """Least distance between two points moving linearly over the same step: a0->a1 and b0->b1.

    Arrays (..., 2); the relative motion d(s) = (a0 - b0) + s ((a1 - a0) - (b1 - b0)), s in [0, 1].
    """
    d0 = a0 - b0
    dv = (a1 - a0) - (b1 - b0)
    vv = np.sum(dv * dv, axis=-1)
    s = np.where(vv > 1e-12, np.clip(-np.sum(d0 * dv, axis=-1) / np.maximum(vv, 1e-12), 0.0, 1.0), 0.0)
    closest = d0 + s[..., None] * dv
    return np.sqrt(np.sum(closest * closest, axis=-1))


def min_pair_distances(centres: np.ndarray) -> np.ndarray:
    """(N, N) least centre distance over the segments (N, m + 1, 2), between samples too (chords);
    inf on the diagonal."""
    n = len(centres)
    if centres.shape[1] < 2:
        out = np.linalg.norm(centres[:, None, 0] - centres[None, :, 0], axis=-1)
    else:
        a0, a1 = centres[:, None, :-1], centres[:, None, 1:]
        b0, b1 = centres[None, :, :-1], centres[None, :, 1:]
        out = segment_pair_distance(a0, a1, b0, b1).min(axis=-1)
    out[np.arange(n), np.arange(n)] = np.inf
    return out


def conflicts(centres: np.ndarray, min_distance_mm: float, start_distance: np.ndarray | None = None
              ) -> list[tuple[int, int]]:
    """Pairs (i < j) that come closer than min_distance_mm and closer than they started (a pair already
    too close at the round's start only conflicts if it closes in further)."""
    dist = min_pair_distances(centres)
    limit = np.full(dist.shape, float(min_distance_mm))
    if start_distance is not None:
        limit = np.minimum(limit, start_distance - 1e-6)
    i, j = np.nonzero(np.triu(dist < limit, k=1))
    return [(int(a), int(b)) for a, b in zip(i, j)]


def nearest_peers(poses: np.ndarray, i: int, count: int) -> np.ndarray:
    """Indices, ascending, of the `count` robots closest to robot i at the round's start (ties by
    index): the peers its NLP keeps clear of. A robot's NLP thus has a fixed size however large the fleet; the
    separation repair still checks every pair."""
    d = np.hypot(*(poses[:, :2] - poses[i, :2]).T)
    d[i] = np.inf
    return np.sort(np.argsort(d, kind="stable")[:count])


def repair_separation(problem, stepper: RobotStepper, x_now, u_prev, offsets, scales, jobs: list[NlpJob], decided,
                      plan_u, plan_x, warm, steps, rnd) -> SolverStats:
    """Robots replan at the same instant against each other's previous plans, so two may both head
    into the same free space. For each pair whose new plans, over the executed segment and a few steps
    beyond it, come closer than the separation (and closer than they already were), the robot that
    yields solves again against every peer's *new* plan, warm-started from its first answer; if that
    still conflicts, it brakes. With full communication the robot that yields is the one of lower
    priority this round (priorities rotate). Without communication every robot pursues the whole
    target, so robots often want the same spot. Not braking there let their plans cross (dog, 900 s:
    bodies overlapping, the twin's robots bumping and jamming). With rotating priorities they take
    turns to brake and stand each other off (dog, 300 s: planned dimple metric 0.016 against 0.0021).
    So there the higher robot index always yields (fixed priorities), and its re-solve weighs the
    separation YIELD_SEPARATION_GAIN times more, so that it makes way rather than brakes: with the
    plain weight the robots closed into a gridlock (dog, 900 s: all four standing from 300 s to 870 s,
    metric 0.048). Measured on dog, 900 s, planner seed 1: metric 2.8e-4 (3.2e-4 with crossing plans),
    no record under the separation, robots standing 5-7 % of the time; in the twin no bump, 4 of 4
    finished, 99.7 % placed. A 400 x 400 mm sheet with a target in one disc (4 robots, 120 s): gains
    1, 10, 30, 100 give metrics 0.023, 0.015, 0.013, 0.012 and robots standing 33-51 %, 14-22 %,
    14-27 %, 18-27 % of the time (crossing plans: 0.013, bodies 63.6 mm apart). The order is
    fixed, so the result does not depend on where the round's solves ran. Measured on club (full
    communication), 900 s, K = 24: no contacts, dimple metric 8.6e-6 (7.3e-6 without the repair, which
    left three body contacts of up to 3.8 mm).
    Returns the repair's solver counts."""
    nlp, checker = stepper.nlp, stepper.checker
    N = len(decided)
    limit = problem.separation_mm

    def centres(i, upto):
        cmd, states, _ = decided[i]
        return np.vstack([x_now[i][None, :2], states[:upto, :2]])

    start = min_pair_distances(np.stack([np.repeat(x_now[i][None, :2], 2, axis=0) for i in range(N)]))
    reach = min(nlp.n, steps + SEPARATION_LOOKAHEAD_STEPS)
    rotate = problem.communication == "full"
    braked: set[int] = set()
    stats = SolverStats()
    for _ in range(3 * N):
        pending = conflicts(np.stack([centres(k, reach) for k in range(N)]), limit, start)
        if not pending:
            return stats
        i, j = pending[0]
        order = sorted((i, j), key=(lambda r: (r - rnd) % N) if rotate else None, reverse=True)
        yielder = order[1] if order[0] in braked else order[0]
        if yielder in braked:
            return stats    # both already stopped: their remaining approach is braking distance only
        stats += SolverStats(separation_repairs=1)
        n = nlp.n
        peers = np.stack([decided[k][1][:n, :2] for k in nearest_peers(x_now, yielder, nlp.n_peers)])
        gain = 1.0 if rotate else YIELD_SEPARATION_GAIN
        params = nlp.params(x_now[yielder], u_prev[yielder], offsets[yielder], peers, scales[yielder] * gain)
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
            if any(0 in pair for pair in conflicts(segs, limit, start[np.ix_(idx, idx)])):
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
