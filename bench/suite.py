"""A job suite nobody tuned for: jobs generated from a seed, every method on each.

    python3 bench/suite.py [--seed 7] [--jobs 10] [--max-duration 120] [--methods ...] [--out bench/results]

The generator draws each job from the seed alone: a target (text, line art, a photograph-like field of
blobs, or a procedural gradient), an aspect ratio from 1:1 to 4:1, up to three keep-outs (rectangles and
discs), 1 to 16 robots with 40,000-90,000 mm^2 of sheet each, a robot time of 120-1800 s and K from 16
to 32. The jobs (YAML and PNG) are written to `<out>/suite-jobs/` so any row can be re-run with
`ergoplan compile`. `--max-duration` caps the robot time for quick runs (the cap is in the table).

Every method of `bench/compare.py` runs on every job (default: ergodic-full, smc-full, raster, iid);
the table adds the dimple metric at K = 64 (sharp edges weigh little at the job's K) and the least
spacing between dimples, the ratios SMC / ergodic and i.i.d. / ergodic at the job's K, and whether each
of the fidelity issue's targets holds. Writes suite.md, suite.json and suite.png. `--merge a.json,b.json`
writes one table of runs made apart (methods in parallel processes, say) and plans nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients  # noqa: E402

from bench import compare  # noqa: E402

KINDS = ("text", "line-art", "photo", "gradient")
WORDS = ("ERGO", "DIMPLE", "SURFACE", "MICRO", "AB 12", "FLOW", "GRIP")
DEFAULT_METHODS = ("ergodic-full", "smc-full", "raster", "iid")
HIGH_K = 64
SHIPPED_JOBS = ROOT / "bench" / "results" / "suite-jobs"     # the default run's jobs, kept in the repository
PX_PER_MM = 2.0


@dataclass(frozen=True)
class SuiteJob:
    name: str
    kind: str
    width_mm: float
    height_mm: float
    robots: int
    duration_s: float
    K: int
    keepouts: int
    path: str


def _text_image(rng, w_px: int, h_px: int) -> np.ndarray:
    img = np.full((h_px, w_px), 255, np.uint8)
    word = str(rng.choice(WORDS))
    thickness = max(2, int(min(w_px, h_px) * rng.uniform(0.03, 0.06)))
    (tw, th), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, 1.0, thickness)
    scale = 0.85 * min(w_px / tw, h_px / (th * 1.6))
    thickness = max(2, int(thickness * scale / 2))
    (tw, th), _ = cv2.getTextSize(word, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    cv2.putText(img, word, ((w_px - tw) // 2, (h_px + th) // 2), cv2.FONT_HERSHEY_SIMPLEX, scale, 0, thickness,
                cv2.LINE_AA)
    return img


def _line_art(rng, w_px: int, h_px: int) -> np.ndarray:
    img = np.full((h_px, w_px), 255, np.uint8)
    size = min(w_px, h_px)
    for _ in range(int(rng.integers(3, 7))):
        grey = int(rng.integers(0, 120))
        thickness = max(2, int(size * rng.uniform(0.02, 0.06)))
        if rng.random() < 0.4:
            centre = (int(rng.uniform(0.2, 0.8) * w_px), int(rng.uniform(0.2, 0.8) * h_px))
            cv2.circle(img, centre, int(size * rng.uniform(0.08, 0.3)), grey, thickness, cv2.LINE_AA)
        else:
            pts = np.column_stack([rng.uniform(0.1, 0.9, 4) * w_px, rng.uniform(0.1, 0.9, 4) * h_px])
            cv2.polylines(img, [pts.astype(np.int32)], False, grey, thickness, cv2.LINE_AA)
    return img


def _photo(rng, w_px: int, h_px: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h_px, 0:w_px].astype(float)
    field = 0.3 * (xx / w_px if rng.random() < 0.5 else yy / h_px)
    for _ in range(int(rng.integers(6, 13))):
        cx, cy = rng.uniform(0, w_px), rng.uniform(0, h_px)
        sigma = min(w_px, h_px) * rng.uniform(0.04, 0.2)
        field += rng.uniform(0.3, 1.0) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sigma ** 2))
    noise = cv2.GaussianBlur(rng.standard_normal((h_px, w_px)), (0, 0), 3.0)
    field += 0.15 * noise / (np.abs(noise).max() + 1e-12)
    field = (field - field.min()) / (np.ptp(field) + 1e-12)
    return (255 * (1 - field)).astype(np.uint8)


def _keepouts(rng, safe: tuple[float, float, float, float], count: int) -> list[list[list[float]]]:
    """Up to `count` rectangles and discs inside the safe box, apart from each other."""
    x0, y0, x1, y1 = safe
    placed: list[tuple[float, float, float]] = []
    holes = []
    for _ in range(40):
        if len(holes) == count:
            break
        r = rng.uniform(20, 45)
        cx, cy = rng.uniform(x0 + r + 60, x1 - r - 60), rng.uniform(y0 + r + 60, y1 - r - 60)
        if any(math.hypot(cx - px, cy - py) < r + pr + 90 for px, py, pr in placed):
            continue
        placed.append((cx, cy, r))
        if rng.random() < 0.5:
            a = np.linspace(0, 2 * np.pi, 24, endpoint=False)
            ring = np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])
        else:
            ring = np.array([[cx - r, cy - r * 0.6], [cx + r, cy - r * 0.6], [cx + r, cy + r * 0.6],
                             [cx - r, cy + r * 0.6]])
        holes.append(np.round(ring, 2).tolist())
    return holes


def make_jobs(seed: int, count: int, folder: Path) -> list[SuiteJob]:
    """`count` jobs drawn from `seed` alone, written as YAML (and PNG) into `folder`."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    jobs = []
    for i in range(count):
        kind = KINDS[i % len(KINDS)] if i < len(KINDS) else str(rng.choice(KINDS))
        robots = int(rng.choice([1, 2, 3, 4, 6, 8, 12, 16]))
        aspect = float(rng.choice([1.0, 1.5, 2.0, 3.0, 4.0]))
        area = robots * rng.uniform(40_000, 90_000)
        height = max(300.0, math.sqrt(area / aspect))
        width = round(height * aspect)
        height = round(height)
        inset = float(rng.uniform(15, 35))
        safe = (inset, inset, width - inset, height - inset)
        keepouts = _keepouts(rng, safe, int(rng.integers(0, 4)))
        duration = float(rng.choice([120, 300, 600, 900, 1800]))
        K = int(rng.choice([16, 24, 32]))
        name = f"suite-{seed}-{i:02d}-{kind}"
        if kind == "gradient":
            target = {"gradient": {"direction_deg": float(round(rng.uniform(0, 360))),
                                   "low": float(round(rng.uniform(0.0, 0.3), 2)), "high": 1.0}}
        else:
            w_px, h_px = int(width * PX_PER_MM), int(height * PX_PER_MM)
            image = {"text": _text_image, "line-art": _line_art, "photo": _photo}[kind](rng, w_px, h_px)
            cv2.imwrite(str(folder / f"{name}.png"), image)
            target = {"image": f"{name}.png", "blur_mm": 1.0, "floor": 0.02}
        job = {
            "version": 1, "name": name,
            "workpiece": {"width_mm": width, "height_mm": height},
            "target": target,
            "safe_region": {"polygon": [[safe[0], safe[1]], [safe[2], safe[1]], [safe[2], safe[3]], [safe[0], safe[3]]],
                            "holes": keepouts, "margin_mm": 2.0},
            "robots": {"count": robots, "diameter_mm": 75, "wheel_base_mm": 29.6, "max_wheel_speed_mm_s": 75,
                       "max_accel_mm_s2": 200, "tool_offset_mm": [0, 0]},
            "dimpling": {"rate_hz": 3.9, "dimple_diameter_mm": 0.17, "duration_s": duration},
            "plan": {"communication": "full", "fourier_terms": K, "timestep_s": 0.2, "horizon_s": 2.0,
                     "execute_s": 1.0, "seed": int(seed * 100 + i)},
        }
        path = folder / f"{name}.yaml"
        path.write_text(f"# generated by bench/suite.py --seed {seed}: {kind}\n" + yaml.safe_dump(job, sort_keys=False))
        jobs.append(SuiteJob(name, kind, width, height, robots, duration, K, len(keepouts), str(path)))
    return jobs


