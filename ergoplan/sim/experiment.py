"""The paper's simulation study: 2 objectives (club, dog) x {no, full communication} x N trials, 4 robots.

Each trial compiles the shipped job with the trial's seed (planner seed, and start poses jittered
by up to +-15 mm with a random heading, since the planner itself is deterministic) through
`ergoplan.pipeline.compile_job`, then simulates the plan in the default conditions with the same seed.
Per case it reports the median and spread (IQR) of the trajectory heterogeneity of the robots' true
tool paths and of the performance (mean ergodic metric over the trial against the dimples actually
placed), as a table, JSON, CSV and box plots like the paper's figure.

The paper's runs are 15 minutes of robot time; the default here is much shorter so that a user gets
an answer in minutes (`--duration`); `bench/experiment_paper.py` runs longer ones.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..files import atomic_write_bytes

OBJECTIVES = ("club", "dog")
COMMUNICATION = ("none", "full")
DEFAULT_DURATION_S = 20.0
DEFAULT_TRIALS = 25
START_JITTER_MM = 15.0


@dataclass(frozen=True)
class Case:
    objective: str
    communication: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.objective}-{self.communication}-{self.seed:03d}"


def jobs_dir() -> Path:
    import ergoplan.jobs

    return Path(ergoplan.jobs.__file__).parent


def trial_job(case: Case, duration_s: float):
    """The shipped job for a case: its seed, its communication, its duration, jittered start poses."""
    from ..job import load_job

    path = jobs_dir() / f"{case.objective}.yaml"
    base = load_job(path)
    rng = np.random.default_rng([case.seed, 0xE4])
    starts = []
    for x, y, _heading in base.robots.start:
        dx, dy = rng.uniform(-START_JITTER_MM, START_JITTER_MM, 2)
        starts.append([round(float(x + dx), 3), round(float(y + dy), 3), round(float(rng.uniform(0, 360)), 3)])
    return load_job(path, overrides={"plan.seed": case.seed, "plan.communication": case.communication,
                                     "dimpling.duration_s": duration_s, "robots.start": starts})


def run_case(args) -> dict:
    """Compile, write, simulate one case; returns its figures (a plain dict, for the process pool)."""
    case, duration_s, out_dir, keep_logs = args
    from ..pipeline import compile_job
    from ..plan import load_plan
    from .conditions import Conditions
    from .metrics import run_metrics
    from .runner import simulate, write_run

    started = time.perf_counter()
    job = trial_job(case, duration_s)
    folder = Path(out_dir) / "plans" / f"{case.name}.plan"
    compile_job(job, folder, checkpoint_every_s=None, overwrite=True)
    compile_s = time.perf_counter() - started
    plan = load_plan(folder)
    run = simulate(plan, Conditions(), case.seed)
    if keep_logs:
        write_run(run, Path(out_dir) / "logs" / case.name)
    m = run_metrics(plan, run)
    return {"objective": case.objective, "communication": case.communication, "seed": case.seed,
            "plan_id": plan.plan_id, "compile_s": round(compile_s, 2),
            "simulate_s": round(time.perf_counter() - started - compile_s, 2), **m.to_dict()}


def cases(trials: int) -> list[Case]:
    return [Case(o, c, s) for o in OBJECTIVES for c in COMMUNICATION for s in range(1, trials + 1)]


def run_paper(out_dir: Path, trials: int = DEFAULT_TRIALS, duration_s: float = DEFAULT_DURATION_S,
              workers: int | None = None, keep_logs: bool = True, progress=None,
              cluster: str | None = None) -> dict:
    """Every case, in parallel (on local processes, or one task per case on the Dask cluster at
    `cluster` or ERGOPLAN_CLUSTER, whose workers must see out_dir); results sorted by case (independent
    of the worker count and of where they ran)."""
    from .trials import ordered_map

    out_dir = Path(out_dir).resolve()     # absolute: cluster workers need not share our cwd
    (out_dir / "plans").mkdir(parents=True, exist_ok=True)
    todo = cases(trials)
    args = [(c, duration_s, str(out_dir), keep_logs) for c in todo]
    rows = ordered_map(run_case, args, workers, progress, cluster)
    return {"trials": trials, "duration_s": duration_s, "robots": 4, "rows": rows, "cases": summarize(rows)}


def _stats(values) -> dict:
    v = np.array([x for x in values if x is not None], float)
    if not len(v):
        return {"median": None, "q1": None, "q3": None, "iqr": None}
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {"median": float(med), "q1": float(q1), "q3": float(q3), "iqr": float(q3 - q1)}


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for o in OBJECTIVES:
        for c in COMMUNICATION:
            sel = [r for r in rows if r["objective"] == o and r["communication"] == c]
            if not sel:
                continue
            out.append({"objective": o, "communication": c, "trials": len(sel),
                        "heterogeneity": _stats(r["heterogeneity"] for r in sel),
                        "performance": _stats(r["performance"] for r in sel),
                        "heterogeneity_planned": _stats(r["heterogeneity_planned"] for r in sel),
                        "ergodic_metric_placed": _stats(r["ergodic_metric_placed"] for r in sel),
                        "bumps": _stats(r["bumps"] for r in sel),
                        "skipped_s": _stats(r.get("skipped_s", 0.0) for r in sel),
                        "finished": f"{sum(r['finished'] == r['robots'] for r in sel)}/{len(sel)}"})
    return out


def write_results(result: dict, out_dir: Path) -> dict[str, Path]:
    """results.json, trials.csv and the box plots (figure.png)."""

    out_dir = Path(out_dir)
    paths = {"json": out_dir / "results.json", "csv": out_dir / "trials.csv", "figure": out_dir / "figure.png"}
    atomic_write_bytes(paths["json"], (json.dumps(result, indent=2) + "\n").encode())
    rows = result["rows"]
    columns = list(rows[0]) if rows else []
    lines = [",".join(columns)] + [",".join("" if r[c] is None else str(r[c]) for c in columns) for r in rows]
    atomic_write_bytes(paths["csv"], ("\n".join(lines) + "\n").encode())
    box_plots(result, paths["figure"])
    return paths


def box_plots(result: dict, path: Path) -> None:
    """(a) heterogeneity and (b) performance per objective, no communication left, full right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["rows"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 4), dpi=120)
    colours = {"none": "#9ecae1", "full": "#fdae6b"}
    for ax, key, title in ((axes[0], "heterogeneity", "(a) trajectory heterogeneity"),
                           (axes[1], "performance", "(b) performance (mean ergodic metric)")):
        data, positions, facecolours = [], [], []
        for i, o in enumerate(OBJECTIVES):
            for j, c in enumerate(COMMUNICATION):
                v = [r[key] for r in rows if r["objective"] == o and r["communication"] == c and r[key] is not None]
                data.append(v if v else [np.nan])
                positions.append(i * 3 + j)
                facecolours.append(colours[c])
        parts = ax.boxplot(data, positions=positions, widths=0.7, patch_artist=True,
                           medianprops={"color": "black", "linewidth": 2}, showfliers=True)
        for patch, colour in zip(parts["boxes"], facecolours):
            patch.set_facecolor(colour)
        for pos, v in zip(positions, data):   # the trials themselves
            jitter = np.linspace(-0.15, 0.15, len(v)) if len(v) > 1 else [0.0]
            ax.plot(np.asarray(pos) + np.asarray(jitter), v, ".", color="0.3", markersize=3)
        ax.set_xticks([0.5, 3.5])
        ax.set_xticklabels([f"{o}" for o in OBJECTIVES])
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    axes[1].legend([plt.Rectangle((0, 0), 1, 1, fc=colours[c]) for c in COMMUNICATION],
                   ["no communication", "full communication"], fontsize=8, loc="upper left")
    fig.suptitle(f"{result['robots']} robots, {result['trials']} trials per case, {result['duration_s']:g} s each "
                 "(simulated with the firmware in the loop)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
