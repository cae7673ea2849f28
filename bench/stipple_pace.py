"""Where a stipple plan's time goes, per robot: firing periods spent turning, driving, holding for the
firing instant, waiting for other robots, and idle at the end. Prints a table.

    python3 bench/stipple_pace.py                                # club, 120 s, the planner's defaults
    python3 bench/stipple_pace.py --job jobs/dog.yaml --fit-rounds 1 --first-fraction 1.0

Each plan step is read from the planned trajectory alone (not from the planner's own bookkeeping): a
step whose wheels turn the same way drives (a hop, or the drive back to the start), one whose wheels
turn opposite turns in place, a still step before the robot's last move holds for the firing instant
when a firing step follows it before any drive (the firing grid), else waits (for other robots: a lone
robot never waits), and the still steps after its last move are idle at the end. Figures in firing
periods (steps x timestep x rate).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ergoplan.density import compile_density  # noqa: E402
from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients  # noqa: E402
from ergoplan.job import load_job  # noqa: E402
from ergoplan.pipeline import build_problem  # noqa: E402
from ergoplan.planners.base import wheel_speeds  # noqa: E402
from ergoplan.planners.stipple import StippleSettings, plan  # noqa: E402

KINDS = ("turn", "drive", "hold", "wait", "idle")


def step_kinds(wheels: np.ndarray, tool_on: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """The kind (index into KINDS) of each plan step (m,) from its wheel speeds (m, 2) and the tool flag
    of its record (m,)."""
    m = len(wheels)
    moving = np.abs(wheels).max(axis=1) > eps
    driving = moving & (np.abs(wheels[:, 0] + wheels[:, 1]) > eps)
    kinds = np.where(driving, 1, 0)
    last_move = int(np.flatnonzero(moving)[-1]) if moving.any() else -1
    fire_next = False                      # walking back: a firing step comes before the next drive
    for k in range(m - 1, -1, -1):
        if driving[k]:
            fire_next = False
        if tool_on[k]:
            fire_next = True
        if not moving[k]:
            kinds[k] = 4 if k > last_move else (2 if fire_next else 3)
    return kinds


def breakdown(problem, result) -> list[dict]:
    """Per robot: dimples fired and the firing periods of each kind."""
    per_period = problem.timestep_s * problem.rate_hz
    rows = []
    for tr in result.trajectories:
        wheels = wheel_speeds(tr, problem.robot)[:-1]
        kinds = step_kinds(wheels, tr.tool_on[:-1])
        row = {"dimples": len(tr.dimples)}
        row.update({k: float(np.count_nonzero(kinds == i)) * per_period for i, k in enumerate(KINDS)})
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--job", default=str(ROOT / "jobs" / "club.yaml"))
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--fit-rounds", type=int, default=StippleSettings().fit_rounds)
    ap.add_argument("--first-fraction", type=float, default=StippleSettings().first_fraction)
    args = ap.parse_args(argv)
    job = load_job(args.job, overrides={"dimpling.duration_s": args.duration, "plan.method": "stipple"})
    problem = build_problem(job, compile_density(job))
    settings = StippleSettings(fit_rounds=args.fit_rounds, first_fraction=args.first_fraction)
    started = time.perf_counter()
    result = plan(problem, settings=settings)
    wall_s = time.perf_counter() - started
    rows = breakdown(problem, result)
    budget = int(problem.duration_s * problem.rate_hz + 1e-9) * problem.n_robots
    print(f"{job.name}, {args.duration:g} s, {problem.n_robots} robots: {sum(r['dimples'] for r in rows)} "
          f"dimples of a budget of {budget}, {result.unreached_dimples} unreached, wall {wall_s:.1f} s")
    print("robot  dimples  " + "  ".join(f"{k:>6}" for k in KINDS) + "   (firing periods)")
    for i, r in enumerate(rows):
        print(f"{i + 1:5d}  {r['dimples']:7d}  " + "  ".join(f"{r[k]:6.1f}" for k in KINDS))
    total = {k: sum(r[k] for r in rows) for k in KINDS}
    print(f"{'all':>5}  {sum(r['dimples'] for r in rows):7d}  " + "  ".join(f"{total[k]:6.1f}" for k in KINDS))
    points = np.concatenate([tr.dimples[:, 1:3] for tr in result.trajectories])
    grid = problem.target_density
    for K in (24, 64):
        basis = FourierBasis(K, problem.width_mm, problem.height_mm)
        metric = ergodic_metric(point_coefficients(points, basis), density_coefficients(grid, basis), basis)
        print(f"dimple metric at K = {K}: {metric:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
