"""Safety checks: where the tool and the bodies go, against the region, the workpiece and each other.

    safety.dimples            every dimple >= min_safe_margin_mm inside the effective tool region
    safety.tool-path          the same for every point of the tool's path, between records included
                              (the exact arc of the held command, certified to 0.001 mm)
    safety.bodies-on-workpiece  every robot body (disc) stays on the workpiece along its path
    robots.separation         least distance between any two bodies over time >= the clearance
                              (< 0: contact)

Pure functions of motions and dimples: the plan's (gate.py) and the logged ones (asbuilt.py) alike.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import Polygon

from .model import MAX_LISTED, Check, Where, gate, info, skip
from .motion import DEFAULT_TOL_MM, Motion, path_minimum


# ---------------------------------------------------------------- distances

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


def worst_safety(checks, names) -> Where | None:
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
