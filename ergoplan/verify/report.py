"""Pictures of a verify report and one report.html that shows them with the table.

    density.png        target vs achieved dimple density, side by side, same scale, both smoothed
    dimples.png        as built: planned and logged dimples side by side, missed planned dimples marked
    paths.png          each robot's tool path in its own colour over the target; worst safety point marked
    safety.png         close-up of the worst safety point: region, path and the margin it keeps
    metric.png         ergodic metric of the dimples placed so far, over time: all robots and each one
    heterogeneity.png  pairwise trajectory heterogeneity between robots
    coverage.png       area coverage achieved vs asked in the high/medium/low-density thirds
    report.html        the table and the pictures, self-contained beside them

matplotlib with the Agg backend (no display needed).
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
from shapely.geometry import box

from .model import VerifyReport
from .table import format_figure, threshold_text

ROBOT_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                 "#bcbd22", "#7f7f7f"]
DPI = 110


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def colour(i: int) -> str:
    return ROBOT_COLOURS[i % len(ROBOT_COLOURS)]


def _outline(ax, region, **kw):
    polys = [region] if region.geom_type == "Polygon" else list(getattr(region, "geoms", []))
    first = True
    for poly in polys:
        for ring in [poly.exterior, *poly.interiors]:
            x, y = np.asarray(ring.coords).T
            ax.plot(x, y, label=kw.pop("label", None) if first else None, **kw)
            first = False


def _fill(ax, geom, label=None, **kw) -> None:
    """Fill a (Multi)Polygon with its holes left open."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    polys = [geom] if geom.geom_type == "Polygon" else [g for g in getattr(geom, "geoms", [])
                                                        if g.geom_type == "Polygon"]
    for poly in polys:
        if poly.is_empty:
            continue
        rings = [np.asarray(poly.exterior.coords)] + [np.asarray(r.coords) for r in poly.interiors]
        path = MplPath.make_compound_path(*[MplPath(r, closed=True) for r in rings])
        ax.add_patch(PathPatch(path, label=label, **kw))
        label = None


def _extent(p):
    return (0.0, p.width_mm, 0.0, p.height_mm)


