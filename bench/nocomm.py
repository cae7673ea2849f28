"""Robots without communication in the digital twin: do they finish their plans? Prints a table.

    python3 bench/nocomm.py                                    # every complete plan in the paper bench's folder
    python3 bench/nocomm.py --plans bench-experiment-paper/plans --seeds 1,2 --variants before,after
    python3 bench/nocomm.py --only club-none --seeds 1 --variants after

The plans are those `python3 bench/experiment_paper.py paper --duration 900` writes (default folder
bench-experiment-paper/plans). Each complete plan folder (its manifest.json written) under `--plans` is simulated in the twin at its
default conditions (`ergoplan.sim.runner.simulate`, the firmware's own code, `Conditions()`) once per
twin seed and per firmware variant; the no-communication plans are the subject, the full-communication
ones the control. Variants are firmware settings applied to every robot (`Conditions.firmware`):

- `after`: the firmware's defaults;
- `before`: the bump handling as it was before the schedule rejoin (rejoin where the robot left with its
  schedule shifted, 400 ms back-off, the paper's random-heading escape, wait window 2 s doubling twice,
  the jam fault after 12 bumps in a row).

Per trial: robots finished (of 4), bumps, placed fraction (dimples that landed / planned), as-built
dimple metric over the planned one. Target (issue 17): without communication at least 20 of 25 trials
of 900 s finish with at least 95 % placed. Writes nocomm.md and nocomm.json to `--out` (bench/results).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "firmware"))

from ergoplan.plan import load_plan  # noqa: E402
from ergoplan.sim.conditions import Conditions  # noqa: E402
from ergoplan.sim.metrics import run_metrics  # noqa: E402
from ergoplan.sim.runner import simulate  # noqa: E402

DEFAULT_PLANS = Path("bench-experiment-paper/plans")
MIN_PLACED = 0.95
VARIANTS = {
    "after": {},
    "before": {"bump_rejoin": "shift", "escape_from": 1, "backoff_ms": 400, "backoff_doublings": 0,
               "wait_max_ms": 2000, "wait_doublings": 2, "max_bump_retries": 12},
}


def plan_folders(root: Path, only: str | None) -> list[Path]:
    """The complete plan folders under root (manifest.json written), sorted by name."""
    return sorted(p for p in root.glob("*.plan") if (p / "manifest.json").is_file() and (only is None or only in p.name))


def trial(args) -> dict:
    """One plan, one variant, one twin seed: the figures of the table (a plain dict, for the pool)."""
    folder, variant, seed = args
    started = time.perf_counter()
    plan = load_plan(Path(folder))
    run = simulate(plan, Conditions(firmware=VARIANTS[variant]), seed)
    m = run_metrics(plan, run)
    placed = m.dimples_placed / m.dimples_planned if m.dimples_planned else 0.0
    return {"plan": Path(folder).name.removesuffix(".plan"), "communication": plan.manifest.communication,
            "variant": variant, "seed": seed, "robots": m.robots, "finished": m.finished, "bumps": m.bumps,
            "faults": m.faults, "skipped_s": round(m.skipped_s, 1), "placed_fraction": round(placed, 4),
            "metric_ratio": round(m.ergodic_metric_placed / m.ergodic_metric_planned, 3),
            "run_s": round(m.duration_s, 1), "wall_s": round(time.perf_counter() - started, 1)}


def ok(row: dict) -> bool:
    """The issue's criterion: every robot finished and at least MIN_PLACED of the planned dimples placed."""
    return row["finished"] == row["robots"] and row["placed_fraction"] >= MIN_PLACED


def table(rows: list[dict]) -> list[str]:
    lines = ["| plan | comm | variant | seed | finished | bumps | faults | skipped s | placed | as-built / planned |",
             "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['plan']} | {r['communication']} | {r['variant']} | {r['seed']} | "
                     f"{r['finished']}/{r['robots']} | {r['bumps']} | {r['faults']} | {r['skipped_s']:g} | "
                     f"{100 * r['placed_fraction']:.1f} % | {r['metric_ratio']:.2f} |")
    return lines


