"""The named checks of `ergoplan verify`, and `run_checks` that runs them all on a plan folder.

    integrity.*   the folder is the plan its manifest describes (see integrity.py)
    safety.dimples            every planned dimple >= min_safe_margin_mm inside the effective tool region
    safety.tool-path          the same for every point of the tool's path, between records included
                              (the exact arc of the held command, certified to 0.001 mm)
    safety.bodies-on-workpiece  every robot body (disc) stays on the workpiece along its path
    dynamics.wheel-speed      |v -+ w b/2| <= headroom fraction x max wheel speed at every record
    dynamics.wheel-accel      change of each wheel's speed between records / their time step
                              <= headroom fraction x max accel
    robots.separation         least distance between any two bodies over time >= the clearance
                              (< 0: contact)
    plan.dimples-on-path      every planned dimple lies on the tool path at its time, with the tool on
    coverage.dimple-metric    ergodic metric of all dimples vs the target <= max_ergodic_metric
    coverage.dimple-metric-64   the dimple metric at K = 64, where sharp edges show (reported)
    coverage.dimple-spacing   least distance between two planned dimples >= min_dimple_spacing_mm
    coverage.trajectory-metric  the same of the time-weighted tool-on path (reported)
    coverage.tv-distance      TV distance of the smoothed dimple density to the smoothed target <= max
    coverage.high|medium|low  area coverage achieved in each third of the target vs asked (reported)
    task.heterogeneity        mean pairwise trajectory heterogeneity (reported)
    task.area-per-robot       fraction of the region each robot's tool-on path visits (reported)

Float tolerance: the records are float32, so limits are compared with 1e-3 relative slack.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon

from ..ergodic import (FourierBasis, coefficient_sums, density_coefficients, ergodic_metric, heterogeneity,
                       pairwise_heterogeneity)
from ..errors import InputError
from .coverage import (HIGH_K, dimple_spacing, feature_grid, feature_sigma_mm, high_k_metric, metric_over_time,
                       smoothed_densities, tercile_coverage, tv_distance, visited_fraction)
from .integrity import open_plan
from .model import Check, Pictures, RobotPicture, Thresholds, VerifyReport, Where, gate, info, skip
from .motion import DEFAULT_TOL_MM, Motion, path_minimum

LIMIT_RTOL = 1e-3
ON_PATH_TOL_MM = 0.25
METRIC_POINTS = 80
MIDPOINTS_PER_PIECE = 4
MAX_LISTED = 20
AS_BUILT_GATES = ("min_placed_fraction", "max_as_built_ratio", "max_tracking_p95_mm")


# ---------------------------------------------------------------- geometry helpers

class RegionDistance:
    """Exact signed distance (mm) to the boundary of a shapely region: positive inside."""

    def __init__(self, region):
        self.region = region
        self.boundary = region.boundary
        shapely.prepare(self.region)
        self.holes = [Polygon(ring) for poly in getattr(region, "geoms", [region]) for ring in poly.interiors]

    def __call__(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, float).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros(0)
        d = shapely.distance(self.boundary, shapely.points(xy))
        inside = shapely.contains_xy(self.region, xy[:, 0], xy[:, 1])
        return np.where(inside, d, -d)

    def describe(self, x: float, y: float, d: float) -> str:
        if d >= 0:
            return "inside the region"
        if any(h.contains(shapely.Point(x, y)) for h in self.holes):
            return "in a keep-out (hole) or its margin"
        return "outside the safe region"


def box_distance(width_mm: float, height_mm: float, radius_mm: float):
    """Signed room (mm) a disc centred at xy has to the workpiece edges: >= 0 means it is on the workpiece."""
    def f(xy):
        xy = np.asarray(xy, float).reshape(-1, 2)
        return np.minimum.reduce([xy[:, 0] - radius_mm, width_mm - radius_mm - xy[:, 0],
                                  xy[:, 1] - radius_mm, height_mm - radius_mm - xy[:, 1]])
    return f


# ---------------------------------------------------------------- safety

def dimple_safety(dimples: dict[int, np.ndarray], sd: RegionDistance, margin_mm: float,
                  name: str = "safety.dimples") -> Check:
    """Least signed distance of any dimple to the region boundary, against the margin."""
    worst, where, bad, total = np.inf, None, [], 0
    for rid, d in dimples.items():
        if len(d) == 0:
            continue
        total += len(d)
        dist = sd(d[:, 1:3])
        i = int(np.argmin(dist))
        if dist[i] < worst:
            worst = float(dist[i])
            where = Where((rid,), d[i, 0] / 1000.0, d[i, 1], d[i, 2], worst, note=sd.describe(d[i, 1], d[i, 2], worst))
        for j in np.flatnonzero(dist < margin_mm)[:MAX_LISTED]:
            bad.append(Where((rid,), d[j, 0] / 1000.0, d[j, 1], d[j, 2], float(dist[j])))
        bad_count = int((dist < margin_mm).sum())
        if bad_count > MAX_LISTED:
            bad.append(Where((rid,), note=f"and {bad_count - MAX_LISTED} more"))
    if total == 0:
        return skip(name, "no dimples")
    n_bad = sum(1 for w in bad if w.value is not None)
    detail = (f"{total} dimples; closest {worst:.3f} mm from the boundary" if worst >= margin_mm else
              f"{n_bad} of {total} dimples closer than {margin_mm:g} mm; worst {worst:.3f} mm: {where.describe()}")
    return gate(name, worst, ">=", margin_mm, "mm", detail, where, tuple(bad))


def path_safety(motions: list[Motion], f, margin_mm: float, name: str, what: str, point: str = "tool",
                tol: float = DEFAULT_TOL_MM) -> Check:
    """Certified least value of f (a 1-Lipschitz signed distance) along every robot's continuous path."""
    worst, where, items, pieces, rounds = np.inf, None, [], 0, 0
    for m in motions:
        if len(m) == 0:
            continue
        at = m.tool_at if point == "tool" else m.centre_at
        rate = m.tool_speed() if point == "tool" else m.centre_speed()
        res = path_minimum(lambda idx, tau: f(at(idx, tau)), rate, m.duration_s, margin_mm, tol)
        pieces += len(m)
        rounds = max(rounds, res.rounds)
        if res.value < worst:
            xy = at(np.array([res.piece]), np.array([res.tau_s]))[0]
            worst = res.value
            note = f.describe(xy[0], xy[1], worst) if hasattr(f, "describe") else ""
            where = Where((m.robot_id,), float(m.t_s[res.piece] + res.tau_s), float(xy[0]), float(xy[1]), worst,
                          note=note)
        bad = np.flatnonzero(res.piece_min < margin_mm)
        for p in bad[:MAX_LISTED]:
            xy = at(np.array([p]), np.array([res.piece_tau_s[p]]))[0]
            between = 0.0 < res.piece_tau_s[p] < m.duration_s[p]
            items.append(Where((m.robot_id,), float(m.t_s[p] + res.piece_tau_s[p]), float(xy[0]), float(xy[1]),
                               float(res.piece_min[p]), note="between records" if between else "at a record"))
        if len(bad) > MAX_LISTED:
            items.append(Where((m.robot_id,), note=f"and {len(bad) - MAX_LISTED} more steps"))
    if pieces == 0:
        return skip(name, "no path")
    n_bad = sum(1 for w in items if w.value is not None)
    detail = (f"{pieces} steps, continuous path checked to {tol:g} mm; closest {worst:.3f} mm {what}"
              if worst >= margin_mm else
              f"{n_bad} steps come closer than {margin_mm:g} mm {what}; worst {worst:.3f} mm: {where.describe()}")
    return gate(name, worst, ">=", margin_mm, "mm", detail, where, tuple(items))


