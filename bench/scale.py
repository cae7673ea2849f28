"""Wall time of the ergodic planner against where a round's solves run: 16 and 64 robots. Prints figures.

    python3 bench/scale.py [--duration 30] [--robots 16,64] [--local-workers 2] [--dask-workers N]
                           [--cluster tcp://HOST:8786] [--no-dask] [--out bench/results/scale.md]

Jobs: `jobs/hull-panel.yaml` as shipped (16 robots on a 2000 x 1000 mm panel with 7 bolt holes), and
`hull-panel x4` (64 robots): four such panels side by side, 4000 x 2000 mm, built through the job
loader with overrides: the panel's safe border, its 7 bolt holes and its 16 start poses repeated in
each quarter (headings turned 45 degrees more in each quarter, for a spread). Both at `--duration` s
of robot time (default 30 s; the job's own is 30 min), everything else as in the job (K = 24,
0.2 s step, 2 s horizon, 1 s executed per round).

Each job is planned three ways, in this process, one after the other:

- `inline`: 1 worker, the planner's own process (ErgodicSettings(workers=1));
- `local`: ErgodicSettings(workers=2) (`--local-workers`): this process and local solver processes;
- `dask`: ErgodicSettings(cluster=ADDR), one solver actor per Dask worker: a LocalCluster on
  127.0.0.1 with one single-threaded worker process per core (`--dask-workers`), started before the
  runs and not timed; or, with `--cluster ADDR` (or ERGOPLAN_CLUSTER), that cluster with all its workers.

Columns:

- wall s: the planner call (`plan(problem, settings=...)`): its NLP build, the pool's setup, every round;
- setup s: of that, the pool's start (worker processes or actors, each building its NLP);
- rounds: the planner's rounds (one `solve_all` each: every robot's step, i.e. its horizon solve with
  the safety check of the steps it executes, and a retry or fallback when they are rejected);
- speed-up: inline wall / this wall;
- overhead ms/round: (time in solve_all - inline solve time / workers) / rounds, where the inline
  solve time is the inline run's time in solve_all (pure steps in this process): what a round's
  steps cost beyond a perfect split of the same steps over the workers (sending inputs and results,
  scheduling, waiting for the slowest worker). The plans are byte-identical (column "same plan"), so
  every run solves the same NLPs. The rest of a round (the robots' inputs, the separation repair,
  bookkeeping) runs in this process in every configuration: wall - setup - solve_all.
- serial s: that rest.

The NLP's compiled oracles (jit, chosen when rounds x robots >= 400) are built once before the runs,
so the shared cache is warm for all three (a remote cluster's workers may still compile theirs, in
setup s). BLAS runs on one thread per process (OPENBLAS_NUM_THREADS=1 unless set), as in the other
benchmarks. Writes the table to bench/results/scale.md (`--out`).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import yaml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

JOB = ROOT / "jobs" / "hull-panel.yaml"
CLUSTER_ENV = "ERGOPLAN_CLUSTER"


def hull_overrides(robots: int, duration_s: float) -> tuple[dict, str]:
    """Overrides of hull-panel.yaml for 16 robots (as shipped) or 16 x t^2 robots (t x t panels)."""
    raw = yaml.safe_load(JOB.read_text())
    overrides = {"dimpling.duration_s": duration_s}
    per_panel = len(raw["robots"]["start"])
    tiles = round((robots / per_panel) ** 0.5)
    if tiles * tiles * per_panel != robots:
        raise SystemExit(f"--robots: {robots} is not {per_panel} x a square (16, 64, 144, ...)")
    if tiles == 1:
        return overrides, "hull-panel"
    w, h = raw["workpiece"]["width_mm"], raw["workpiece"]["height_mm"]
    border = raw["safe_region"]["polygon"][0][0]
    holes, starts = [], []
    for i in range(tiles):
        for j in range(tiles):
            dx, dy = i * w, j * h
            holes += [[[x + dx, y + dy] for x, y in hole] for hole in raw["safe_region"]["holes"]]
            turn = 45.0 * (i * tiles + j)
            starts += [[x + dx, y + dy, (heading + turn) % 360.0] for x, y, heading in raw["robots"]["start"]]
    W, H = tiles * w, tiles * h
    overrides.update({"workpiece.width_mm": W, "workpiece.height_mm": H,
                      "safe_region.polygon": [[border, border], [W - border, border], [W - border, H - border],
                                              [border, H - border]],
                      "safe_region.holes": holes, "robots.count": robots, "robots.start": starts})
    return overrides, f"hull-panel x{tiles * tiles}"


def build(robots: int, duration_s: float):
    from ergoplan.density import compile_density
    from ergoplan.job import load_job
    from ergoplan.pipeline import build_problem

    overrides, name = hull_overrides(robots, duration_s)
    job = load_job(JOB, overrides=overrides)
    problem = build_problem(job, compile_density(job))
    return problem, name, f"{job.workpiece.width_mm:g} x {job.workpiece.height_mm:g} mm"


class _Timed:
    """A pool that adds up the time of its solve_all calls."""

    def __init__(self, pool, stats: dict):
        self.pool, self.stats = pool, stats

    def solve_all(self, jobs: list) -> list:
        t0 = time.perf_counter()
        out = self.pool.solve_all(jobs)
        self.stats["solve_all_s"] += time.perf_counter() - t0
        self.stats["rounds"] += 1
        return out

    def shutdown(self) -> None:
        self.pool.shutdown()


def run(problem, settings) -> dict:
    """plan(problem, settings) with its pool's setup and solve_all calls timed."""
    from ergoplan.planners import ergodic

    stats = {"setup_s": 0.0, "solve_all_s": 0.0, "rounds": 0, "pool": "?"}
    make_pool = ergodic.make_pool

    def timed_make_pool(*args, **kwargs):
        t0 = time.perf_counter()
        pool = make_pool(*args, **kwargs)
        stats["setup_s"] = time.perf_counter() - t0
        stats["pool"] = type(pool).__name__
        return _Timed(pool, stats)

    ergodic.make_pool = timed_make_pool
    try:
        t0 = time.perf_counter()
        result = ergodic.plan(problem, settings=settings)
        stats["wall_s"] = time.perf_counter() - t0
    finally:
        ergodic.make_pool = make_pool
    digest = hashlib.sha256()
    for t in result.trajectories:
        digest.update(t.pose.tobytes())
        digest.update(t.dimples.tobytes())
    stats["plan_sha"] = digest.hexdigest()[:16]
    stats["solves"] = result.stats.solves
    return stats


