"""The issue's target (ergodic full <= 1/3 of smc full on club and dog) over start variants. Prints figures.

    python3 bench/variants.py [--jobs club,dog] [--variants 3] [--out bench/results]

The dimple metric at the end of a 900 s run swings with the last minutes' paths (for SMC about 2x over
the last tenth of a run), so one run per planner is a noisy ratio. Here each job runs from
`--variants` starts: the shipped one (variant 0) and the same robots with every start heading turned
by 0.7 v rad (v = 1, 2, ...). For each variant and planner: the dimple metric at K and the wall time;
per job, the SMC/ergodic ratio per variant and the ratio of the medians. Writes variants.md to --out.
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
from ergoplan.job import load_job  # noqa: E402
from ergoplan.pipeline import build_problem, planner_for  # noqa: E402
from ergoplan.planners.base import plan_metrics  # noqa: E402

HEADING_STEP_DEG = 0.7 * 180.0 / np.pi


def variant_problem(name: str, v: int):
    job = load_job(ROOT / "jobs" / f"{name}.yaml")
    if v:
        starts = [[x, y, (h + v * HEADING_STEP_DEG) % 360.0] for x, y, h in
                  ((s[0], s[1], np.degrees(s[2])) for s in job.robots.start)]
        job = load_job(ROOT / "jobs" / f"{name}.yaml", overrides={"robots.start": starts})
    return build_problem(job, compile_density(job))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--jobs", default="club,dog")
    ap.add_argument("--variants", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args()
    lines = ["| job | variant | ergodic-full E | ergodic wall s | smc-full E | smc wall s | smc / ergodic |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    summary = []
    for name in args.jobs.split(","):
        figures = {"ergodic": [], "smc": []}
        for v in range(args.variants):
            problem = variant_problem(name, v)
            row = {}
            for method in ("ergodic", "smc"):
                t0 = time.perf_counter()
                result = planner_for(method)(problem)
                row[method] = (plan_metrics(result, problem).dimple_metric, time.perf_counter() - t0)
                figures[method].append(row[method][0])
            ratio = row["smc"][0] / row["ergodic"][0]
            print(f"{name:9s} variant {v}: ergodic {row['ergodic'][0]:.3e} ({row['ergodic'][1]:.1f} s)  smc "
                  f"{row['smc'][0]:.3e} ({row['smc'][1]:.1f} s)  smc/ergodic {ratio:.2f}", flush=True)
            lines.append(f"| {name} | {v} | {row['ergodic'][0]:.3e} | {row['ergodic'][1]:.1f} | {row['smc'][0]:.3e} | "
                         f"{row['smc'][1]:.1f} | {ratio:.2f} |")
        med_e, med_s = np.median(figures["ergodic"]), np.median(figures["smc"])
        ratios = np.array(figures["smc"]) / np.array(figures["ergodic"])
        text = (f"{name}: median ergodic {med_e:.3e}, median smc {med_s:.3e}, ratio of medians {med_s / med_e:.2f}; "
                f"per-variant ratios {', '.join(f'{r:.2f}' for r in ratios)} (min {ratios.min():.2f})")
        print(text, flush=True)
        summary.append(text)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "variants.md").write_text("\n".join(lines) + "\n\n" + "\n".join(f"- {s}" for s in summary) + "\n")


if __name__ == "__main__":
    main()