def separation(motions: list[Motion], diameter_mm: float, allow_contacts: bool, name: str = "robots.separation",
               tol: float = DEFAULT_TOL_MM, clearance_mm: float = 0.0) -> Check:
    """Least distance between any two robot bodies over time, along the continuous paths, against the
    clearance (passes when it is >= clearance_mm; contacts allowed by allow_contacts pass regardless);
    contacts (distance < 0) listed with their time span and place."""
    if len(motions) < 2:
        return info(name, None, "mm", "one robot: no one to meet")
    grid = np.unique(np.concatenate([np.append(m.t_s, m.end_s) for m in motions if len(m)]))
    t0, dt = grid[:-1], np.diff(grid)
    mid = t0 + 0.5 * dt
    worst, where, contacts = np.inf, None, []
    for a in range(len(motions)):
        for b in range(a + 1, len(motions)):
            ma, mb = motions[a], motions[b]
            ia, _ = ma.index_at(mid)
            ib, _ = mb.index_at(mid)
            rate = ma.centre_speed()[ia] + mb.centre_speed()[ib]

            def gap(idx, tau, ma=ma, mb=mb):
                t = t0[idx] + tau
                pa, pb = ma.centre_at(*ma.index_at(t)), mb.centre_at(*mb.index_at(t))
                return np.hypot(*(pa - pb).T) - diameter_mm

            res = path_minimum(gap, rate, dt, clearance_mm, tol)
            if res.value < worst:
                t = t0[res.piece] + res.tau_s
                pa, pb = ma.centre_at(*ma.index_at(np.array([t]))), mb.centre_at(*mb.index_at(np.array([t])))
                c = 0.5 * (pa[0] + pb[0])
                worst = res.value
                where = Where((ma.robot_id, mb.robot_id), float(t), float(c[0]), float(c[1]), worst)
            touching = res.piece_min < 0
            if touching.any():
                starts = np.flatnonzero(touching & ~np.r_[False, touching[:-1]])
                ends = np.flatnonzero(touching & ~np.r_[touching[1:], False])
                for s, e in zip(starts, ends):
                    k = s + int(np.argmin(res.piece_min[s:e + 1]))
                    t = t0[k] + res.piece_tau_s[k]
                    pa, pb = ma.centre_at(*ma.index_at(np.array([t]))), mb.centre_at(*mb.index_at(np.array([t])))
                    c = 0.5 * (pa[0] + pb[0])
                    contacts.append(Where((ma.robot_id, mb.robot_id), float(t), float(c[0]), float(c[1]),
                                          float(res.piece_min[k]),
                                          note=f"from {t0[s]:.2f} s to {t0[e] + dt[e]:.2f} s"))
    if contacts:
        span = "; ".join(w.describe() + f", overlap {-w.value:.2f} mm" for w in contacts[:3])
        detail = (f"{len(contacts)} contact{'s' * (len(contacts) != 1)} ({'allowed' if allow_contacts else 'not allowed'}"
                  f" by acceptance.allow_contacts): {span}" + (" ..." if len(contacts) > 3 else ""))
    else:
        detail = f"no contacts; closest approach {worst:.2f} mm between bodies: {where.describe()}"
    if clearance_mm > 0:
        detail += f"; clearance {clearance_mm:g} mm"
        if not contacts and worst < clearance_mm - tol:
            detail += " not kept"
    passed = allow_contacts or (not contacts and worst >= clearance_mm - tol)
    return Check(name, float(worst), float(clearance_mm), "mm", passed, detail, where,
                 ">=" if not allow_contacts else "info", tuple(contacts[:MAX_LISTED]))


