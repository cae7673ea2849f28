"""One of four robots dies a third of the way through: what continuation planning saves. Prints a table.

    python3 bench/robot_loss.py                            # club, 180 s, seed 1 (about 10 min on one core)
    python3 bench/robot_loss.py --duration 300 --seed 2 --job jobs/dog.yaml

The job is compiled with its own planner and with raster. The digital twin (`ergoplan.sim`, the firmware's
own code, default conditions) then runs, per planner:

- uninterrupted: the whole plan;
- loss, no continuation: the last robot halts at a third of the duration, the others finish their plans
  (its share is left undone);
- loss, replan (own planner only): every robot halts there, as `ergoplan run --on-fault replan` pauses
  the fleet; `ergoplan replan` (`ergoplan.replan.write_continuation`) plans the remaining dimple budget
  for the three left from their logged poses, with the dimples already placed as history: with the
  ergodic planner around the lost robot left standing where it stopped (what `--on-fault replan` does:
  the tool cannot reach within a body and the clearance of its centre), and with it lifted off
  (`--lifted`) by the ergodic and the SMC planner; the twin runs that plan from where they stand, with
  the lost robot's body standing where the first run left it (`simulate(..., standing=)`: the others
  bump into it, and the contacts count) in the left-standing case, and without it when lifted off.

The figure is the ergodic metric (the plan's K, the job's target) of every dimple that really landed, the
twin's ground truth, over both runs where there are two. Target (issue 18): replan within 1.5x of the
uninterrupted run. Writes robot_loss.md and robot_loss.json to `--out` (bench/results).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "firmware"))

from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients  # noqa: E402
from ergoplan.job import load_job  # noqa: E402
from ergoplan.pipeline import compile_job  # noqa: E402
from ergoplan.plan import load_plan  # noqa: E402
from ergoplan.replan import write_continuation  # noqa: E402
from ergoplan.sim.runner import simulate, write_run  # noqa: E402

from bench.compare import relative_path  # noqa: E402

TARGET_RATIO = 1.5


def placed_metric(plan, points_mm: np.ndarray) -> float:
    """Ergodic metric of dimple points against the plan's target, at the plan's K."""
    basis = FourierBasis(plan.fourier_terms, plan.width_mm, plan.height_mm)
    return ergodic_metric(point_coefficients(points_mm, basis), density_coefficients(plan.target, basis), basis)


def landed(*runs) -> np.ndarray:
    """Where every dimple of these twin runs really landed, (N, 2) mm."""
    return np.concatenate([r.placed[:, 1:3] for run in runs for r in run.robots] or [np.zeros((0, 2))])


def row(name: str, plan, points: np.ndarray, planned: int, wall_s: float, uninterrupted: float | None,
        contacts: int) -> dict:
    metric = placed_metric(plan, points)
    return {"case": name, "placed": int(len(points)), "planned": planned, "metric": metric,
            "ratio": None if uninterrupted is None else metric / uninterrupted, "contacts": int(contacts),
            "wall_s": round(wall_s, 1)}


def planner_cases(plan_folder: Path, work: Path, seed: int, lost: int, halt_s: float, replan: bool) -> list[dict]:
    plan = load_plan(plan_folder)
    planned = plan.manifest.planned_dimples
    method = plan.manifest.method
    t0 = time.perf_counter()
    whole = simulate(plan, seed=seed)
    rows = [row(f"{method}: uninterrupted", plan, landed(whole), planned, time.perf_counter() - t0, None,
                whole.contacts)]
    base = rows[0]["metric"]
    t0 = time.perf_counter()
    alone = simulate(plan, seed=seed, halt_at_s={lost: halt_s})
    rows.append(row(f"{method}: robot {lost} lost, no continuation", plan, landed(alone), planned,
                    time.perf_counter() - t0, base, alone.contacts))
    if replan:
        t0 = time.perf_counter()
        first = simulate(plan, seed=seed, halt_at_s={r.robot_id: halt_s for r in plan.robots})
        logs = work / f"{method}-logs"
        write_run(first, logs)
        first_s = time.perf_counter() - t0
        kept = [r.robot_id for r in plan.robots if r.robot_id != lost]
        cases = [("ergodic", False), ("ergodic", True), ("smc", True)]
        for continuation, lifted in cases:
            t0 = time.perf_counter()
            rest_folder = work / f"{method}-rest-{continuation}-{lifted}.plan"
            write_continuation(plan_folder, logs, rest_folder, robot_ids=kept, method=continuation, lifted=lifted)
            standing = [] if lifted else [tuple(r.pose[-1]) for r in first.robots if r.robot_id == lost]
            rest = simulate(load_plan(rest_folder), seed=seed + 1, standing=standing)
            where = "lifted off" if lifted else "left standing"
            rows.append(row(f"{method}: robot {lost} lost ({where}), replan with {continuation} "
                            f"(the {len(kept)} left)", plan, landed(first, rest), planned,
                            first_s + time.perf_counter() - t0, base, first.contacts + rest.contacts))
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| case | dimples landed / planned | ergodic metric (landed) | / uninterrupted | contacts | wall s |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        ratio = "" if r["ratio"] is None else f"{r['ratio']:.2f}x"
        lines.append(f"| {r['case']} | {r['placed']} / {r['planned']} | {r['metric']:.3e} | {ratio} | {r['contacts']} "
                     f"| {r['wall_s']:g} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", type=Path, default=ROOT / "jobs" / "club.yaml")
    parser.add_argument("--duration", type=float, default=180.0, help="robot time of the plan, s")
    parser.add_argument("--seed", type=int, default=1, help="twin seed")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = parser.parse_args(argv)
    job = load_job(args.job, overrides={"dimpling.duration_s": args.duration})
    halt_s = args.duration / 3
    started, load_start = time.perf_counter(), os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for method in (job.plan.method, "raster"):
            folder = work / f"{method}.plan"
            t0 = time.perf_counter()
            compile_job(job, folder, method=method, checkpoint_every_s=None)
            print(f"  compiled {method} in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
            lost = max(r.robot_id for r in load_plan(folder).robots)
            rows += planner_cases(folder, work, args.seed, lost, halt_s, replan=method == job.plan.method)
    replans = [r for r in rows if "replan with" in r["case"]]
    raster_loss = next(r["ratio"] for r in rows if r["case"].startswith("raster:") and r["ratio"] is not None)
    summary = (f"{job.name}, {args.duration:g} s, twin seed {args.seed}, robot {lost} lost at {halt_s:g} s, against the "
               f"uninterrupted run's metric (target at most {TARGET_RATIO:g}x): "
               + "; ".join(f"{r['case'].split(': ', 1)[1]} {r['ratio']:.2f}x" for r in replans)
               + f"; no continuation {rows[1]['ratio']:.2f}x; raster with the same loss {raster_loss:.2f}x its own.")
    wall_s, load_end = time.perf_counter() - started, os.getloadavg()[0]
    summary += f" Whole bench {wall_s / 60:.0f} min wall, load average {load_start:.1f} at its start, {load_end:.1f} at its end."
    md = table(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "robot_loss.md").write_text(f"# One robot lost a third of the way through\n\n{summary}\n\n{md}\n")
    (args.out / "robot_loss.json").write_text(json.dumps(
        {"job": relative_path(args.job), "duration_s": args.duration, "seed": args.seed, "halt_s": halt_s,
         "lost_robot": lost, "target_ratio": TARGET_RATIO, "wall_s": round(wall_s, 1),
         "load_start": round(load_start, 2), "load_end": round(load_end, 2), "rows": rows}, indent=1) + "\n")
    print(summary)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
