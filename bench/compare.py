"""ergoplan's planners side by side with the methods a user would pick instead, on the same jobs.

    python3 bench/compare.py [--jobs club,dog,gradient] [--methods ...] [--duration S] [--out bench/results]

For every job and method: wall time of the planner call (CasADi build included, job loading and the
density excluded: they are common to all), dimples, the ergodic metric of the dimples at K and at 2K
(held out: at K a free point set reaches zero), the total-variation distance of the smoothed dimple
density to the target (ergoplan.verify.coverage, sigma = W/2K), heterogeneity (mean pairwise E_ij of
the robots' tool-on time histories), dimples outside the effective tool region (the safe region less
its margin, exact shapely test), and the minimum centre-to-centre robot separation over the records.

Methods: ergodic-full, ergodic-none, smc-full, smc-none, raster, stipple (the package's planners), cirp-full,
cirp-none (the CIRP 2025 onboard controller, bench/cirp_peer.py), iid and optimized (yardsticks with
the job's dimple budget, bench/yardsticks.py); a path planner's name with "+gate" (ergodic-full+gate)
runs its plan through the dimple gate (ergoplan/planners/dimple_gate.py). With one robot, "-none"
equals "-full" and is not planned twice. Prints a markdown table and writes compare.md, compare.json and compare.png to --out.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

# One BLAS thread per process (before numpy loads): the ergodic planner's two workers already fill the
# two cores, and multithreaded OpenBLAS on these small products was ~10x slower on a shared machine.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import shapely  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ergoplan.density import compile_density  # noqa: E402
from ergoplan.ergodic import (FourierBasis, density_coefficients, ergodic_metric, heterogeneity,  # noqa: E402
                              point_coefficients)
from ergoplan.job import load_job  # noqa: E402
from ergoplan.pipeline import build_problem, gate_result, planner_for  # noqa: E402
from ergoplan.planners.output import PlanOutput  # noqa: E402
from ergoplan.verify.coverage import (dimple_spacing, feature_sigma_mm, high_k_metric,  # noqa: E402
                                     smoothed_densities, tv_distance)

from bench import cirp_peer, yardsticks  # noqa: E402

JOBS = ("club", "dog", "gradient")
METHODS = ("ergodic-full", "ergodic-none", "smc-full", "smc-none", "raster", "cirp-full", "iid", "optimized")
ALL_METHODS = METHODS + ("cirp-none", "stipple") + tuple(f"{m}+gate" for m in ("ergodic-full", "ergodic-none", "smc-full",
                                                                                  "smc-none", "raster"))


@dataclass(frozen=True)
class Row:
    job: str
    method: str
    wall_s: float
    dimples: int
    metric_K: float
    metric_2K: float
    tv: float
    heterogeneity: float | None
    outside: int
    min_separation_mm: float | None
    note: str = ""
    metric_64: float | None = None          # at K = 64, where sharp edges show
    least_spacing_mm: float | None = None   # between two dimples (stacking is a defect)


@dataclass(frozen=True)
class Setting:
    """A job resolved once for all methods."""

    name: str
    job: object
    density: object
    problem: object
    basis2: FourierBasis
    phi2: np.ndarray
    budget: int


def load_setting(name: str, duration_s: float | None, path: Path | None = None) -> Setting:
    """A shipped job by name, or the job file at `path`, resolved once for all methods."""
    overrides = {"dimpling.duration_s": duration_s} if duration_s else None
    job = load_job(path or ROOT / "jobs" / f"{name}.yaml", overrides=overrides)
    density = compile_density(job)
    problem = build_problem(job, density)
    b = problem.basis
    basis2 = FourierBasis(2 * b.K, b.width_mm, b.height_mm)
    return Setting(name, job, density, problem, basis2, density_coefficients(density.values, basis2),
                   job.budget().expected_dimples)


def min_separation(trajectories) -> float | None:
    """Smallest centre-to-centre distance between any two robots at any record (same time grid)."""
    if len(trajectories) < 2:
        return None
    m = min(len(t.pose) for t in trajectories)
    xy = np.stack([t.pose[:m, :2] for t in trajectories])          # (N, M, 2)
    best = math.inf
    for i in range(len(xy)):
        for j in range(i + 1, len(xy)):
            best = min(best, float(np.min(np.hypot(*(xy[i] - xy[j]).T))))
    return best


def evaluate(setting: Setting, method: str, wall_s: float, points: np.ndarray, result=None, note="") -> Row:
    p, d = setting.problem, setting.density
    points = np.asarray(points, float).reshape(-1, 2)
    mK = ergodic_metric(point_coefficients(points, p.basis), p.phi_k, p.basis)
    m2K = ergodic_metric(point_coefficients(points, setting.basis2), setting.phi2, setting.basis2)
    sigma = feature_sigma_mm(p.width_mm, p.height_mm, p.basis.K)
    target, achieved = smoothed_densities(d.values, points, p.width_mm, p.height_mm, sigma)
    tv = tv_distance(achieved, target)
    outside = int(np.sum(~shapely.intersects_xy(d.region, points[:, 0], points[:, 1])))
    het = sep = None
    if result is not None:
        if result.trajectory_coefficients is not None:
            het = heterogeneity(result.trajectory_coefficients, p.basis)
        sep = min_separation(result.trajectories)
    m64 = high_k_metric(points, d.values, p.width_mm, p.height_mm) if len(points) else float("nan")
    spacing = dimple_spacing(points, 0.0).least_mm if len(points) > 1 else None
    return Row(setting.name, method, wall_s, len(points), mK, m2K, tv, het, outside, sep, note, m64, spacing)


def run_method(setting: Setting, method: str, rng_seed: int = 0) -> Row:
    return evaluate(setting, method, *plan_points(setting, method, rng_seed))


def plan_points(setting: Setting, method: str, rng_seed: int = 0):
    """One method's dimple points (D, 2) on a setting: (wall_s, points, planner result or None, note)."""
    p = setting.problem
    if method in ("iid", "optimized"):
        rng = np.random.default_rng(rng_seed)
        t0 = time.perf_counter()
        pts = yardsticks.iid_points(setting.density.values, p.width_mm, p.height_mm, setting.budget, rng,
                                    region=setting.density.region)
        wall = time.perf_counter() - t0
        if method == "iid":
            return wall, pts, None, f"{setting.budget} samples of the target"
        t0 = time.perf_counter()
        opt = yardsticks.optimized_points(pts, p.phi_k, p.basis)
        wall += time.perf_counter() - t0
        return wall, opt.points, None, f"L-BFGS on the metric at K from iid, {opt.iterations} iterations"
    name, gate, _ = method.partition("+gate")
    base, _, comm = name.partition("-")
    problem = dataclasses.replace(p, communication=comm) if comm else p
    t0 = time.perf_counter()
    if base == "cirp":
        result = cirp_peer.plan(problem)
    else:
        result = planner_for(base)(problem)
    if gate:                                   # METHOD+gate: the plan through the dimple gate
        result = gate_result(problem, result, PlanOutput(problem))
    wall = time.perf_counter() - t0
    pts = np.concatenate([t.dimples[:, 1:3] for t in result.trajectories]) if result.trajectories else np.zeros((0, 2))
    note = ""
    if gate:
        note = result.stats.notes[-1]
    elif base == "ergodic":
        note = f"{result.stats.solves} solves, {result.stats.failures} failed"
    elif base == "stipple":
        note = "; ".join(n.removeprefix("stipple: ") for n in result.stats.notes[:2])
    elif base == "cirp" and result.stats.failures:
        note = f"body held on the sheet in {result.stats.failures} ticks"
    return wall, pts, result, note


