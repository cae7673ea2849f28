"""Memory of a compile against robot time: records and dimples stream to the plan files. Prints figures.

    python3 bench/long_run.py [--job jobs/club.yaml] [--durations 300,900,1800] [--out bench/results]

For each duration, one `compile_job` of the job (its robots, K and step) in a fresh process, with the
planner's two solver processes as compile runs them. Reported: wall time, the peak of the memory the
main process allocates from Python and numpy while planning and writing (tracemalloc: the planner's
state, the segments, the writer; the solvers' CasADi memory is in their own processes and does not
depend on the run's length) held at the first and at the last round, its peak over the whole compile
(the density and the verify-free finish included), the peak resident size of the main process, and the plan's size on
disk. The slope of the memory held at the last round against robot-steps is what a longer run adds.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def measure(job_path: str, duration_s: float, folder: Path) -> dict:
    """One compile in this process (run through `--child`)."""
    import tracemalloc

    from ergoplan.job import load_job
    from ergoplan.pipeline import compile_job

    job = load_job(Path(job_path), overrides={"dimpling.duration_s": duration_s})
    held = []         # at the first round and at the latest one

    def progress(done_s, total_s, metric):
        held[1:] = [tracemalloc.get_traced_memory()[0]]

    tracemalloc.start()
    started = time.perf_counter()
    compiled = compile_job(job, folder, progress=progress, checkpoint_every_s=None, overwrite=True)
    wall = time.perf_counter() - started
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    robots = len(compiled.manifest["robots"])
    steps = int(round(duration_s / job.plan.timestep_s))
    disk = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    return {"duration_s": duration_s, "robots": robots, "robot_steps": robots * steps, "wall_s": round(wall, 1),
            "traced_peak_mb": peak / 1e6, "held_first_mb": held[0] / 1e6, "held_last_mb": held[-1] / 1e6, "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3,
            "plan_mb": disk / 1e6, "dimples": compiled.manifest["metrics"]["dimples"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--job", default=str(ROOT / "jobs" / "club.yaml"))
    ap.add_argument("--durations", default="300,900,1800")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--child", nargs=2, metavar=("DURATION", "FOLDER"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(measure(args.job, float(args.child[0]), Path(args.child[1]))))
        return
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for duration in (float(d) for d in args.durations.split(",")):
        folder = out / "long-run.plan"
        done = subprocess.run([sys.executable, __file__, "--job", args.job, "--child", str(duration), str(folder)],
                              capture_output=True, text=True, check=True)
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        r = rows[-1]
        print(f"{r['duration_s']:7.0f} s  {r['robots']} robots  {r['robot_steps']:8d} robot-steps  wall "
              f"{r['wall_s']:6.1f} s  held while planning: first round {r['held_first_mb']:6.2f} MB, last "
              f"{r['held_last_mb']:6.2f} MB  traced peak {r['traced_peak_mb']:6.2f} MB  max RSS {r['max_rss_mb']:6.1f} MB  "
              f"plan {r['plan_mb']:6.2f} MB  {r['dimples']} dimples", flush=True)
    steps = np.array([r["robot_steps"] for r in rows], float)
    slope = np.polyfit(steps, [r["held_last_mb"] * 1e6 for r in rows], 1)[0] if len(rows) > 1 else float("nan")
    rss_slope = np.polyfit(steps, [r["max_rss_mb"] * 1e6 for r in rows], 1)[0] if len(rows) > 1 else float("nan")
    print(f"memory held at the last round grows by {slope:.2f} bytes per robot-step (max RSS {rss_slope:.2f}); 64 robots x 8 h at "
          f"0.2 s would add {slope * 64 * 8 * 3600 / 0.2 / 1e6:.1f} MB (RSS {rss_slope * 64 * 8 * 3600 / 0.2 / 1e6:.1f} MB)")
    lines = ["| robot time (s) | robots | robot-steps | wall (s) | held, first round (MB) | held, last round (MB) | "
             "traced peak (MB) | max RSS (MB) | plan on disk (MB) |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['duration_s']:.0f} | {r['robots']} | {r['robot_steps']} | {r['wall_s']:.1f} | "
              f"{r['held_first_mb']:.3f} | {r['held_last_mb']:.3f} | {r['traced_peak_mb']:.2f} | {r['max_rss_mb']:.1f} | "
              f"{r['plan_mb']:.2f} |" for r in rows]
    lines.append(f"\nMemory held at the last round: {slope:.2f} bytes more per robot-step; max RSS {rss_slope:.2f}.")
    (out / "long-run.md").write_text("\n".join(lines) + "\n")
    shutil.rmtree(out / "long-run.plan", ignore_errors=True)


if __name__ == "__main__":
    main()
