"""The paper's simulation study at full length, and the collision-response comparison. Prints figures.

    python3 bench/experiment_paper.py paper [--trials 25] [--duration 120] [-o DIR]
    python3 bench/experiment_paper.py contacts [--seeds 20]
    python3 bench/experiment_paper.py bounce [--seeds 6] [--duration 300] [--heading-diffusion 0]

`paper` is `ergoplan experiment paper` with a longer run (the paper's were 900 s; the planner costs
about 45 ms per robot per planned second on one core, so 25 x 4 x 900 s is hours). `contacts` runs
forced collisions (two robots crossing at right angles at the same moment, then each rastering its own
band of a uniform target) once per seed in each contact mode and prints how many runs finished and the
median ergodic metric of the dimples placed. `bounce` runs the paper's own argument (robots whose
coverage comes from their straight-line motion, ergoplan.sim.decorrelation) in every contact mode and
prints the median and worst ergodic metric of their dimples.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def paper(args) -> None:
    from ergoplan.sim import experiment as ex

    t0 = time.perf_counter()
    result = ex.run_paper(Path(args.output), args.trials, args.duration, args.workers)
    paths = ex.write_results(result, Path(args.output))
    print(f"paper experiment: {args.trials} trials x {args.duration:g} s, wall {time.perf_counter() - t0:.0f} s")
    print(f"{'objective':10s} {'comm':5s} {'heterogeneity median [IQR]':>28s} {'performance median [IQR]':>28s} "
          f"{'placed E':>10s} {'finished':>9s}")
    for c in result["cases"]:
        h, p, e = c["heterogeneity"], c["performance"], c["ergodic_metric_placed"]
        print(f"{c['objective']:10s} {c['communication']:5s} {h['median']:18.4g} [{h['iqr']:.3g}] "
              f"{p['median']:18.4g} [{p['iqr']:.3g}] {e['median']:10.4g} {c['finished']:>9s}")
    print(f"figure: {paths['figure']}")


def contacts(args) -> None:
    from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
    from ergoplan.sim.conditions import CONTACT_MODES, Conditions
    from ergoplan.sim.runner import simulate
    from ergoplan.sim.synthetic import box_target, crossing_pair, plan_from_trajectories

    trajectories, bands = crossing_pair(400.0)
    target = sum(box_target(400.0, 400.0, b) for b in bands)
    plan = plan_from_trajectories(trajectories, 400.0, 400.0, target=target)
    basis = FourierBasis(12, 400.0, 400.0)
    phi = density_coefficients(target, basis)
    planned = np.concatenate([r.dimples[:, 1:] for r in plan.robots])
    print(f"forced right-angle crossing, 2 robots, {len(planned)} planned dimples, planned E "
          f"{ergodic_metric(point_coefficients(planned, basis), phi, basis):.4f}")
    for mode in CONTACT_MODES:
        e, done, bumps, placed = [], 0, [], []
        for seed in range(args.seeds):
            run = simulate(plan, Conditions(contact=mode), seed=seed)
            p = np.concatenate([r.placed[:, 1:] for r in run.robots])
            e.append(ergodic_metric(point_coefficients(p, basis), phi, basis))
            done += all(r.finished for r in run.robots)
            bumps.append(sum(r.bumps for r in run.robots))
            placed.append(len(p))
        print(f"{mode:9s} finished {done:2d}/{args.seeds}  placed-dimple E median {np.median(e):.4f} "
              f"(IQR {np.subtract(*np.percentile(e, [75, 25])):.4f})  dimples median {np.median(placed):.0f}  "
              f"bumps median {np.median(bumps):.0f}")


def bounce(args) -> None:
    """The paper's collision argument on bounce coverage (ergoplan.sim.decorrelation): robots whose
    coverage comes from their own straight-line motion, in every contact mode."""
    from ergoplan.sim.decorrelation import MODES, Study, run_study

    study = Study(heading_diffusion_rad2_s=args.heading_diffusion)
    print(f"bounce coverage: {study.robots} robots of {study.diameter_mm:g} mm in a {study.arena_mm:g} mm arena, "
          f"uniform target, {args.duration:g} s, {args.seeds} seeds, heading diffusion "
          f"{study.heading_diffusion_rad2_s:g} rad^2/s")
    print(f"{'mode':9s} {'E median':>9s} {'E max':>9s} {'E median at 1/4':>16s} {'bumps median':>13s}")
    for mode in MODES:
        runs = [run_study(study, mode, seed, args.duration) for seed in range(args.seeds)]
        late = [r.metric(study) for r in runs]
        early = [r.metric(study, args.duration / 4) for r in runs]
        print(f"{mode:9s} {np.median(late):9.4f} {np.max(late):9.4f} {np.median(early):16.4f} "
              f"{np.median([r.bumps for r in runs]):13.0f}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("paper")
    p.add_argument("--trials", type=int, default=25)
    p.add_argument("--duration", type=float, default=120.0)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("-o", "--output", default="bench-experiment-paper")
    c = sub.add_parser("contacts")
    c.add_argument("--seeds", type=int, default=20)
    b = sub.add_parser("bounce")
    b.add_argument("--seeds", type=int, default=6)
    b.add_argument("--duration", type=float, default=300.0)
    b.add_argument("--heading-diffusion", type=float, default=0.0, help="rad^2/s")
    args = parser.parse_args(argv)
    {"paper": paper, "contacts": contacts, "bounce": bounce}[args.what](args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