# ---------------------------------------------------------------- dynamics

def wheel_checks(robots, model: dict) -> tuple[Check, Check]:
    """Wheel speeds at every record and wheel accelerations between consecutive records, and from rest
    to the first record's command, against the limits scaled by the plan's headroom fraction (1 when
    the manifest has none)."""
    b = float(model["wheel_base_mm"])
    fraction = float(model.get("headroom_fraction", 1.0))
    vmax, amax = fraction * float(model["max_wheel_speed_mm_s"]), fraction * float(model["max_accel_mm_s2"])
    worst_v, where_v, worst_a, where_a = 0.0, None, 0.0, None
    over_v, over_a = [], []
    for r in robots:
        rec = r.records
        if len(rec) == 0:
            continue
        v = rec["speed_mm_s"].astype(float)
        w = rec["turn_rad_s"].astype(float)
        wheels = np.stack([v - 0.5 * w * b, v + 0.5 * w * b], 1)
        t = rec["t_ms"].astype(float) / 1000.0
        speed = np.abs(wheels).max(1)
        i = int(np.argmax(speed))
        if speed[i] > worst_v:
            worst_v, where_v = float(speed[i]), Where((r.robot_id,), float(t[i]), float(rec["x_mm"][i]),
                                                      float(rec["y_mm"][i]), float(speed[i]))
        for j in np.flatnonzero(speed > vmax * (1 + LIMIT_RTOL))[:MAX_LISTED]:
            over_v.append(Where((r.robot_id,), float(t[j]), float(rec["x_mm"][j]), float(rec["y_mm"][j]),
                                float(speed[j])))
        if len(rec) > 1:
            # the robot starts from rest: its first command must be reachable in one step too
            steps_s = np.diff(t)
            from_rest = np.vstack([np.zeros((1, 2)), wheels])
            accel = np.abs(np.diff(from_rest, axis=0)).max(1) / np.concatenate([steps_s[:1], steps_s])
            k = int(np.argmax(accel))
            if accel[k] > worst_a:
                worst_a, where_a = float(accel[k]), Where((r.robot_id,), float(t[k]), float(rec["x_mm"][k]),
                                                          float(rec["y_mm"][k]), float(accel[k]))
            for j in np.flatnonzero(accel > amax * (1 + LIMIT_RTOL))[:MAX_LISTED]:
                over_a.append(Where((r.robot_id,), float(t[j]), float(rec["x_mm"][j]),
                                    float(rec["y_mm"][j]), float(accel[j])))

    def detail(worst, limit, where, over, what):
        headroom = f"headroom {fraction:g} x {limit / fraction:g}"
        if not over:
            return f"fastest {what} {worst:.2f} of {limit:g} ({worst / limit:.1%}; {headroom})" + (
                f": {where.describe()}" if where else "")
        return (f"{len(over)} records over the limit ({headroom}); worst {worst:.3f} ({worst / limit - 1:+.2%}): "
                f"{where.describe()}")

    speed_check = gate("dynamics.wheel-speed", worst_v, "<=", vmax, "mm/s",
                       detail(worst_v, vmax, where_v, over_v, "wheel"), where_v, tuple(over_v), vmax * LIMIT_RTOL)
    accel_check = gate("dynamics.wheel-accel", worst_a, "<=", amax, "mm/s^2",
                       detail(worst_a, amax, where_a, over_a, "wheel change"), where_a, tuple(over_a),
                       amax * LIMIT_RTOL)
    return speed_check, accel_check


