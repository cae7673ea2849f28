"""How planning time and memory grow: against robots, K and robot time. Prints figures.

    python3 bench/scaling.py [--method ergodic] [--robots 1,2,4,8,16,32] [--robots-duration 900]
                             [--K 12,24,40] [--K-duration 900] [--minutes 5,15,60] [--quick] [--out DIR]

Every run is the club job (bench/compare.py's reference: 4 robots, 0.2 s step, K = 24, 900 s) with one
thing changed, planned in its own subprocess, which reports the planner call's wall time and peak
resident memory (getrusage maxrss: of the planning process, and of its largest worker process).

- robots: N robots on an S x S mm sheet with S = 250 sqrt(N) (the club's 62,500 mm^2 per robot), the
  club image stretched over the sheet, the safe square 40 mm inside its edges, default start poses;
- K: 12, 24, 40 at 4 robots;
- robot time: 5, 15, 60 min at 4 robots.

Exponents are least-squares slopes of log wall time against log robots, log K, log robot time, and
against log (robots x robot time) over the robots and robot-time sweeps together: "no faster than
linear in robots x robot time" is a slope of at most 1. `--quick` is robots 1, 2, 4 at 30 s, K 12, 24
at 30 s, 1 and 2 min.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

AREA_PER_ROBOT_MM2 = 62_500.0
SAFE_INSET_MM = 40.0


def run_one(spec: dict) -> dict:
    """Plan one configuration in this process; return wall time, memory and the dimple metric."""
    from bench.compare import source_hash
    from ergoplan.density import compile_density
    from ergoplan.ergodic import ergodic_metric, point_coefficients
    from ergoplan.job import load_job
    from ergoplan.pipeline import build_problem, planner_for

    overrides = {"dimpling.duration_s": spec["duration_s"], "plan.fourier_terms": spec["K"]}
    drop_start = False
    if spec.get("grow"):
        n, side = spec["robots"], math.sqrt(AREA_PER_ROBOT_MM2 * spec["robots"])
        a, b = SAFE_INSET_MM, side - SAFE_INSET_MM
        overrides.update({"robots.count": n, "workpiece.width_mm": side, "workpiece.height_mm": side,
                          "target.place_mm": [0, 0, side, side],
                          "safe_region.polygon": [[a, a], [b, a], [b, b], [a, b]]})
        drop_start = True
    job = load_job(ROOT / "jobs" / "club.yaml", overrides=overrides, drop_start=drop_start)
    density = compile_density(job)
    problem = build_problem(job, density)
    t0 = time.perf_counter()
    result = planner_for(spec["method"])(problem)
    wall = time.perf_counter() - t0
    pts = np.concatenate([t.dimples[:, 1:3] for t in result.trajectories])
    metric = ergodic_metric(point_coefficients(pts, problem.basis), problem.phi_k, problem.basis)
    self_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {**spec, "wall_s": wall, "rss_mb": self_kb / 1024, "worker_rss_mb": child_kb / 1024,
            "dimples": int(len(pts)), "metric": metric, "width_mm": job.workpiece.width_mm,
            "robots_planned": problem.n_robots, "planners_sha": source_hash()}


def launch(spec: dict) -> dict:
    """Run one configuration in a fresh interpreter (so maxrss is this run's alone)."""
    proc = subprocess.run([sys.executable, __file__, "--one", json.dumps(spec)], capture_output=True, text=True)
    if proc.returncode != 0:
        return {**spec, "error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def slope(xs, ys) -> float | None:
    """Least-squares slope of log y against log x (None with fewer than two distinct x)."""
    x, y = np.log(np.asarray(xs, float)), np.log(np.asarray(ys, float))
    if len(x) < 2 or np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def _fmt(v, spec=".2f"):
    return "—" if v is None else format(v, spec)


def report(runs: list[dict], args, load: list[tuple]) -> str:
    from bench.compare import machine

    info = machine()
    ok = [r for r in runs if "error" not in r]
    lines = [f"Machine: {info['arch']}, {info['cpu']}, {info['cores']} cores; Python {info['python']}, "
             f"CasADi {info['casadi']}. Method {args.method}. Load average (1 min) during the runs: "
             f"{min(l[0] for l in load):.2f} to {max(l[0] for l in load):.2f}.",
             f"Command: `python3 bench/scaling.py {' '.join(sys.argv[1:])}`", ""]
    lines.append("| sweep | robots | sheet mm | K | robot time s | wall s | peak RSS MB | worker peak RSS MB "
                 "| dimples | E at K | planner sources |")
    lines.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for r in runs:
        if "error" in r:
            lines.append(f"| {r['sweep']} | {r['robots']} | | {r['K']} | {r['duration_s']:g} | failed: {r['error']} "
                         "| | | | | |")
            continue
        lines.append(f"| {r['sweep']} | {r['robots_planned']} | {r['width_mm']:.0f} | {r['K']} | {r['duration_s']:g} | "
                     f"{r['wall_s']:.1f} | {r['rss_mb']:.0f} | {r['worker_rss_mb']:.0f} | {r['dimples']} | "
                     f"{r['metric']:.2e} | {r.get('planners_sha', '')} |")
    by = {s: [r for r in ok if r["sweep"] == s] for s in ("robots", "K", "time")}
    e_robots = slope([r["robots"] for r in by["robots"]], [r["wall_s"] for r in by["robots"]])
    e_K = slope([r["K"] for r in by["K"]], [r["wall_s"] for r in by["K"]])
    e_time = slope([r["duration_s"] for r in by["time"]], [r["wall_s"] for r in by["time"]])
    both = by["robots"] + by["time"]
    e_both = slope([r["robots"] * r["duration_s"] for r in both], [r["wall_s"] for r in both])
    m_robots = slope([r["robots"] for r in by["robots"]], [r["rss_mb"] + r["worker_rss_mb"] for r in by["robots"]])
    lines += ["", "Fitted exponents (log-log least squares, wall time ~ x^b):", "",
              f"- robots (sheet growing with them): b = {_fmt(e_robots)}",
              f"- K: b = {_fmt(e_K)}",
              f"- robot time: b = {_fmt(e_time)}",
              f"- robots x robot time (both sweeps together): b = {_fmt(e_both)}",
              f"- peak memory (process + worker) against robots: b = {_fmt(m_robots)}", ""]
    return "\n".join(lines)


def plot(runs: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in runs if "error" not in r]
    panels = (("robots", "robots", "robots (sheet grows with them)"), ("K", "K", "K"),
              ("time", "duration_s", "robot time, s"))
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for ax, (sweep, key, label) in zip(axes, panels):
        rs = sorted((r for r in ok if r["sweep"] == sweep), key=lambda r: r[key])
        if rs:
            ax.plot([r[key] for r in rs], [r["wall_s"] for r in rs], "o-", label="wall s")
            ax.plot([r[key] for r in rs], [r["rss_mb"] + r["worker_rss_mb"] for r in rs], "s--", label="peak RSS MB")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--method", default="ergodic")
    ap.add_argument("--robots", default="1,2,4,8,16,32")
    ap.add_argument("--robots-duration", type=float, default=900.0)
    ap.add_argument("--K", default="12,24,40")
    ap.add_argument("--K-duration", type=float, default=900.0)
    ap.add_argument("--minutes", default="5,15,60")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--name", default="scaling")
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(json.loads(args.one))))
        return 0
    if args.quick:
        args.robots, args.robots_duration, args.K, args.K_duration, args.minutes = "1,2,4", 30.0, "12,24", 30.0, "1,2"
    specs = []
    for n in (int(v) for v in args.robots.split(",") if v):
        specs.append({"sweep": "robots", "robots": n, "K": 24, "duration_s": args.robots_duration, "grow": True})
    for K in (int(v) for v in args.K.split(",") if v):
        specs.append({"sweep": "K", "robots": 4, "K": K, "duration_s": args.K_duration})
    for minutes in (float(v) for v in args.minutes.split(",") if v):
        specs.append({"sweep": "time", "robots": 4, "K": 24, "duration_s": 60.0 * minutes})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs, load = [], [os.getloadavg()]
    started = time.perf_counter()
    for spec in specs:
        spec["method"] = args.method
        print(f"[{time.perf_counter() - started:7.1f} s] {spec}", file=sys.stderr, flush=True)
        run = launch(spec)
        load.append(os.getloadavg())
        runs.append(run)
        print(f"  -> {_fmt(run.get('wall_s'), '.1f')} s, {_fmt(run.get('rss_mb'), '.0f')} MB "
              f"{run.get('error', '')}", file=sys.stderr, flush=True)
        (out / f"{args.name}.json").write_text(json.dumps({"runs": runs, "load": load}, indent=1))
    text = report(runs, args, load)
    print(text)
    (out / f"{args.name}.md").write_text(text)
    plot(runs, out / f"{args.name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
