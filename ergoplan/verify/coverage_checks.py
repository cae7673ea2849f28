"""Coverage and task-division checks of a set of dimples and paths (the plan's or the logged ones).

    coverage.dimple-metric    ergodic metric of all dimples vs the target <= max_ergodic_metric
    coverage.dimple-metric-64   the dimple metric at K = 64, where sharp edges show (reported)
    coverage.dimple-spacing   least distance between two planned dimples >= min_dimple_spacing_mm
    coverage.trajectory-metric  the same of the time-weighted tool-on path (reported)
    coverage.tv-distance      TV distance of the smoothed dimple density to the smoothed target <= max
    coverage.high|medium|low  area coverage achieved in each third of the target vs asked (reported)
    task.heterogeneity        mean pairwise trajectory heterogeneity (reported)
    task.area-per-robot       fraction of the region each robot's tool-on path visits (reported)

The figures themselves are in coverage.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..ergodic import (FourierBasis, coefficient_sums, density_coefficients, ergodic_metric, heterogeneity,
                       pairwise_heterogeneity)
from .coverage import (HIGH_K, dimple_spacing, feature_grid, feature_sigma_mm, high_k_metric, metric_over_time,
                       smoothed_densities, tercile_coverage, tv_distance, visited_fraction)
from .model import Check, Thresholds, Where, gate, info
from .motion import Motion

METRIC_POINTS = 80
MIDPOINTS_PER_PIECE = 4


@dataclass(frozen=True)
class CoverageResult:
    """The coverage checks and the figures the pictures draw."""

    checks: tuple[Check, ...]
    target_smoothed: np.ndarray
    dimples_smoothed: np.ndarray
    sigma_mm: tuple[float, float]
    metric_t_s: np.ndarray
    metric_collective: np.ndarray
    metric_per_robot: np.ndarray
    heterogeneity: np.ndarray
    terciles: tuple


def coverage_checks(dimples: dict[int, np.ndarray], motions: list[Motion], target: np.ndarray,
                    basis: FourierBasis, region, dimple_diameter_mm: float, thresholds: Thresholds,
                    prefix: str = "") -> CoverageResult:
    """Ergodic metrics, TV distance, terciles, heterogeneity and per-robot area of a set of dimples
    (D, 3) [t_ms, x_mm, y_mm] per robot and of the robots' paths."""
    W, H = basis.width_mm, basis.height_mm
    phi_k = density_coefficients(target, basis)
    ids = [m.robot_id for m in motions]
    all_d = np.concatenate([dimples[i][:, 1:3] for i in ids if i in dimples] + [np.zeros((0, 2))])
    checks = []
    n = len(all_d)
    if n:
        e_d = ergodic_metric(coefficient_sums(all_d, basis) / n, phi_k, basis)
        checks.append(gate(prefix + "coverage.dimple-metric", e_d, "<=", thresholds.max_ergodic_metric, "",
                           f"{n} dimples vs the target, K = {basis.K} (pinned convention)"))
    else:
        checks.append(gate(prefix + "coverage.dimple-metric", None, "<=", thresholds.max_ergodic_metric, "",
                           "no dimples"))

    checks.extend(sharp_checks(all_d, target, W, H, thresholds.min_dimple_spacing_mm, dimple_diameter_mm, prefix))

    # time-weighted tool-on path: midpoint rule along the exact path
    c_robot = []
    total_sum, total_w = np.zeros((basis.K, basis.K)), 0.0
    for m in motions:
        pts, w = m.midpoints(MIDPOINTS_PER_PIECE)
        if len(pts):
            s = coefficient_sums(pts, basis, w)
            total_sum += s
            total_w += w.sum()
            c_robot.append(s / w.sum())
        else:
            c_robot.append(np.zeros((basis.K, basis.K)))
    if total_w > 0:
        e_t = ergodic_metric(total_sum / total_w, phi_k, basis)
        checks.append(info(prefix + "coverage.trajectory-metric", e_t, "",
                           f"time-weighted tool-on path of {len(motions)} robots, {total_w:.1f} s of tool time"))
    else:
        checks.append(info(prefix + "coverage.trajectory-metric", None, "", "the tool is never on"))

    sigma = feature_sigma_mm(W, H, basis.K, thresholds.feature_mm)
    t_s, d_s = smoothed_densities(target, all_d, W, H, sigma)
    tv = tv_distance(t_s, d_s) if n else 1.0
    checks.append(gate(prefix + "coverage.tv-distance", tv, "<=", thresholds.max_tv_distance, "",
                       f"dimple density vs target, both smoothed with a Gaussian of sigma "
                       f"{sigma[0]:.1f} x {sigma[1]:.1f} mm (0 = identical, 1 = disjoint)"))

    terciles = tercile_coverage(target, all_d, W, H, dimple_diameter_mm)
    for tc in terciles:
        checks.append(info(prefix + f"coverage.{tc.name}", tc.achieved, "fraction",
                           f"{tc.name}-density third ({tc.area_mm2:,.0f} mm^2): {_pct(tc.achieved)} of its area dimpled, "
                           f"the target asks {_pct(tc.expected)} ({tc.ratio:.2f}x), {tc.dimples} dimples", reference=tc.expected))

    c_robot = np.array(c_robot)
    pairs = pairwise_heterogeneity(c_robot, basis) if len(c_robot) else np.zeros((0, 0))
    het = heterogeneity(c_robot, basis)
    checks.append(info(prefix + "task.heterogeneity", het, "",
                       f"mean over {len(ids) * (len(ids) - 1) // 2} robot pairs of sum Lambda_k (c_k^i - c_k^j)^2"
                       if len(ids) > 1 else "one robot"))

    mask, _, _ = feature_grid(W, H, basis.K, region)
    cell = min(W, H) / (2 * basis.K)
    fractions, union = [], []
    for m in motions:
        speed = float(np.max(m.tool_speed())) if len(m) else 0.0
        _, xy, on = m.sample(max(0.5 * cell / max(speed, 1e-9), 1e-3))
        union.append(xy[on])
        fractions.append(Where((m.robot_id,), value=visited_fraction(xy[on], mask, W, H)))
    all_frac = visited_fraction(np.concatenate(union + [np.zeros((0, 2))]), mask, W, H)
    each = ", ".join(f"robot {w.robots[0]} {w.value:.0%}" for w in fractions)
    checks.append(info(prefix + "task.area-per-robot", all_frac, "fraction",
                       f"all robots visit {all_frac:.0%} of the region's {cell:.1f} mm cells; {each}",
                       items=tuple(fractions)))

    end = max((m.end_s for m in motions), default=0.0)
    times = np.linspace(0.0, end, METRIC_POINTS + 1)[1:] if end > 0 else np.zeros(0)
    per = [np.column_stack([dimples[i][:, 0] / 1000.0, dimples[i][:, 1:3]]) if i in dimples else np.zeros((0, 3))
           for i in ids]
    collective, per_robot = metric_over_time(per, basis, phi_k, times)
    return CoverageResult(tuple(checks), t_s, d_s, sigma, times, collective, per_robot, pairs, terciles)