def dimples_on_path(robots, motions: list[Motion]) -> Check:
    """Each planned dimple is where the tool is at its time, and the tool is on then."""
    worst, where, items, total = 0.0, None, [], 0
    for r, m in zip(robots, motions):
        d = r.dimples
        if len(d) == 0 or len(m) == 0:
            continue
        total += len(d)
        idx, tau = m.index_at(d[:, 0] / 1000.0)
        dist = np.hypot(*(m.tool_at(idx, tau) - d[:, 1:3]).T)
        off = ~m.tool_on[idx] | (d[:, 0] / 1000.0 > m.end_s) | (d[:, 0] / 1000.0 < m.t_s[0])
        dist = np.where(off, np.inf, dist)
        k = int(np.argmax(dist))
        if dist[k] > worst:
            worst = float(dist[k])
            where = Where((r.robot_id,), d[k, 0] / 1000.0, d[k, 1], d[k, 2], worst,
                          note="tool off or outside the plan's time" if off[k] else "")
        for j in np.flatnonzero(dist > ON_PATH_TOL_MM)[:MAX_LISTED]:
            items.append(Where((r.robot_id,), d[j, 0] / 1000.0, d[j, 1], d[j, 2],
                               float(dist[j]) if np.isfinite(dist[j]) else None,
                               note="tool off then" if off[j] else "off the path"))
    if total == 0:
        return skip("plan.dimples-on-path", "no dimples")
    n_bad = len(items)
    detail = (f"{total} dimples on the tool path at their times, within {worst:.3f} mm" if n_bad == 0 else
              f"{n_bad} dimples not on the tool path or fired with the tool off: {where.describe()}")
    figure = worst if np.isfinite(worst) else None
    return Check("plan.dimples-on-path", figure, ON_PATH_TOL_MM, "mm", n_bad == 0, detail, where, "<=", tuple(items))


# ---------------------------------------------------------------- coverage and task division

@dataclass(frozen=True)
class CoverageResult:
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


# ---------------------------------------------------------------- the whole run