def cluster_workers(address: str) -> int:
    from distributed import Client

    with Client(address, timeout="20s") as client:
        return len(client.nthreads())


def machine_line() -> str:
    try:
        from bench.compare import machine
        info = machine()
        return (f"Machine: {info['arch']}, {info['cpu']}, {info['cores']} cores; Python {info['python']}, "
                f"CasADi {info['casadi']}; planner sources {info['planners_sha']}.")
    except Exception as exc:   # bench.compare is another benchmark's; the table does not need it
        return f"Machine: {os.cpu_count()} cores ({exc!r} reading the details)."


def table(rows: list[dict]) -> str:
    lines = ["| job | robots | pool | workers | wall s | setup s | rounds | speed-up vs 1 | overhead ms/round "
             "| serial s | same plan |",
             "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['job']} | {r['robots']} | {r['label']} | {r['workers']} | failed: {r['error']} "
                         "| | | | | | |")
            continue
        lines.append(f"| {r['job']} | {r['robots']} | {r['label']} ({r['pool']}) | {r['workers']} | "
                     f"{r['wall_s']:.1f} | {r['setup_s']:.1f} | {r['rounds']} | {r['speedup']:.2f} | "
                     f"{r['overhead_ms']:.1f} | {r['serial_s']:.1f} | {r['same']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=30.0, help="robot time per job, s (default 30)")
    ap.add_argument("--robots", default="16,64", help="16 x a square: 16 (the job), 64 (four panels), ...")
    ap.add_argument("--local-workers", type=int, default=2, help="workers of the local-process run")
    ap.add_argument("--dask-workers", type=int, default=os.cpu_count() or 1,
                    help="workers of the LocalCluster (default: one per core)")
    ap.add_argument("--cluster", default=os.environ.get(CLUSTER_ENV),
                    help="a Dask scheduler address to use instead of a LocalCluster (all its workers)")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask run")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "scale.md"))
    args = ap.parse_args(argv)
    os.environ.pop(CLUSTER_ENV, None)       # the inline and local runs must not go to a cluster

    from ergoplan.planners._nlp import HorizonNlp
    from ergoplan.planners.ergodic import ErgodicSettings

    load = [os.getloadavg()[0]]
    started = time.perf_counter()
    cluster_cm, address, dask_workers = None, None, 0
    if not args.no_dask:
        if args.cluster:
            address, dask_workers = args.cluster, cluster_workers(args.cluster)
        else:
            from distributed import LocalCluster
            cluster_cm = LocalCluster(n_workers=args.dask_workers, threads_per_worker=1, processes=True,
                                      host="127.0.0.1", dashboard_address=None)
            address, dask_workers = cluster_cm.scheduler_address, args.dask_workers
    rows = []
    try:
        for robots in (int(v) for v in args.robots.split(",") if v):
            problem, name, size = build(robots, args.duration)
            t0 = time.perf_counter()
            HorizonNlp(problem, ErgodicSettings().nlp)      # warms the jit cache; not timed
            print(f"[{time.perf_counter() - started:7.1f} s] {name}: {problem.n_robots} robots, {size}, "
                  f"{problem.duration_s:g} s, K = {problem.basis.K} (NLP build {time.perf_counter() - t0:.1f} s)",
                  file=sys.stderr, flush=True)
            configs = [("inline", 1, ErgodicSettings(workers=1)),
                       ("local", args.local_workers, ErgodicSettings(workers=args.local_workers))]
            if address:
                configs.append(("dask" if args.cluster is None else "cluster", dask_workers,
                                ErgodicSettings(cluster=address)))
            base = None
            for label, workers, settings in configs:
                row = {"job": name, "robots": problem.n_robots, "label": label, "workers": workers}
                try:
                    row.update(run(problem, settings))
                except Exception as exc:
                    row["error"] = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    rows.append(row)
                    print(f"  {label}: failed: {row['error']}", file=sys.stderr, flush=True)
                    continue
                base = base or row
                row["speedup"] = base["wall_s"] / row["wall_s"]
                row["overhead_ms"] = 1000.0 * (row["solve_all_s"] - base["solve_all_s"] / workers) / \
                    max(row["rounds"], 1) if base is not row else 0.0
                row["serial_s"] = row["wall_s"] - row["setup_s"] - row["solve_all_s"]
                row["same"] = "yes" if row["plan_sha"] == base["plan_sha"] else f"NO ({row['plan_sha']})"
                rows.append(row)
                load.append(os.getloadavg()[0])
                print(f"  {label:7s} {workers:3d} workers: wall {row['wall_s']:.1f} s, setup {row['setup_s']:.1f} s, "
                      f"{row['rounds']} rounds, solve_all {row['solve_all_s']:.1f} s", file=sys.stderr, flush=True)
    finally:
        if cluster_cm is not None:
            cluster_cm.close()
    where = (f"the Dask cluster at {args.cluster} ({dask_workers} workers)" if args.cluster else
             f"a LocalCluster on 127.0.0.1 ({dask_workers} single-threaded worker processes)")
    text = "\n".join([
        f"# Planner wall time against workers ({args.duration:g} s of robot time)", "",
        machine_line(),
        f"Load average (1 min) during the runs: {min(load):.2f} to {max(load):.2f}.",
        f"Command: `python3 bench/scale.py {' '.join(sys.argv[1:] if argv is None else argv)}`",
        f"Dask: {where}." if address else "Dask: not run.", "",
        table(rows), "",
        "overhead ms/round = (time in solve_all - inline time in solve_all / workers) / rounds; serial s = "
        "wall - setup - time in solve_all (this process's share of every round). See the docstring.", ""])
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"written to {out}", file=sys.stderr)
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
