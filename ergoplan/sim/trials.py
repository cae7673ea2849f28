"""Seeded trials of one plan, in parallel on the machine's cores, and their summary.

Trial i uses seed `seed + i`; each trial is a pure function of (plan folder, conditions, seed), so the
results (sorted by seed) do not depend on how many worker processes ran them, nor on whether they ran
on a Dask cluster (`cluster=` or ERGOPLAN_CLUSTER, the same pool the planner uses): there every trial
is one task, and the plan folder and output folder must be on a file system the workers see.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..plan import load_plan
from ..planners.pool import CLUSTER_ENV, ClusterError, connect, one_line
from .conditions import Conditions, conditions_from_dict
from .metrics import RunMetrics, run_metrics
from .runner import simulate, write_run

SUMMARY_FIELDS = ("performance", "ergodic_metric_placed", "heterogeneity", "dimples_placed", "tracking_error_p95_mm",
                  "tracking_error_max_mm", "aim_error_p95_mm", "bumps", "contacts", "faults", "skipped_s", "finished",
                  "duration_s")

CONNECT_TIMEOUT_S = 10.0            # reaching the scheduler
WORKER_WAIT_S = 30.0                # for the cluster's first worker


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


def ordered_map(function, args: list, workers: int | None, progress=None, cluster: str | None = None) -> list:
    """function over args, in this process, on a process pool or on a Dask cluster (its scheduler
    address as `cluster`, else ERGOPLAN_CLUSTER), results in the order of args (so they do not depend
    on the worker count or on where they ran); progress(done, total) after each, as they finish."""
    cluster = cluster or os.environ.get(CLUSTER_ENV) or None
    if cluster:
        return _cluster_map(function, args, cluster, progress)
    workers = max(1, min(workers or default_workers(), len(args)))
    with ProcessPoolExecutor(max_workers=workers) if workers > 1 else nullcontext() as pool:
        results = []
        for result in (pool.map if pool else map)(function, args):
            results.append(result)
            if progress:
                progress(len(results), len(args))
    return results


def _on_worker(function, arg):
    """One task on a cluster worker. It never sends work to the cluster itself (a case of the paper
    experiment plans in the worker: tasks of its own would wait on the busy workers)."""
    os.environ.pop(CLUSTER_ENV, None)
    return function(arg)


def _cluster_map(function, args: list, address: str, progress) -> list:
    """ordered_map on the Dask cluster at address: one task per argument (a lost worker's tasks run
    again elsewhere, Dask's own retries), gathered in the order of args."""
    client = connect(address, CONNECT_TIMEOUT_S)
    from distributed import KilledWorker, as_completed
    try:
        try:
            client.wait_for_workers(1, timeout=WORKER_WAIT_S)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"the Dask cluster at {address} has no workers (waited {WORKER_WAIT_S:g} s)") \
                from exc
        if not args:
            return []
        futures = client.map(_on_worker, [function] * len(args), args, pure=False)
        index = {future.key: i for i, future in enumerate(futures)}
        results = [None] * len(args)
        for done, future in enumerate(as_completed(futures), 1):
            try:
                results[index[future.key]] = future.result()
            except KilledWorker as exc:
                raise ClusterError(f"the Dask cluster at {address} lost the workers running a task "
                                   f"again and again: {one_line(exc)}") from exc
            if progress:
                progress(done, len(args))
        return results
    finally:
        client.close()


def run_trials(plan_folder: Path, conditions: Conditions, seeds, out_dir: Path | None = None,
               workers: int | None = None, progress=None, cluster: str | None = None) -> TrialsSummary:
    """Simulate the plan once per seed; logs of trial `s` go to out_dir/trial-<s>/ when out_dir is given.

    progress(done, total) is called as trials finish. With `cluster` (a Dask scheduler address) or
    ERGOPLAN_CLUSTER the trials run there; the plan folder and out_dir must be visible to its workers."""
    seeds = tuple(int(s) for s in seeds)
    plan_folder = Path(plan_folder).resolve()     # absolute: the workers need not share our cwd
    plan_id = load_plan(plan_folder).plan_id
    jobs = [(str(plan_folder), conditions.to_dict(), s,
             None if out_dir is None else str(Path(out_dir).resolve() / f"trial-{s}")) for s in seeds]
    results = ordered_map(_trial, jobs, workers, progress, cluster)
    return TrialsSummary(plan_id, seeds, tuple(results))
