"""The paper's simulation study at full length, and the collision-response comparison. Prints figures.

    python3 bench/experiment_paper.py paper [--trials 25] [--duration 120] [--cases club-full,...] [-o DIR]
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
import json
import sys
import time
from pathlib import Path

import numpy as np


def paper(args) -> None:
    """The trials of the selected cases, seed by seed across the cases (a run cut short covers every case
    evenly), each row appended to OUTPUT/rows.jsonl as it completes; cases already there are not run again
    (`--resume` is the default: run the same command to go on). Then results.json, trials.csv, figure.png
    and the issue's target figures."""
    from ergoplan.sim import experiment as ex

    out = Path(args.output)
    (out / "plans").mkdir(parents=True, exist_ok=True)
    settings = {"duration_s": args.duration}
    recorded = out / "paper.json"
    if recorded.exists() and json.loads(recorded.read_text()) != settings:
        sys.exit(f"bench: {recorded} records {recorded.read_text().strip()}, not {settings}: use another -o")
    recorded.write_text(json.dumps(settings) + "\n")
    rows_path = out / "rows.jsonl"
    rows = [json.loads(line) for line in rows_path.read_text().splitlines()] if rows_path.exists() else []
    done = {(r["objective"], r["communication"], r["seed"]) for r in rows}
    wanted = set(args.cases.split(",")) if args.cases else None
    todo = sorted((c for c in ex.cases(args.trials) if (c.objective, c.communication, c.seed) not in done
                   and (wanted is None or f"{c.objective}-{c.communication}" in wanted)),
                  key=lambda c: (c.seed, c.objective, c.communication))
    from ergoplan.sim.trials import default_workers, ordered_map

    if args.summary_only:
        todo = []
    t0 = time.perf_counter()
    workers = args.workers or default_workers()
    for i in range(0, len(todo), workers):
        chunk = todo[i:i + workers]
        for case, row in zip(chunk, ordered_map(ex.run_case, [(c, args.duration, str(out.resolve()), True)
                                                              for c in chunk], workers)):
            rows.append(row)
            with rows_path.open("a") as f:
                f.write(json.dumps(row) + "\n")
                print(f"{case.name}: finished {row['finished']}/{row['robots']}, placed {row['dimples_placed']} of "
                  f"{row['dimples_planned']}, contacts {row['contacts']} ({row['compile_s']:.0f} s compile, "
                  f"{row['simulate_s']:.0f} s twin)", flush=True)
    rows.sort(key=lambda r: (ex.OBJECTIVES.index(r["objective"]), ex.COMMUNICATION.index(r["communication"]),
                             r["seed"]))
    trials = max((sum(1 for r in rows if (r["objective"], r["communication"]) == k)
                  for k in {(r["objective"], r["communication"]) for r in rows}), default=0)
    result = {"trials": trials, "duration_s": args.duration, "robots": 4, "rows": rows,
              "cases": ex.summarize(rows)}
    paths = ex.write_results(result, out)
    print(f"paper experiment: {len(todo)} trials run now ({len(rows)} in all) x {args.duration:g} s, "
          f"wall {time.perf_counter() - t0:.0f} s")
    print(f"{'objective':10s} {'comm':5s} {'heterogeneity median [IQR]':>28s} {'performance median [IQR]':>28s} "
          f"{'placed E':>10s} {'finished':>9s}")
    for c in result["cases"]:
        h, p, e = c["heterogeneity"], c["performance"], c["ergodic_metric_placed"]
        print(f"{c['objective']:10s} {c['communication']:5s} {h['median']:18.4g} [{h['iqr']:.3g}] "
              f"{p['median']:18.4g} [{p['iqr']:.3g}] {e['median']:10.4g} {c['finished']:>9s}")
    print_targets(rows)
    print(f"figure: {paths['figure']}")


def print_targets(rows: list[dict]) -> None:
    """Issue 17's figures per case, medians over the trials: tracking p95 and max, trials that finished with
    no contact, placed fraction, as-built / planned dimple metric."""
    print(f"{'case':11s} {'trials':>6s} {'no contact, finished':>21s} {'placed':>8s} {'metric ratio':>13s} "
          f"{'track p95':>10s} {'track max':>10s}")
    for key in sorted({(r["objective"], r["communication"]) for r in rows}):
        sel = [r for r in rows if (r["objective"], r["communication"]) == key]
        clean = sum(r["finished"] == r["robots"] and r["contacts"] == 0 for r in sel)
        placed = np.median([r["dimples_placed"] / r["dimples_planned"] for r in sel])
        ratio = np.median([r["ergodic_metric_placed"] / r["ergodic_metric_planned"] for r in sel])
        p95 = np.median([r["tracking_error_p95_mm"] for r in sel])
        worst = np.median([r["tracking_error_max_mm"] for r in sel])
        print(f"{key[0] + '-' + key[1]:11s} {len(sel):6d} {clean:>15d} of {len(sel):<3d} {100 * placed:7.2f}% "
              f"{ratio:13.3f} {p95:8.2f} mm {worst:7.2f} mm")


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
    p.add_argument("--cases", default=None, help="comma-separated, e.g. club-full,dog-none (default: all four)")
    p.add_argument("--summary-only", action="store_true", help="run nothing: the figures of the rows recorded")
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
