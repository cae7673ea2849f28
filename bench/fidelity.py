"""As built against as planned, one twin condition at a time. Prints figures, writes a table and a plot.

    python3 bench/fidelity.py                                  # club, 120 s, seed 1 (about 8 min on one core)
    python3 bench/fidelity.py --duration 60 --seeds 1,2 --workers 2
    python3 bench/fidelity.py --plan some.plan                 # an existing plan folder, no compile

The job (`--job`, default jobs/club.yaml, robot time `--duration`) is compiled once with its own
settings (headroom, clearance). The digital twin (`ergoplan.sim`, the firmware's own code) then runs it
at the default conditions with one condition swept at a time: motor lag 0-120 ms, wheel slip 0-5 %,
camera latency 0-100 ms, position noise 0-1 mm (the others at their defaults; the default point is
run once and shared). Per run, in the twin's ground truth:

- logged: dimples fired / planned dimples;
- placed: planned dimples with a landed dimple of the same robot within `--tolerance-mm` (2, verify's
  on-plan tolerance), matched one to one (`ergoplan.verify.asbuilt.match_dimples`), / planned dimples:
  the figure `verify --as-built` gates with acceptance.min_placed_fraction (verify sees the logged,
  estimated points; here the true landing points);
- metric ratio: ergodic metric of the landed dimples / that of the planned dimples;
- tracking p95: 95th percentile of the true centre's distance to the plan's at the plan clock, while
  tracking.

Also printed: the clearance the error-budget rule gives (robots.clearance_mm's default): two robots may
each be off by their worst tracking error towards the other at once, so 2 x the largest tracking error
over the default-condition runs, rounded up to a whole mm (`--defaults-only --seeds 1,2,3,4,5` runs just
those). Writes fidelity.md, fidelity.json and fidelity.png to `--out` (bench/results); with
--defaults-only fidelity-defaults.md and .json.
"""

from __future__ import annotations

import argparse
import json
import math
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

from ergoplan.job import load_job  # noqa: E402
from ergoplan.pipeline import compile_job  # noqa: E402
from ergoplan.plan import load_plan  # noqa: E402
from ergoplan.sim.conditions import Conditions  # noqa: E402
from ergoplan.sim.metrics import run_metrics  # noqa: E402
from ergoplan.sim.runner import simulate  # noqa: E402
from ergoplan.sim.trials import ordered_map  # noqa: E402
from ergoplan.verify.asbuilt import match_dimples  # noqa: E402

from bench.compare import relative_path  # noqa: E402

# condition field, label, unit, swept values, factor from the field to the shown unit
SWEEPS = (("motor_lag_ms", "motor lag", "ms", (0.0, 30.0, 60.0, 90.0, 120.0), 1.0),
          ("wheel_slip", "wheel slip", "%", (0.0, 0.01, 0.02, 0.03, 0.05), 100.0),
          ("camera_latency_ms", "camera latency", "ms", (0.0, 25.0, 50.0, 75.0, 100.0), 1.0),
          ("position_noise_mm", "position noise", "mm", (0.0, 0.25, 0.5, 0.75, 1.0), 1.0))


def run_point(args) -> dict:
    """One twin run of the plan with one condition changed (field None: the defaults): its figures."""
    plan_folder, field, value, seed, tolerance_mm = args
    plan = load_plan(plan_folder)
    conditions = Conditions() if field is None else Conditions().replace(**{field: value})
    started = time.perf_counter()
    run = simulate(plan, conditions, seed)
    m = run_metrics(plan, run)
    planned = sum(len(r.dimples) for r in plan.robots)
    placed = sum(int((match_dimples(rp.dimples[:, 1:3], rr.placed[:, 1:3], tolerance_mm) >= 0).sum())
                 for rp, rr in zip(plan.robots, run.robots))
    return {"field": field or "default", "value": value, "seed": seed, "planned": planned,
            "logged": m.dimples_placed, "placed": placed, "logged_fraction": m.dimples_placed / planned,
            "placed_fraction": placed / planned, "metric_planned": m.ergodic_metric_planned,
            "metric_as_built": m.ergodic_metric_placed,
            "metric_ratio": m.ergodic_metric_placed / m.ergodic_metric_planned,
            "tracking_p95_mm": m.tracking_error_p95_mm, "tracking_max_mm": m.tracking_error_max_mm,
            "contacts": m.contacts, "bumps": m.bumps, "wall_s": round(time.perf_counter() - started, 1)}


def points(seeds, sweeps: bool = True) -> list[tuple[str | None, float, int]]:
    """(field, value, seed) of every run; the default point (field None) once per seed, not again in
    each sweep."""
    defaults = Conditions()
    out = [(None, 0.0, s) for s in seeds]
    if not sweeps:
        return out
    for field, _, _, values, _ in SWEEPS:
        out += [(field, v, s) for v in values for s in seeds if not math.isclose(v, getattr(defaults, field))]
    return out


