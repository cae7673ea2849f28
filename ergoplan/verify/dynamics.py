"""What the plan asks of the wheels and of the tool, record by record.

    dynamics.wheel-speed      |v -+ w b/2| <= headroom fraction x max wheel speed at every record
    dynamics.wheel-accel      change of each wheel's speed between records / their time step
                              <= headroom fraction x max accel
    plan.dimples-on-path      every planned dimple lies on the tool path at its time, with the tool on

Float tolerance: the records are float32, so limits are compared with 1e-3 relative slack.
"""

from __future__ import annotations

import numpy as np

from ..manifest import RobotModelEntry
from .model import MAX_LISTED, Check, Where, gate, skip
from .motion import Motion

LIMIT_RTOL = 1e-3
ON_PATH_TOL_MM = 0.25


def wheel_checks(robots, model: RobotModelEntry) -> tuple[Check, Check]:
    """Wheel speeds at every record and wheel accelerations between consecutive records, and from rest
    to the first record's command, against the limits scaled by the plan's headroom fraction (1 when
    the manifest has none)."""
    b = float(model.wheel_base_mm)
    fraction = model.headroom
    vmax, amax = fraction * float(model.max_wheel_speed_mm_s), fraction * float(model.max_accel_mm_s2)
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