def resolve_thresholds(manifest: dict, job=None, overrides: dict | None = None) -> Thresholds:
    """Acceptance from the job (with --job) or the manifest, then command-line overrides."""
    if job is not None:
        a = job.acceptance
        values = {"max_ergodic_metric": a.max_ergodic_metric, "min_safe_margin_mm": a.min_safe_margin_mm,
                  "allow_contacts": a.allow_contacts, "max_tv_distance": a.max_tv_distance,
                  "min_placed_fraction": a.min_placed_fraction, "max_as_built_ratio": a.max_as_built_ratio,
                  "max_tracking_p95_mm": a.max_tracking_p95_mm}
        source = "job"
    else:
        a = manifest.get("acceptance") or {}
        values = {"max_ergodic_metric": float(a.get("max_ergodic_metric", 0.02)),
                  "min_safe_margin_mm": float(a.get("min_safe_margin_mm", 0.0)),
                  "allow_contacts": bool(a.get("allow_contacts", False)),
                  "max_tv_distance": float(a.get("max_tv_distance", 0.35)),
                  **{k: float(a.get(k, _acceptance_default(k))) for k in AS_BUILT_GATES}}
        source = "manifest"
    extra = {"feature_mm": None, "on_plan_mm": 2.0, "min_dimple_spacing_mm": None}
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    unknown = set(given) - set(values) - set(extra)
    if unknown:
        raise InputError(f"unknown threshold override(s): {', '.join(sorted(unknown))}; expected one of "
                         f"{', '.join(sorted(set(values) | set(extra)))}")
    for key in ("max_ergodic_metric", "min_safe_margin_mm", "max_tv_distance", "feature_mm", "on_plan_mm",
                "min_dimple_spacing_mm", *AS_BUILT_GATES):
        if key in given and not float(given[key]) >= 0:
            raise InputError(f"--{key.replace('_', '-')}: must be >= 0, got {given[key]!r}")
    if "max_tv_distance" in given and float(given["max_tv_distance"]) > 1:
        raise InputError(f"--max-tv-distance: a total-variation distance is at most 1, got {given['max_tv_distance']!r}")
    if "min_placed_fraction" in given and float(given["min_placed_fraction"]) > 1:
        raise InputError(f"--min-placed-fraction: a fraction is at most 1, got {given['min_placed_fraction']!r}")
    if "feature_mm" in given and float(given["feature_mm"]) == 0:
        raise InputError("--feature-mm: must be > 0")
    merged = {**values, **extra, **given}
    if given.keys() & values.keys():
        source += " + command line"
    spacing = given.get("min_dimple_spacing_mm", _min_dimple_spacing_mm(manifest, job))
    return Thresholds(float(merged["max_ergodic_metric"]), float(merged["min_safe_margin_mm"]),
                      bool(merged["allow_contacts"]), float(merged["max_tv_distance"]),
                      None if merged["feature_mm"] is None else float(merged["feature_mm"]),
                      float(merged["on_plan_mm"]), source, float(merged["min_placed_fraction"]),
                      float(merged["max_as_built_ratio"]), float(merged["max_tracking_p95_mm"]),
                      None if spacing is None else float(spacing))


def _acceptance_default(key: str) -> float:
    """The job schema's default of an acceptance field (for manifests written before it existed)."""
    from ..job import job_schema

    return float(job_schema()["properties"]["acceptance"]["properties"][key]["default"])


def _min_dimple_spacing_mm(manifest: dict, job=None) -> float | None:
    """acceptance.min_dimple_spacing_mm as the job (or the manifest) gives it; None when it is not given
    (the path planners stack dimples by design: the spacing is then reported against the diameter)."""
    if job is not None:
        return job.acceptance.min_dimple_spacing_mm
    return (manifest.get("acceptance") or {}).get("min_dimple_spacing_mm")