def density_png(p, path: Path, tv: float | None) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), constrained_layout=True)
    cell_area = (p.width_mm / p.target.shape[1]) * (p.height_mm / p.target.shape[0])
    a = p.target_smoothed / cell_area
    b = p.dimples_smoothed / cell_area
    vmax = float(np.percentile(np.concatenate([a.ravel(), b.ravel()]), 99.5)) or 1.0
    n = sum(len(r.dimples) for r in p.robots)
    titles = (f"Target density (smoothed, sigma = {p.sigma_mm[0]:.1f} mm)",
              f"Achieved: {n:,} {'logged' if p.source == 'as-built' else 'planned'} dimples (smoothed the same way)")
    for ax, grid, title in zip(axes, (a, b), titles):
        im = ax.imshow(grid, origin="lower", extent=_extent(p), cmap="magma", vmin=0, vmax=vmax,
                       interpolation="nearest")
        _outline(ax, p.region, color="#4fc3f7", lw=1.0, label="effective tool region")
        ax.set_title(title, fontsize=11)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_aspect("equal")
    axes[0].legend(loc="upper right", fontsize=8, framealpha=0.8)
    cb = fig.colorbar(im, ax=axes, shrink=0.85)
    cb.set_label("density (fraction of all dimples per mm²)")
    if tv is not None:
        fig.suptitle(f"Density fidelity: total-variation distance {tv:.3f}  (0 = identical, 1 = nothing in common)",
                     fontsize=12)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def paths_png(p, path: Path, margin_mm: float) -> None:
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    aspect = p.height_mm / p.width_mm
    fig, ax = plt.subplots(figsize=(10.5, max(3.5, min(9.0, 6.8 * aspect)) + 0.6), constrained_layout=True)
    from matplotlib.patches import Patch

    ax.imshow(p.target, origin="lower", extent=_extent(p), cmap="Greys", alpha=0.55, interpolation="nearest")
    _fill(ax, box(0, 0, p.width_mm, p.height_mm).difference(p.region), fc="#f6d0d0", ec="none", alpha=0.6,
          zorder=0.5)
    _outline(ax, p.region, color="black", lw=1.2)
    handles = [Line2D([], [], color="black", lw=1.2, label="edge of the effective tool region"),
               Patch(fc="#f6d0d0", label="tool must not touch (keep-outs, margins,\nwhere the body would leave the sheet)")]
    n_dimples = sum(len(r.dimples) for r in p.robots)
    dot = float(np.clip(3000.0 / max(n_dimples, 1), 1.0, 9.0))
    for i, r in enumerate(p.robots):
        c = colour(i)
        if r.logged_xy is not None:
            ax.plot(r.path_xy[:, 0], r.path_xy[:, 1], color=c, lw=0.6, alpha=0.35, ls="--")
            ax.plot(r.logged_xy[:, 0], r.logged_xy[:, 1], color=c, lw=0.9, alpha=0.9)
        else:
            on = np.where(r.path_on, 1.0, np.nan)
            off = np.where(r.path_on, np.nan, 1.0)
            ax.plot(r.path_xy[:, 0] * on, r.path_xy[:, 1] * on, color=c, lw=0.9, alpha=0.9)
            ax.plot(r.path_xy[:, 0] * off, r.path_xy[:, 1] * off, color=c, lw=0.7, alpha=0.7, ls=":")
        if len(r.dimples):
            ax.scatter(r.dimples[:, 1], r.dimples[:, 2], s=dot, color=c, alpha=0.7, linewidths=0, zorder=3)
        ax.add_patch(Circle(tuple(r.start_xy), 3.0, color=c, zorder=5))
        if p.robot_diameter_mm > 0:
            ax.add_patch(Circle(tuple(r.start_xy), p.robot_diameter_mm / 2, fill=False, ec=c, ls="--", lw=0.8,
                                zorder=5))
        ax.annotate(f"R{r.robot_id}", tuple(r.start_xy), xytext=(4, 4), textcoords="offset points",
                    color=c, fontsize=9, weight="bold")
        handles.append(Line2D([], [], color=c, lw=2, label=f"robot {r.robot_id}: {len(r.dimples):,} dimples"))
    if p.robots and p.robots[0].logged_xy is not None:
        handles.append(Line2D([], [], color="grey", lw=0.8, ls="--", label="planned path (logged: solid)"))
    else:
        handles.append(Line2D([], [], color="grey", lw=0.8, ls=":", label="tool off (travel)"))
    if p.robot_diameter_mm > 0:
        handles.append(Line2D([], [], color="grey", lw=0.8, ls="--", marker="o", ms=4,
                              label=f"start and body ({p.robot_diameter_mm:g} mm)"))
    if p.worst is not None and p.worst.x_mm is not None:
        w = p.worst
        bad = w.value is not None and w.value < margin_mm
        ax.plot(w.x_mm, w.y_mm, marker="X", ms=13, color="red" if bad else "#00a000", mec="white", mew=1.2, zorder=6)
        ax.annotate(f"closest to the edge: {w.value:.2f} mm\nrobot {w.robots[0]}, t = {w.t_s:.1f} s",
                    (w.x_mm, w.y_mm), xytext=(12, -28), textcoords="offset points", fontsize=9,
                    color="red" if bad else "#006400", weight="bold",
                    bbox=dict(boxstyle="round", fc="white", ec="none", alpha=0.8))
        handles.append(Line2D([], [], marker="X", ls="", color="red" if bad else "#00a000", ms=9,
                              label="worst safety point" + (" (FAILS)" if bad else "")))
    ax.set_xlim(0, p.width_mm)
    ax.set_ylim(0, p.height_mm)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(("As-built tool paths" if p.source == "as-built" else "Planned tool paths")
                 + " over the target density (darker = more dimples wanted)", fontsize=11)
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def safety_png(p, path: Path, margin_mm: float) -> None:
    plt = _plt()
    w = p.worst
    fig, ax = plt.subplots(figsize=(6.2, 5.6), constrained_layout=True)
    if w is None or w.x_mm is None:
        ax.text(0.5, 0.5, "no path to check", ha="center", va="center")
        fig.savefig(path, dpi=DPI)
        plt.close(fig)
        return
    half = max(10.0, 4 * abs(w.value or 0.0), 3 * margin_mm)
    x0, x1, y0, y1 = w.x_mm - half, w.x_mm + half, w.y_mm - half, w.y_mm + half

    window = box(x0, y0, x1, y1)
    inside = p.region.intersection(window)
    outside = window.difference(p.region)
    _fill(ax, inside, fc="#d8f0d8", ec="none", label="tool may touch")
    _fill(ax, outside, fc="#f6d0d0", ec="none", label="tool must not touch")
    _outline(ax, p.region, color="black", lw=1.2)
    if margin_mm > 0:
        inner = p.region.buffer(-margin_mm)
        if not inner.is_empty:
            _outline(ax, inner, color="black", lw=0.8, ls="--", label=f"required margin {margin_mm:g} mm")
    rid = w.robots[0] if w.robots else None
    for i, r in enumerate(p.robots):
        xy = r.logged_xy if r.logged_xy is not None else r.path_xy
        near = (np.abs(xy[:, 0] - w.x_mm) < 2 * half) & (np.abs(xy[:, 1] - w.y_mm) < 2 * half)
        seen = (np.abs(xy[:, 0] - w.x_mm) < half) & (np.abs(xy[:, 1] - w.y_mm) < half)
        if seen.any():
            seg = np.where(near[:, None], xy, np.nan)
            ax.plot(seg[:, 0], seg[:, 1], color=colour(i), lw=2.0 if r.robot_id == rid else 1.0,
                    label=f"robot {r.robot_id} tool path")
            d = r.dimples
            dn = d[(np.abs(d[:, 1] - w.x_mm) < half) & (np.abs(d[:, 2] - w.y_mm) < half)] if len(d) else d
            if len(dn):
                ax.scatter(dn[:, 1], dn[:, 2], s=14, color=colour(i), edgecolors="black", linewidths=0.4, zorder=4)
    bad = w.value is not None and w.value < margin_mm
    ax.plot(w.x_mm, w.y_mm, marker="X", ms=14, color="red" if bad else "#00a000", mec="white", mew=1.2, zorder=6,
            label="worst point")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    verdict = "FAILS" if bad else "passes"
    ax.set_title(f"Closest approach to the region's edge: {w.value:.3f} mm ({verdict}, needs >= {margin_mm:g} mm)\n"
                 f"robot {rid}, t = {w.t_s:.2f} s, at ({w.x_mm:.1f}, {w.y_mm:.1f}) mm", fontsize=10)
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def dimples_png(p, path: Path) -> None:
    """Planned and as-built dimples side by side on the same axes; missed planned dimples marked."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.4), constrained_layout=True, sharex=True, sharey=True)
    missed = p.missed_dimples if p.missed_dimples is not None else np.zeros((0, 2))
    logged = [r.dimples for r in p.robots if len(r.dimples)]
    n_logged = sum(len(d) for d in logged)
    for ax in axes:
        _outline(ax, p.region, color="#2e7d32", lw=0.8)
        ax.set_xlim(0, p.width_mm)
        ax.set_ylim(0, p.height_mm)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    planned = p.planned_dimples
    axes[0].scatter(planned[:, 0], planned[:, 1], s=2, c="#444", label=f"planned ({len(planned):,})")
    for i, r in enumerate(p.robots):
        if len(r.dimples):
            axes[1].scatter(r.dimples[:, 1], r.dimples[:, 2], s=2, c=colour(i), label=f"robot {r.robot_id}")
    for ax in axes:
        if len(missed):
            ax.scatter(missed[:, 0], missed[:, 1], s=14, marker="x", c="#c62828", lw=0.8,
                       label=f"missed ({len(missed):,})")
        ax.legend(fontsize=8, loc="upper right", markerscale=2)
    axes[0].set_title(f"Planned dimples ({len(planned):,})", fontsize=11)
    axes[1].set_title(f"As built ({n_logged:,} logged)", fontsize=11)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def metric_png(p, path: Path, threshold: float | None) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.5, 4.6), constrained_layout=True)
    t = p.metric_t_s
    for i, r in enumerate(p.robots):
        ax.plot(t, p.metric_per_robot[i], color=colour(i), lw=1.1, alpha=0.85, label=f"robot {r.robot_id} alone")
    ax.plot(t, p.metric_collective, color="black", lw=2.4, label="all robots together")
    if threshold is not None and threshold > 0:
        ax.axhline(threshold, color="red", ls="--", lw=1.2, label=f"acceptance: <= {threshold:g}")
    ax.set_yscale("log")
    ax.set_xlabel("robot time (s)")
    ax.set_ylabel("ergodic metric (log scale)")
    ax.set_title("Ergodic metric of the dimples placed so far (lower = closer to the target)", fontsize=11)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, loc="upper right")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def heterogeneity_png(p, path: Path) -> None:
    plt = _plt()
    n = len(p.robots)
    fig, ax = plt.subplots(figsize=(1.6 + 0.65 * max(n, 2) + 1.6, 1.2 + 0.65 * max(n, 2)), constrained_layout=True)
    m = p.heterogeneity if n else np.zeros((1, 1))
    im = ax.imshow(m, cmap="viridis", vmin=0)
    labels = [f"R{r.robot_id}" for r in p.robots]
    ax.set_xticks(range(n), labels)
    ax.set_yticks(range(n), labels)
    vmax = float(m.max()) if m.size else 0.0
    if n <= 12:
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{m[i, j]:.3g}", ha="center", va="center", fontsize=8,
                        color="white" if m[i, j] < 0.6 * vmax else "black")
    ax.set_xlabel("robot")
    ax.set_ylabel("robot")
    mean = float(m[np.triu_indices(n, 1)].mean()) if n > 1 else 0.0
    ax.set_title(f"Trajectory heterogeneity between robots\n(0 = same coverage; mean {mean:.3g})", fontsize=10)
    fig.colorbar(im, ax=ax, shrink=0.8)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def coverage_png(p, path: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.2), constrained_layout=True)
    names = [t[0] for t in p.terciles]
    achieved = np.array([t[1] for t in p.terciles]) * 100
    expected = np.array([t[2] for t in p.terciles]) * 100
    x = np.arange(len(names))
    ax.bar(x - 0.2, expected, 0.4, color="#bbbbbb", label="asked by the target")
    ax.bar(x + 0.2, achieved, 0.4, color="#1f77b4", label="achieved")
    for xi, a, e in zip(x, achieved, expected):
        ax.text(xi + 0.2, a, f"{a / e:.2f}x" if e > 0 else "", ha="center", va="bottom", fontsize=9)
    ax.set_xticks(x, [f"{n} density" for n in names])
    ax.set_ylabel("area covered by dimples (%)")
    ax.set_title("Area coverage in each third of the target", fontsize=11)
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def write_report(report: VerifyReport, folder: Path) -> Path:
    """PNGs and report.html into folder; the table only if there is nothing to draw."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    p = report.pictures
    images = []
    if p is not None:
        prefix = "as-built." if p.source == "as-built" else ""
        tv = _figure(report, prefix + "coverage.tv-distance")
        margin = report.thresholds.min_safe_margin_mm if report.thresholds else 0.0
        metric_max = report.thresholds.max_ergodic_metric if report.thresholds else None
        jobs = [("density.png", lambda f: density_png(p, f, tv),
                 "Left: the target density. Right: where the dimples went. Both are blurred at the job's feature "
                 "scale so that only differences a person would see remain; the more alike, the better."),
                ("paths.png", lambda f: paths_png(p, f, margin),
                 "Each robot's tool path in its own colour (dots: dimples) over the target; the cross marks the "
                 "point that comes closest to the edge of where the tool may touch."),
                ("safety.png", lambda f: safety_png(p, f, margin),
                 "Close-up of that closest point: green is where the tool may touch, red is off-limits."),
                ("metric.png", lambda f: metric_png(p, f, metric_max),
                 "How close the dimples placed so far are to the target (ergodic metric), over time, for all "
                 "robots together (black) and for each robot alone."),
                ("coverage.png", lambda f: coverage_png(p, f),
                 "Fraction of the area dimpled in the densest, middle and lightest thirds of the target, against "
                 "what the target asks for with the same number of dimples."),
                ("heterogeneity.png", lambda f: heterogeneity_png(p, f),
                 "How differently each pair of robots covered the workpiece (0: they covered it the same way).")]
        if p.planned_dimples is not None:
            jobs.insert(1, ("dimples.png", lambda f: dimples_png(p, f),
                            "Left: the planned dimples. Right: the dimples the robots logged, in each robot's colour. "
                            "Red crosses: planned dimples that no logged dimple placed within the on-plan tolerance "
                            "(missed)."))
        for name, draw, caption in jobs:
            if name == "coverage.png" and not p.terciles:
                continue
            if name == "heterogeneity.png" and len(p.robots) < 2:
                continue
            draw(folder / name)
            images.append((name, caption))
    out = folder / "report.html"
    out.write_text(_html(report, images))
    return out