def sharp_checks(points: np.ndarray, target: np.ndarray, W: float, H: float, spacing_mm: float | None,
                 dimple_diameter_mm: float, prefix: str = "") -> list[Check]:
    """The dimple metric at K = 64 (reported) and the least spacing between dimples: a gate for a plan
    whose job sets acceptance.min_dimple_spacing_mm, else reported with the pairs closer than the dimple
    diameter (stacked); reported for as-built dimples, which the robots place."""
    if len(points) == 0:
        return [info(prefix + "coverage.dimple-metric-64", None, "", "no dimples")]
    out = [info(prefix + "coverage.dimple-metric-64", high_k_metric(points, target, W, H), "",
                f"{len(points)} dimples vs the target, K = {HIGH_K} (pinned convention)")]
    if len(points) < 2:
        return out
    limit = dimple_diameter_mm if spacing_mm is None else spacing_mm
    s = dimple_spacing(points, limit)
    a, b = points[s.pair[0]], points[s.pair[1]]
    where = Where((), None, float(0.5 * (a[0] + b[0])), float(0.5 * (a[1] + b[1])), s.least_mm)
    what = ("acceptance.min_dimple_spacing_mm" if spacing_mm is not None else
            "the dimple diameter: stacked; set acceptance.min_dimple_spacing_mm to gate it")
    detail = f"least {s.least_mm:.3f} mm between two dimples; {s.close_pairs} pairs closer than {limit:g} mm ({what})"
    name = prefix + "coverage.dimple-spacing"
    out.append(gate(name, s.least_mm, ">=", spacing_mm, "mm", detail, where) if spacing_mm is not None and not prefix
               else info(name, s.least_mm, "mm", detail, where, reference=limit))
    return out


def _pct(x: float) -> str:
    return f"{x:.2%}" if abs(x) >= 0.01 or x == 0 else f"{x * 100:.3g}%"