def run_checks(plan_folder: Path, job=None, overrides: dict | None = None, as_built: Path | None = None
               ) -> VerifyReport:
    """Every check on a plan folder (and on as-built logs, if given). InputError if it is not a plan."""
    folder = Path(plan_folder)
    opened = open_plan(folder, job)
    manifest = opened.manifest
    checks = list(opened.checks)
    if not opened.usable:
        checks.append(skip("safety", "not run: the plan folder cannot be read (see the integrity checks)"))
        plan_id = manifest.get("plan_id") if isinstance(manifest, dict) else None
        thresholds = resolve_thresholds(manifest, job, overrides) if isinstance(manifest, dict) else None
        return VerifyReport(str(folder), plan_id, tuple(checks), thresholds, None, str(as_built) if as_built else None)

    thresholds = resolve_thresholds(manifest, job, overrides)
    model = manifest["robot_model"]
    W, H = float(manifest["domain"]["width_mm"]), float(manifest["domain"]["height_mm"])
    region = shapely.geometry.shape(manifest["safe_region"])
    sd = RegionDistance(region)
    offset = tuple(model["tool_offset_mm"])
    radius = float(model["diameter_mm"]) / 2.0
    motions = [Motion.from_records(r.robot_id, r.records, opened.step_ms, offset) for r in opened.robots]
    dimples = {r.robot_id: r.dimples for r in opened.robots}
    basis = FourierBasis(int(manifest["fourier"]["K"]), W, H)

    checks.append(dimple_safety(dimples, sd, thresholds.min_safe_margin_mm))
    path_check = path_safety(motions, sd, thresholds.min_safe_margin_mm, "safety.tool-path",
                             "to the safe region's boundary")
    checks.append(path_check)
    checks.append(path_safety(motions, box_distance(W, H, radius), 0.0, "safety.bodies-on-workpiece",
                              "of room between a body and the workpiece edge", point="centre"))
    checks.extend(wheel_checks(opened.robots, model))
    checks.append(separation(motions, 2 * radius, thresholds.allow_contacts,
                             clearance_mm=float(model.get("clearance_mm", 0.0))))
    checks.append(dimples_on_path(opened.robots, motions))
    dimple_d = float((manifest.get("dimpling") or {}).get("dimple_diameter_mm", 0.17))
    cov = coverage_checks(dimples, motions, opened.target, basis, region, dimple_d, thresholds)
    checks.extend(cov.checks)
    worst = _worst_safety(checks, ("safety.tool-path", "safety.dimples"))
    pictures = _pictures(W, H, region, opened.target, cov, motions, dimples, worst, "plan",
                         diameter_mm=2 * radius)

    if as_built is not None:
        from .asbuilt import as_built_checks

        ab_checks, ab_pictures = as_built_checks(Path(as_built), opened, motions, thresholds, basis, region, sd)
        checks.extend(ab_checks)
        if ab_pictures is not None:
            pictures = ab_pictures
    return VerifyReport(str(folder), manifest["plan_id"], tuple(checks), thresholds, pictures,
                        str(as_built) if as_built else None)


def _pct(x: float) -> str:
    return f"{x:.2%}" if abs(x) >= 0.01 or x == 0 else f"{x * 100:.3g}%"


def _worst_safety(checks, names) -> Where | None:
    """The worst safety point among the named checks (the lowest signed distance)."""
    best = None
    for c in checks:
        if c.name in names and c.where is not None and c.figure is not None:
            if best is None or c.figure < best[0]:
                best = (c.figure, c.where, c.name)
    if best is None:
        return None
    w = best[1]
    return Where(w.robots, w.t_s, w.x_mm, w.y_mm, w.value, note=f"{best[2]}: {w.value:.3f} mm")


def _pictures(W, H, region, target, cov: CoverageResult, motions, dimples, worst, source, logged=None,
              diameter_mm: float = 0.0) -> Pictures:
    robots = []
    for m in motions:
        speed = float(np.max(m.tool_speed())) if len(m) else 0.0
        _, xy, on = m.sample(max(1.0 / max(speed, 1e-9), 0.02)) if len(m) else (None, np.zeros((0, 2)), np.zeros(0, bool))
        d = dimples.get(m.robot_id, np.zeros((0, 3)))
        d = np.column_stack([d[:, 0] / 1000.0, d[:, 1:3]]) if len(d) else np.zeros((0, 3))
        start = m.pose[0, :2] if len(m) else np.zeros(2)
        robots.append(RobotPicture(m.robot_id, xy, on, d, start, None if logged is None else logged.get(m.robot_id)))
    return Pictures(W, H, region, target, cov.target_smoothed, cov.dimples_smoothed, cov.sigma_mm, tuple(robots),
                    cov.metric_t_s, cov.metric_collective, cov.metric_per_robot, cov.heterogeneity,
                    tuple((t.name, t.achieved, t.expected) for t in cov.terciles), worst, source, diameter_mm)