def least_spacing_mm(points: np.ndarray) -> float | None:
    """The least distance between two dimples (stacked dimples are a defect, not a score)."""
    if len(points) < 2:
        return None
    distances, _ = cKDTree(points).query(points, k=2)
    return float(distances[:, 1].min())


def high_k_metric(setting, points: np.ndarray) -> float:
    p = setting.problem
    basis = FourierBasis(HIGH_K, p.width_mm, p.height_mm)
    return float(ergodic_metric(point_coefficients(points, basis), density_coefficients(setting.density.values, basis),
                                basis))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=10, help="how many jobs to generate")
    ap.add_argument("--only", default="", help="comma-separated job indices to run (default: all)")
    ap.add_argument("--max-duration", type=float, default=120.0, help="cap on every job's robot time, s (0: none)")
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--out", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--merge", default="", help="comma-separated suite.json files of runs (methods run apart, "
                                                   "say in parallel) to write as one table; plans nothing")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.merge:
        return merge([Path(f) for f in args.merge.split(",") if f], out, args)
    jobs = make_jobs(args.seed, args.jobs, out / "suite-jobs")
    chosen = [jobs[int(i)] for i in args.only.split(",") if i] or jobs
    methods = [m for m in args.methods.split(",") if m]
    rows = []
    started = time.perf_counter()
    for job in chosen:
        duration = min(job.duration_s, args.max_duration) if args.max_duration else job.duration_s
        setting = compare.load_setting(job.name, duration, Path(job.path))
        by_method = {}
        for method in methods:
            print(f"[{time.perf_counter() - started:7.1f} s] {job.name}: {method} ...", file=sys.stderr, flush=True)
            try:
                wall_s, points, result, note = compare.plan_points(setting, method)
                row = compare.evaluate(setting, method, wall_s, points, result, note)
                points = np.asarray(points, float).reshape(-1, 2)
                extra = {"metric_64": high_k_metric(setting, points), "least_spacing_mm": least_spacing_mm(points)}
            except Exception as exc:  # a failed method is a row, not the end of a long run
                row = compare.Row(job.name, method, float("nan"), 0, float("nan"), float("nan"), float("nan"), None,
                                  0, None, f"failed: {type(exc).__name__}: {exc}")
                extra = {"metric_64": float("nan"), "least_spacing_mm": None}
            by_method[method] = metric = {**asdict(row), **extra, "duration_s": duration}
            rows.append(metric)
            print(f"  E_K {metric['metric_K']:.3e}  E_64 {metric['metric_64']:.3e}  wall {metric['wall_s']:.1f} s",
                  file=sys.stderr, flush=True)
        _save(out, jobs, rows, args)
    return write_results(out, jobs, rows, args)


