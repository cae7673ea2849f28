"""Benchmark of the planner core on the reference job (club, 4 robots, 500 x 500 mm, 900 s).

    python3 bench/compile_core.py [--duration 900] [--K 24] [--comm full|none|both] [--method ergodic]
                                  [--workers 2] [--repeat 3] [--no-smc] [--synthetic]

Loads jobs/club.yaml through ergoplan.job / ergoplan.density when they work, else builds the same
job from a synthetic club (three discs and a stem). Prints wall time, solves, ms per solve, failures,
the dimple-set and trajectory metrics, heterogeneity, mean speed, the closest approach of two robot
centres, robot time over wall time, the load average (the machine is shared: compare quiet runs),
and the ratio of SMC-with-sharing's dimple metric to this run's (the quality target is >= 3).
The plan is deterministic, so `--repeat N` times the same work N times and reports the best wall time
(this machine's speed varies by up to 40 % from minute to minute) with all N; the compiled oracles'
cache is warmed before timing (a first compile of a new NLP costs about 6 s more).
`--comm both` runs full then none (SMC once).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ergoplan.ergodic import FourierBasis, density_coefficients  # noqa: E402
from ergoplan.planners.base import PlanningProblem, RobotModel, plan_metrics, problem_from_polygons  # noqa: E402

SAFE = [[40, 40], [460, 40], [460, 460], [40, 460]]
STARTS_DEG = [[60, 60, 0], [440, 60, 90], [440, 440, 180], [60, 440, 270]]


def synthetic_club(n: int = 250, size_mm: float = 500.0) -> np.ndarray:
    """A club: three discs and a stem, dense (1) on a 0.02 floor, on an n x n cell-centred grid."""
    c = (np.arange(n) + 0.5) * size_mm / n
    X, Y = np.meshgrid(c, c)
    disc = lambda x, y, r: (X - x) ** 2 + (Y - y) ** 2 <= r * r  # noqa: E731
    club = disc(250, 330, 80) | disc(170, 215, 80) | disc(330, 215, 80)
    club |= (np.abs(X - 250) <= 18) & (Y >= 100) & (Y <= 250)
    club |= (np.abs(X - 250) <= 60 - 0.4 * (Y - 90)) & (Y >= 90) & (Y <= 120)
    return np.where(club, 1.0, 0.02)


def reference_problem(duration_s: float, K: int, comm: str, synthetic: bool) -> tuple[PlanningProblem, str]:
    if not synthetic:
        try:
            from ergoplan.density import compile_density
            from ergoplan.job import load_job
            from ergoplan.pipeline import build_problem
            job = load_job(ROOT / "jobs" / "club.yaml")
            density = compile_density(job)
            problem = build_problem(job, density)
            basis = FourierBasis(K, problem.width_mm, problem.height_mm)
            problem = dataclasses.replace(problem, basis=basis, phi_k=density_coefficients(density.values, basis),
                                          duration_s=duration_s, communication=comm)
            return problem, "jobs/club.yaml"
        except Exception as exc:  # the job loader is another module's; fall back to the same job built here
            print(f"(club.yaml not loadable: {exc!r}; using the synthetic club)", file=sys.stderr)
    robot = RobotModel(29.6, 75.0, 200.0, 75.0, (0.0, 0.0))
    starts = np.array(STARTS_DEG, float)
    starts[:, 2] = np.deg2rad(starts[:, 2])
    problem = problem_from_polygons(500, 500, SAFE, (), 2.0, synthetic_club(), K, robot, starts,
                                    duration_s=duration_s, timestep_s=0.2, horizon_s=2.0, execute_s=1.0,
                                    rate_hz=3.9, communication=comm, seed=1, sdf_grid_mm=2.0)
    return problem, "synthetic club"


def _mean_speed(result) -> float:
    return float(np.mean(np.concatenate([np.abs(t.speed_mm_s[:-1]) for t in result.trajectories])))


def _closest_mm(result) -> float:
    centres = [t.pose[:, :2] for t in result.trajectories]
    pairs = [np.linalg.norm(a - b, axis=1).min() for i, a in enumerate(centres) for b in centres[i + 1:]]
    return float(min(pairs)) if pairs else float("nan")


def run_one(args, comm: str):
    problem, source = reference_problem(args.duration, args.K, comm, args.synthetic)
    print(f"reference job: {source}, {problem.n_robots} robots, {problem.width_mm:g} x {problem.height_mm:g} mm, "
          f"{problem.duration_s:g} s, step {problem.timestep_s:g} s, K={problem.basis.K}, "
          f"comm={problem.communication}, method={args.method}")
    load0 = os.getloadavg()[0]
    cpu0 = os.times()
    if args.method == "ergodic":
        from ergoplan.planners._nlp import HorizonNlp
        from ergoplan.planners.ergodic import ErgodicSettings, plan
        HorizonNlp(problem, ErgodicSettings().nlp)      # the compiled oracles' cache, warm before timing
        run = lambda: plan(problem, settings=ErgodicSettings(workers=args.workers))  # noqa: E731
    else:
        from ergoplan.planners.smc import plan
        run = lambda: plan(problem)  # noqa: E731
    walls = []
    for _ in range(args.repeat):       # the same plan each time (deterministic): the spread is the machine's
        t0 = time.perf_counter()
        result = run()
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    cpu1 = os.times()
    cpu = sum(getattr(cpu1, f) - getattr(cpu0, f) for f in ("user", "system", "children_user", "children_system"))
    m = plan_metrics(result, problem)
    s = result.stats
    robot_time = problem.duration_s * problem.n_robots
    runs = ", ".join(f"{w:.1f}" for w in walls)
    print(f"wall time        {wall:8.2f} s   (best of {len(walls)}: {runs} s; median {np.median(walls):.1f} s; load "
          f"average {load0:.2f} at start, {os.getloadavg()[0]:.2f} at end, {os.cpu_count()} cores)")
    cpu /= len(walls)
    print(f"cpu time         {cpu:8.2f} s   (per run, this process and its finished workers; "
          f"{1000 * cpu / max(s.solves, 1):.1f} ms per solve)")
    print(f"solves           {s.solves:8d}   ({1000 * wall / max(s.solves, 1):.1f} ms per solve incl. bookkeeping, "
          f"{s.mean_iterations:.1f} IPOPT iterations)")
    print(f"failures         {s.failures:8d}   (shift {s.fallbacks_shift}, stop {s.fallbacks_stop})")
    print(f"dimples          {m.dimples:8d}")
    print(f"dimple metric    {m.dimple_metric:10.3e}")
    print(f"trajectory metric{m.trajectory_metric:10.3e}")
    print(f"heterogeneity    {m.heterogeneity:8.4f}")
    print(f"mean speed       {_mean_speed(result):8.1f} mm/s; closest robot centres {_closest_mm(result):.1f} mm")
    print(f"robot time/wall  {robot_time / wall:8.1f}x   (job time/wall {problem.duration_s / wall:.1f}x)")
    return problem, m


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=900.0)
    ap.add_argument("--K", type=int, default=24)
    ap.add_argument("--comm", choices=("full", "none", "both"), default="full")
    ap.add_argument("--method", choices=("ergodic", "smc"), default="ergodic")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-smc", action="store_true", help="skip the SMC comparison run")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the same plan; the best is reported")
    ap.add_argument("--synthetic", action="store_true", help="do not try jobs/club.yaml")
    args = ap.parse_args(argv)

    comms = ("full", "none") if args.comm == "both" else (args.comm,)
    metrics = {}
    for comm in comms:
        problem, m = run_one(args, comm)
        metrics[comm] = m.dimple_metric
    if not args.no_smc and args.method == "ergodic":
        from ergoplan.planners.smc import plan as smc_plan
        t1 = time.perf_counter()
        smc = smc_plan(dataclasses.replace(problem, communication="full"))
        ms = plan_metrics(smc, problem)
        ratios = ", ".join(f"{comm} {ms.dimple_metric / value:.2f}" for comm, value in metrics.items())
        print(f"SMC (sharing)    dimple metric {ms.dimple_metric:.3e} in {time.perf_counter() - t1:.1f} s "
              f"(mean speed {_mean_speed(smc):.1f} mm/s); ratio SMC/ours: {ratios} (target >= 3)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