def table(rows: list[dict], seeds) -> str:
    """Markdown: one line per condition value, figures as the median over seeds."""
    defaults = Conditions()
    by = {}
    for r in rows:
        by.setdefault((r["field"], r["value"]), []).append(r)
    lines = ["| condition | value | logged | placed within tol. | as-built / planned metric | tracking p95 (mm) | "
             "tracking max (mm) | contacts |", "|---|---|---|---|---|---|---|---|"]
    sweeps = SWEEPS if set(by) != {("default", 0.0)} else SWEEPS[:1]  # --defaults-only: the default row once
    for field, label, unit, values, factor in sweeps:
        for v in values:
            is_default = math.isclose(v, getattr(defaults, field))
            group = by[("default", 0.0)] if is_default else by.get((field, v))
            if group is None:  # --defaults-only
                continue
            med = lambda k: float(np.median([g[k] for g in group]))  # noqa: E731
            lines.append(f"| {label} | {v * factor:g} {unit}{' (default)' if is_default else ''} | "
                         f"{med('logged_fraction'):.1%} | {med('placed_fraction'):.1%} | {med('metric_ratio'):.2f} | "
                         f"{med('tracking_p95_mm'):.2f} | {med('tracking_max_mm'):.2f} | {med('contacts'):g} |")
    return "\n".join(lines)


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    defaults = Conditions()
    figures = (("placed_fraction", "placed within tolerance", 100.0, "%"),
               ("metric_ratio", "as-built / planned metric", 1.0, "x"),
               ("tracking_p95_mm", "tracking p95", 1.0, "mm"))
    fig, axes = plt.subplots(len(figures), len(SWEEPS), figsize=(14, 8.5), constrained_layout=True, sharey="row")
    for col, (field, label, unit, values, factor) in enumerate(SWEEPS):
        for row, (key, name, scale, yunit) in enumerate(figures):
            ax = axes[row, col]
            xs, ys = [], []
            for v in values:
                is_default = math.isclose(v, getattr(defaults, field))
                group = [r for r in rows if (r["field"] == "default" if is_default else
                                             (r["field"] == field and r["value"] == v))]
                for g in group:
                    ax.plot(v * factor, g[key] * scale, ".", color="#999", ms=4)
                xs.append(v * factor)
                ys.append(float(np.median([g[key] for g in group])) * scale)
            ax.plot(xs, ys, "-o", color="#1f77b4", ms=4)
            ax.axvline(getattr(defaults, field) * factor, color="#bbb", lw=0.8, ls="--")
            if row == len(figures) - 1:
                ax.set_xlabel(f"{label} ({unit})")
            if col == 0:
                ax.set_ylabel(f"{name} ({yunit})")
            ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--job", type=Path, default=ROOT / "jobs" / "club.yaml")
    parser.add_argument("--duration", type=float, default=120.0, help="robot time of the plan, s")
    parser.add_argument("--seeds", default="1", help="comma-separated twin seeds")
    parser.add_argument("--plan", type=Path, default=None, help="an existing plan folder (no compile)")
    parser.add_argument("--tolerance-mm", type=float, default=2.0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--defaults-only", action="store_true",
                        help="only the default conditions, once per seed (for the clearance rule)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    args = parser.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        compile_s = None
        if args.plan is None:
            job = load_job(args.job, overrides={"dimpling.duration_s": args.duration})
            started = time.perf_counter()
            compile_job(job, Path(tmp) / "bench.plan", checkpoint_every_s=None)
            compile_s = time.perf_counter() - started
            plan_folder = Path(tmp) / "bench.plan"
        else:
            plan_folder = args.plan
        plan = load_plan(plan_folder)
        model = plan.manifest["robot_model"]
        jobs = [(str(plan_folder), f, v, s, args.tolerance_mm) for f, v, s in points(seeds, not args.defaults_only)]
        started = time.perf_counter()
        results = ordered_map(run_point, jobs, args.workers,
                              progress=lambda done, total: print(f"  {done}/{total} twin runs", file=sys.stderr))
        sim_s = time.perf_counter() - started
    defaults = [r for r in results if r["field"] == "default"]
    default_p95 = float(np.median([r["tracking_p95_mm"] for r in defaults]))
    worst_mm = float(max(r["tracking_max_mm"] for r in defaults))
    rule_mm = math.ceil(2 * worst_mm)
    title = (f"{plan.manifest['job']['name']}, {args.duration:g} s, seeds {args.seeds}: headroom "
             f"{model.get('headroom_fraction', 1.0):g}, clearance {model.get('clearance_mm', 0.0):g} mm")
    md = table(results, seeds)
    summary = (f"{title}. Default conditions: tracking p95 {default_p95:.2f} mm (median over seeds), worst "
               f"{worst_mm:.2f} mm, so the clearance rule (2 x the worst, rounded up) gives {rule_mm} mm. "
               f"{len(results)} twin runs in {sim_s:.0f} s"
               + (f", compile {compile_s:.0f} s" if compile_s is not None else "") + ".")
    stem = "fidelity-defaults" if args.defaults_only else "fidelity"
    (args.out / f"{stem}.md").write_text(f"# Fidelity: as built vs as planned\n\n{summary}\n\n{md}\n")
    (args.out / f"{stem}.json").write_text(json.dumps(
        {"job": relative_path(args.job), "duration_s": args.duration, "seeds": seeds, "robot_model": model,
         "plan_id": plan.plan_id, "clearance_rule_mm": rule_mm, "default_tracking_p95_mm": default_p95,
         "default_tracking_max_mm": worst_mm, "runs": results}, indent=1) + "\n")
    if not args.defaults_only:
        plot(results, args.out / "fidelity.png", title)
    print(summary)
    print(md)
    print(f"wrote {args.out / (stem + '.md')}, {stem}.json" + ("" if args.defaults_only else ", fidelity.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