def _figure(report, name):
    try:
        return report.check(name).figure
    except KeyError:
        return None


STATUS_CSS = {"pass": "#1b7f1b", "FAIL": "#c62828", "info": "#00838f", "skip": "#777"}


def _html(report: VerifyReport, images) -> str:
    e = html.escape
    verdict = ("<p class='verdict ok'>PASSED: all {} checks</p>".format(len(report.checks)) if report.passed else
               "<p class='verdict bad'>FAILED: {}</p>".format(e(", ".join(c.name for c in report.failures))))
    rows = []
    for c in report.checks:
        where = e(c.where.describe()) if c.where and c.status == "FAIL" else ""
        rows.append(f"<tr><td><code>{e(c.name)}</code></td><td style='color:{STATUS_CSS[c.status]};font-weight:bold'>"
                    f"{e(c.status)}</td><td class='num'>{e(format_figure(c.figure, c.unit))}</td>"
                    f"<td>{e(threshold_text(c))}</td><td>{e(c.detail)}{'<br><small>' + where + '</small>' if where else ''}"
                    "</td></tr>")
    figures = "\n".join(f"<figure><img src='{e(name)}' alt='{e(name)}'><figcaption>{e(caption)}</figcaption></figure>"
                        for name, caption in images)
    t = report.thresholds
    source = f"Thresholds from the {e(t.source)}." if t else ""
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>ergoplan verify {e(report.plan_id or '')}</title>
<style>
body {{ font-family: system-ui, sans-serif; margin: 2em; color: #222; max-width: 1200px; }}
table {{ border-collapse: collapse; width: 100%; font-size: 14px; }}
td, th {{ border-bottom: 1px solid #ddd; padding: 4px 8px; text-align: left; vertical-align: top; }}
td.num {{ text-align: right; white-space: nowrap; }}
.verdict {{ font-size: 20px; font-weight: bold; }} .ok {{ color: #1b7f1b; }} .bad {{ color: #c62828; }}
figure {{ margin: 2em 0; }} img {{ max-width: 100%; border: 1px solid #eee; }}
figcaption {{ color: #555; font-size: 14px; max-width: 900px; }}
</style></head><body>
<h1>ergoplan verify</h1>
<p>Plan <code>{e(report.folder)}</code>{' (plan id ' + e(report.plan_id) + ')' if report.plan_id else ''}
{('<br>As built: <code>' + e(report.as_built) + '</code>') if report.as_built else ''}</p>
{verdict}
<p>{source}</p>
<table><tr><th>check</th><th>status</th><th>figure</th><th>threshold</th><th>detail</th></tr>
{''.join(rows)}
</table>
{figures}
</body></html>
"""