# ------------------------------------------------------------------------------------------ output

def relative_path(path) -> str:
    """A path as a results file names it: relative to the repository when inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path)


def source_hash() -> str:
    """Short hash of the planner sources (they change while other work goes on: say which ran)."""
    import hashlib

    digest = hashlib.sha256()
    for path in sorted((ROOT / "ergoplan" / "planners").glob("*.py")) + [ROOT / "ergoplan" / "pipeline.py"]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:12]


def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import casadi

    return {"arch": subprocess.run(["uname", "-m"], capture_output=True, text=True).stdout.strip(),
            "cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "casadi": casadi.__version__, "numpy": np.__version__, "planners_sha": source_hash()}


def _fmt(v, spec):
    return "—" if v is None else format(v, spec)


def table(rows: list[Row]) -> str:
    head = ("| job | method | wall s | dimples | E at K | E at 2K | E at 64 | TV | least spacing mm | heterogeneity | "
            "outside | min sep mm | note |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    lines = [head]
    for r in rows:
        lines.append(f"| {r.job} | {r.method} | {r.wall_s:.1f} | {r.dimples} | {r.metric_K:.2e} | "
                     f"{r.metric_2K:.2e} | {_fmt(r.metric_64, '.2e')} | {r.tv:.3f} | "
                     f"{_fmt(r.least_spacing_mm, '.2f')} | {_fmt(r.heterogeneity, '.2e')} | {r.outside} | "
                     f"{_fmt(r.min_separation_mm, '.1f')} | {r.note} |")
    return "\n".join(lines)


def plot(rows: list[Row], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = sorted({r.method for r in rows}, key=lambda m: ALL_METHODS.index(m) if m in ALL_METHODS else 99)
    jobs = list(dict.fromkeys(r.job for r in rows))
    markers = dict(zip(methods, "osD^v<>Pp*Xh"))
    colors = dict(zip(jobs, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharex=True)
    for ax, field, title in ((axes[0], "metric_K", "ergodic metric of the dimples at K"),
                             (axes[1], "metric_2K", "at 2K (held out)")):
        for r in rows:
            if r.note.startswith("= full"):
                continue          # a copy of the full row (one robot): the same point
            ax.scatter(max(r.wall_s, 1e-3), getattr(r, field), marker=markers[r.method], color=colors[r.job],
                       s=46, edgecolor="k", linewidth=0.5)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time, s")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("metric")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], marker=markers[m], color="grey", linestyle="", label=m) for m in methods]
    handles += [Line2D([], [], marker="o", color=colors[j], linestyle="", label=j) for j in jobs]
    axes[1].legend(handles=handles, fontsize=8, loc="center left", bbox_to_anchor=(1.02, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", default=",".join(JOBS))
    ap.add_argument("--methods", default=",".join(METHODS), help=f"from {', '.join(ALL_METHODS)}")
    ap.add_argument("--duration", type=float, default=None, help="robot time in s for every job (default: the job's)")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--name", default="compare", help="file stem of the outputs")
    ap.add_argument("--replot", metavar="JSON", help="only redraw the plot from a saved compare.json")
    args = ap.parse_args(argv)
    if args.replot:
        rows = [Row(**r) for r in json.loads(Path(args.replot).read_text())["rows"]]
        plot(rows, Path(args.replot).with_suffix(".png"))
        return 0
    jobs = [j for j in args.jobs.split(",") if j]
    methods = [m for m in args.methods.split(",") if m]
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        ap.error(f"unknown method(s) {', '.join(unknown)}; expected some of {', '.join(ALL_METHODS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    info = machine()
    load_start = os.getloadavg()
    samples = _LoadSampler()
    started = time.perf_counter()
    rows: list[Row] = []
    for name in jobs:
        setting = load_setting(name, args.duration)
        done: dict[str, Row] = {}
        for method in methods:
            base, _, comm = method.partition("-")
            if comm == "none" and setting.problem.n_robots == 1 and f"{base}-full" in done:
                row = dataclasses.replace(done[f"{base}-full"], method=method, note="= full (one robot)")
            else:
                print(f"[{time.perf_counter() - started:7.1f} s] {name}: {method} ...", file=sys.stderr, flush=True)
                try:
                    row = run_method(setting, method)
                except Exception as exc:  # a failed method is a row, not the end of a long run
                    row = Row(name, method, float("nan"), 0, float("nan"), float("nan"), float("nan"), None, 0,
                              None, f"failed: {type(exc).__name__}: {exc}")
            done[method] = row
            rows.append(row)
            print(f"  {row}", file=sys.stderr, flush=True)
            _save_json(out / f"{args.name}.json", rows, info, args, load_start)
    load_end = os.getloadavg()
    samples.stop()
    total = time.perf_counter() - started
    header = (f"Machine: {info['arch']}, {info['cpu']}, {info['cores']} cores; Python {info['python']}, "
              f"CasADi {info['casadi']}, NumPy {info['numpy']}; planner sources {info['planners_sha']}. "
              f"Load average (1/5/15 min) "
              f"{'/'.join(f'{v:.2f}' for v in load_start)} at the start, "
              f"{'/'.join(f'{v:.2f}' for v in load_end)} at the end, 1-min load {samples.summary()} "
              f"over the run; {total:.0f} s in all.\n"
              f"Command: `python3 bench/compare.py {' '.join(argv if argv is not None else sys.argv[1:])}`"
              f" (duration {'as in each job' if not args.duration else f'{args.duration:g} s'}).\n")
    text = header + "\n" + table(rows) + "\n"
    print(text)
    (out / f"{args.name}.md").write_text(text)
    _save_json(out / f"{args.name}.json", rows, info, args, load_start, load_end)
    plot(rows, out / f"{args.name}.png")
    print(f"wrote {out / (args.name + '.md')}, {out / (args.name + '.png')}", file=sys.stderr)
    return 0


class _LoadSampler:
    """The 1-min load average every 10 s while the benchmark runs (the machine is shared)."""

    def __init__(self, every_s: float = 10.0):
        import threading

        self.values = [os.getloadavg()[0]]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every_s,), daemon=True)
        self._thread.start()

    def _run(self, every_s):
        while not self._stop.wait(every_s):
            self.values.append(os.getloadavg()[0])

    def stop(self):
        self._stop.set()
        self._thread.join()

    def summary(self) -> str:
        v = np.array(self.values)
        return f"min {v.min():.2f}, mean {v.mean():.2f}, max {v.max():.2f}"


def _save_json(path: Path, rows, info, args, load_start, load_end=None) -> None:
    data = {"machine": info, "duration_s": args.duration, "load_start": load_start, "load_end": load_end,
            "rows": [dataclasses.asdict(r) for r in rows]}
    path.write_text(json.dumps(data, indent=1, default=float))


if __name__ == "__main__":
    sys.exit(main())