def write_results(out: Path, jobs, rows, args) -> int:
    """suite.md (printed too), suite.json and suite.png in `out`."""
    text = table(jobs, rows, args)
    print(text)
    (out / "suite.md").write_text(text)
    _save(out, jobs, rows, args)
    plot(rows, out / "suite.png")
    return 0


def merge(files: list[Path], out: Path, args) -> int:
    """One table of several runs' rows (the first run's settings; a later run's row for a job and
    method replaces an earlier one's; rows by job in the first run's order, then by the runs' order)."""
    runs = [json.loads(f.read_text()) for f in files]
    first = runs[0]["args"]
    for name in ("seed", "jobs", "max_duration"):
        setattr(args, name, first[name])
    # the runs' own folders may be anywhere; a job is the seed's, so name the repository's copy of it
    args.merge = ",".join(compare.relative_path(f) if f.resolve().is_relative_to(ROOT) else f"{f.parent.name}/{f.name}"
                          for f in files)
    jobs = [SuiteJob(**{**j, "path": str(SHIPPED_JOBS / Path(j["path"]).name)}) for j in runs[0]["jobs"]]
    rows = list({(r["job"], r["method"]): r for run in runs for r in run["rows"]}.values())
    order = {j.name: k for k, j in enumerate(jobs)}
    rows.sort(key=lambda r: order.get(r["job"], len(order)))
    args.methods = ",".join(dict.fromkeys(r["method"] for r in rows))
    out.mkdir(parents=True, exist_ok=True)
    return write_results(out, jobs, rows, args)


def targets(rows, job: str) -> str | None:
    """The issue's targets on one job: ergodic 3x below SMC at K and below i.i.d. at 2K, as planned and
    with both through the dimple gate ("+gate"); stipple below every other method on TV and on the
    metric at K = 64 (each: yes/no and the figures)."""
    got = {r["method"]: r for r in rows if r["job"] == job and r["metric_K"] == r["metric_K"]}
    if not got:
        return None
    fmt = lambda v: format(v, ".2e")  # noqa: E731
    cells = []
    iid = got.get("iid")
    for gate in ("", "+gate"):              # the plans as planned, then both through the dimple gate
        e, smc = got.get("ergodic-full" + gate), got.get("smc-full" + gate)
        if e and smc:
            ratio = smc["metric_K"] / e["metric_K"]
            cells.append(f"{'yes' if ratio >= 3 else 'no'} ({ratio:.2f}x)")
        else:
            cells.append("—")
        if e and iid:
            cells.append(f"{'yes' if e['metric_2K'] < iid['metric_2K'] else 'no'} ({fmt(e['metric_2K'])} vs "
                         f"{fmt(iid['metric_2K'])})")
        else:
            cells.append("—")
    st = got.get("stipple")
    for field in ("tv", "metric_64"):
        others = {m: r[field] for m, r in got.items() if m != "stipple"}
        if not st or not others:
            cells.append("—")
            continue
        best = min(others, key=others.get)
        spec = ".3f" if field == "tv" else ".2e"
        cells.append(f"{'yes' if st[field] < others[best] else 'no'} ({format(st[field], spec)} vs {best} "
                     f"{format(others[best], spec)})")
    return f"| {job} | " + " | ".join(cells) + " |"