def summary(rows: list[dict]) -> list[str]:
    lines = ["| comm | objective | variant | trials | finished with >= 95 % placed | median placed | median bumps |",
             "|---|---|---|---:|---:|---:|---:|"]
    keys = sorted({(r["communication"], r["plan"].split("-")[0], r["variant"]) for r in rows},
                  key=lambda k: (k[0] != "none", k[1], k[2] != "before"))
    for comm, objective, variant in keys:
        sel = [r for r in rows if (r["communication"], r["plan"].split("-")[0], r["variant"]) == (comm, objective, variant)]
        placed = sorted(r["placed_fraction"] for r in sel)
        bumps = sorted(r["bumps"] for r in sel)
        lines.append(f"| {comm} | {objective} | {variant} | {len(sel)} | {sum(ok(r) for r in sel)} | "
                     f"{100 * placed[len(placed) // 2]:.1f} % | {bumps[len(bumps) // 2]} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plans", type=Path, default=DEFAULT_PLANS)
    ap.add_argument("--only", default=None, help="only plan folders whose name contains this")
    ap.add_argument("--seeds", default="1", help="twin seeds, comma-separated")
    ap.add_argument("--variants", default="before,after")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    ap.add_argument("--resume", action="store_true", help="keep the trials already in --out's nocomm.json, run the rest")
    args = ap.parse_args()
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            ap.error(f"--variants: expected some of {', '.join(VARIANTS)}, found {v!r}")
    folders = plan_folders(args.plans, args.only)
    if not folders:
        ap.error(f"--plans: no complete plan folder in {args.plans}")
    todo = [(str(f), v, int(s)) for f in folders for v in variants for s in args.seeds.split(",")]
    rows = []
    if args.resume and (args.out / "nocomm.json").is_file():
        rows = json.loads((args.out / "nocomm.json").read_text())["rows"]
        done = {(r["plan"], r["variant"], r["seed"]) for r in rows}
        todo = [t for t in todo if (Path(t[0]).name.removesuffix(".plan"), t[1], t[2]) not in done]
    started = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        for row in pool.map(trial, todo):
            rows.append(row)
            save(args, rows)
            print(f"{row['plan']:16s} {row['variant']:6s} seed {row['seed']}: finished {row['finished']}/{row['robots']}, "
                  f"bumps {row['bumps']}, placed {100 * row['placed_fraction']:.1f} %, "
                  f"as-built/planned {row['metric_ratio']:.2f} ({row['wall_s']:.0f} s)", flush=True)
    save(args, rows)
    print(f"{len(todo)} trials in {time.perf_counter() - started:.0f} s")
    print("\n".join(summary(rows)))


def save(args, rows: list[dict]) -> None:
    """nocomm.md and nocomm.json in args.out, rows sorted by plan, variant, seed."""
    rows.sort(key=lambda r: (r["communication"] != "none", r["plan"], r["variant"] != "before", r["seed"]))
    wall = sum(r["wall_s"] for r in rows)
    text = ["# Robots without communication in the twin (bench/nocomm.py)", "",
            f"`python3 bench/nocomm.py --plans {args.plans} --seeds SEEDS --variants VARIANTS` (with `--resume`): "
            f"{len(rows)} trials, {wall:.0f} s of simulation on the shared 2-core machine. Plans: the paper bench's "
            "900 s plans (`plan.communication` none and full; planner seed = the number in the name), read-only; "
            "twin at its default conditions, seed = the trial's `seed`. A trial counts when all 4 robots finish "
            "their plans and at least 95 % of the planned dimples land.", "", *summary(rows), "", *table(rows), ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "nocomm.md").write_text("\n".join(text))
    (args.out / "nocomm.json").write_text(json.dumps({"plans": str(args.plans), "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
