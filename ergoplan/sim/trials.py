"""Seeded trials of one plan, in parallel on the machine's cores, and their summary.

Trial i uses seed `seed + i`; each trial is a pure function of (plan folder, conditions, seed), so the
results (sorted by seed) do not depend on how many worker processes ran them.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..plan import load_plan
from .conditions import Conditions, conditions_from_dict
from .metrics import RunMetrics, run_metrics
from .runner import simulate, write_run

SUMMARY_FIELDS = ("performance", "ergodic_metric_placed", "heterogeneity", "dimples_placed", "tracking_error_p95_mm",
                  "tracking_error_max_mm", "aim_error_p95_mm", "bumps", "contacts", "faults", "skipped_s", "finished",
                  "duration_s")


@dataclass(frozen=True)
class TrialsSummary:
    plan_id: str
    seeds: tuple[int, ...]
    trials: tuple[RunMetrics, ...]

    def statistics(self) -> dict:
        """Per figure: median, quartiles, min and max over the trials."""
        out = {}
        for name in SUMMARY_FIELDS:
            values = np.array([getattr(t, name) for t in self.trials], float)
            values = values[np.isfinite(values)]
            if not len(values):
                out[name] = None
                continue
            q1, med, q3 = np.percentile(values, [25, 50, 75])
            out[name] = {"median": float(med), "q1": float(q1), "q3": float(q3), "iqr": float(q3 - q1),
                         "min": float(values.min()), "max": float(values.max())}
        return out

    def to_dict(self) -> dict:
        return {"plan_id": self.plan_id, "seeds": list(self.seeds), "statistics": self.statistics(),
                "trials": [t.to_dict() for t in self.trials]}


def _trial(args) -> RunMetrics:
    folder, conditions_dict, seed, out_dir = args
    plan = load_plan(Path(folder))
    conditions = conditions_from_dict(conditions_dict)
    run = simulate(plan, conditions, seed)
    if out_dir is not None:
        write_run(run, Path(out_dir))
    return run_metrics(plan, run)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def ordered_map(function, args: list, workers: int | None, progress=None) -> list:
    """function over args, in this process or on a process pool, results in the order of args (so they
    do not depend on the worker count); progress(done, total) after each."""
    workers = max(1, min(workers or default_workers(), len(args)))
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as pool:
        results = []
        for result in (pool.map if pool else map)(function, args):
            results.append(result)
            if progress:
                progress(len(results), len(args))
    return results


def run_trials(plan_folder: Path, conditions: Conditions, seeds, out_dir: Path | None = None,
               workers: int | None = None, progress=None) -> TrialsSummary:
    """Simulate the plan once per seed; logs of trial `s` go to out_dir/trial-<s>/ when out_dir is given.

    progress(done, total) is called as trials finish."""
    seeds = tuple(int(s) for s in seeds)
    plan_folder = Path(plan_folder)
    plan_id = load_plan(plan_folder).plan_id
    jobs = [(str(plan_folder), conditions.to_dict(), s,
             None if out_dir is None else str(Path(out_dir) / f"trial-{s}")) for s in seeds]
    results = ordered_map(_trial, jobs, workers, progress)
    return TrialsSummary(plan_id, seeds, tuple(results))