def _save(out: Path, jobs, rows, args) -> None:
    args_json = {**vars(args), "out": compare.relative_path(args.out)}
    jobs_json = [{**asdict(j), "path": compare.relative_path(j.path)} for j in jobs]
    (out / "suite.json").write_text(json.dumps({"args": args_json, "jobs": jobs_json,
                                                "rows": rows}, indent=1, default=float))


def _ratio(rows, job: str, over: str, under: str = "ergodic-full", field: str = "metric_K") -> float | None:
    got = {r["method"]: r[field] for r in rows if r["job"] == job}
    if over in got and under in got and got[under] and got[under] == got[under]:
        return got[over] / got[under]
    return None


def table(jobs, rows, args) -> str:
    fmt = lambda v, spec: "—" if v is None or v != v else format(v, spec)  # noqa: E731
    lines = [f"Command: `python3 bench/suite.py --seed {args.seed} --jobs {args.jobs} --max-duration "
             f"{args.max_duration:g}`\n",
             "| job | kind | sheet mm | robots | keep-outs | K | robot time s |",
             "|---|---|---|---:|---:|---:|---:|"]
    durations = {r["job"]: r["duration_s"] for r in rows}
    for j in jobs:
        if j.name in durations:
            lines.append(f"| {j.name} | {j.kind} | {j.width_mm:g} x {j.height_mm:g} | {j.robots} | {j.keepouts} | "
                         f"{j.K} | {durations[j.name]:g} (job {j.duration_s:g}) |")
    lines += ["", "| job | method | wall s | dimples | E at K | E at 2K | E at 64 | TV | least spacing mm | outside |"
              " min sep mm |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['job']} | {r['method']} | {fmt(r['wall_s'], '.1f')} | {r['dimples']} | "
                     f"{fmt(r['metric_K'], '.2e')} | {fmt(r['metric_2K'], '.2e')} | {fmt(r['metric_64'], '.2e')} | "
                     f"{fmt(r['tv'], '.3f')} | {fmt(r['least_spacing_mm'], '.2f')} | {r['outside']} | "
                     f"{fmt(r['min_separation_mm'], '.1f')} |")
    lines += ["", "| job | SMC / ergodic at K | i.i.d. / ergodic at K | raster / ergodic at K |", "|---|---:|---:|---:|"]
    for j in jobs:
        if j.name in durations:
            lines.append(f"| {j.name} | {fmt(_ratio(rows, j.name, 'smc-full'), '.2f')} | "
                         f"{fmt(_ratio(rows, j.name, 'iid'), '.2f')} | {fmt(_ratio(rows, j.name, 'raster'), '.2f')} |")
    lines += ["", "The fidelity issue's targets:", "",
              "| job | ergodic >= 3x below SMC at K | ergodic below i.i.d. at 2K | gated: ergodic >= 3x below SMC "
              "| gated: ergodic below i.i.d. at 2K | stipple below every other on TV "
              "| stipple below every other at K = 64 |", "|---|---|---|---|---|---|---|"]
    lines += [t for j in jobs if j.name in durations and (t := targets(rows, j.name))]
    return "\n".join(lines) + "\n"


def plot(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    jobs = list(dict.fromkeys(r["job"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharex=True)
    width = 0.8 / max(len(methods), 1)
    for ax, field, title in ((axes[0], "metric_K", "dimple metric at the job's K"),
                             (axes[1], "metric_64", f"at K = {HIGH_K}")):
        for k, method in enumerate(methods):
            values = [next((r[field] for r in rows if r["job"] == j and r["method"] == method), np.nan) for j in jobs]
            ax.bar(np.arange(len(jobs)) + k * width, values, width, label=method)
        ax.set_yscale("log")
        ax.set_xticks(np.arange(len(jobs)) + 0.4 - width / 2)
        ax.set_xticklabels([j.split("-", 2)[-1] for j in jobs], rotation=60, ha="right", fontsize=7)
        ax.set_title(title)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
