"""As-built logs: what the robots (or the simulator) actually did, checked like the plan.

A log folder holds, per robot, either
- the firmware's binary log (any file starting with the magic b"ERGL"; layout and decoder in
  firmware/ergofw/log.py, imported here as `ergofw.log`; the robot id comes from its header), or
- two CSV files with a header line each:
    robot-<id>-poses.csv     t_ms,x_mm,y_mm,heading_rad[,plan_ms]   estimated robot centre
    robot-<id>-dimples.csv   t_ms,x_mm,y_mm[,plan_ms]               tool point where each dimple was fired
t_ms is the run time (ms since the run started), plan_ms the plan clock then: the plan time the
robot was following, which lags the run time after a bump or a fault and may jump ahead when the
firmware rejoins its plan further on. Without plan_ms (a CSV without the column, a version-1 binary
log) the run time is taken as the plan time, which is only right for a run that never left its
schedule. Between two logged poses the robot is taken to move straight, its heading turning linearly.

Checks, each prefixed `as-built.`: logs (one per planned robot, for this plan), the safety checks on
the logged dimples and path, robot separation (at the same run time), the coverage and task figures
of the logged dimples, tracking error (logged centre vs planned centre at the logged plan time:
median, 95th percentile, max; over the poses logged while tracking when the log records the mode, the
excursions while recovering from a bump, rejoining or stopped by a fault reported beside it) and
dimples fired while not on plan (at the logged plan time the plan's tool was off, or the dimple is
farther than `on_plan_mm` from where the plan's tool was, or the firmware flagged it as fired while
rejoining).

Gates on what was built (job acceptance.*, command-line overrides):
- as-built.tracking: the tracking error's 95th percentile <= max_tracking_p95_mm;
- as-built.placed-fraction: planned dimples placed / planned dimples >= min_placed_fraction. A planned
  dimple is placed when a logged dimple of the same robot lies within `on_plan_mm` of it, matched one
  to one (maximum bipartite matching over the pairs within the tolerance, found with a k-d tree), and
  missed otherwise. A log that records each planned dimple's fate (`RobotLog.fates`, firmware log
  version >= 3) is taken at its word instead: a planned dimple is placed when the firmware logged it
  placed or made up at a point within `on_plan_mm` of it, and missed otherwise (a planned dimple
  without a fate entry, e.g. a run cut short, is missed);
- as-built.metric-ratio: the logged dimples' ergodic metric / the planned dimples' <= max_as_built_ratio.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

from ergofw import log as fwlog

from ..ergodic import coefficient_sums, density_coefficients, ergodic_metric
from ..errors import InputError
from .coverage_checks import coverage_checks
from .model import Check, Where, failed, gate, info
from .motion import Motion
from .pictures import build_pictures
from .safety import box_distance, dimple_safety, path_safety, separation, worst_safety

POSES_HEADER = "t_ms,x_mm,y_mm,heading_rad"
DIMPLES_HEADER = "t_ms,x_mm,y_mm"
PLAN_COLUMN = "plan_ms"                 # optional last column of either CSV file
MODE_TRACK = 1                          # ergofw.log.MODE_TRACK (kept here: no import for a constant)
PREFIX = "as-built."


@dataclass(frozen=True)
class RobotLog:
    """One robot's log: poses (P, 4) [t_ms, x_mm, y_mm, heading_rad], dimples (D, 3) [t_ms, x_mm, y_mm]."""

    robot_id: int
    poses: np.ndarray
    dimples: np.ndarray
    source: str
    plan_sha256: str | None = None      # from a binary log header (None if unknown)
    rejoining: np.ndarray | None = None # (D,) bool: dimples the firmware flagged as fired while rejoining
    notes: tuple[str, ...] = ()
    pose_plan_ms: np.ndarray | None = None    # (P,) plan clock of each pose (None: not logged)
    dimple_plan_ms: np.ndarray | None = None  # (D,) plan clock of each dimple (None: not logged)
    pose_mode: np.ndarray | None = None       # (P,) firmware mode of each pose (ergofw.log MODE_*)
    fates: np.ndarray | None = None           # (F, 6) [t_ms, index, fate, error_mm, x_mm, y_mm]: every planned
                                              # dimple's fate as the firmware logged it (ergofw.dimpler FATE_* /
                                              # MISS_*), log version >= 3 (None: not logged, matched here)

    def pose_plan_s(self) -> np.ndarray:
        """Plan time of each pose in s (the run time when the log has no plan clock)."""
        return (self.poses[:, 0] if self.pose_plan_ms is None else self.pose_plan_ms) / 1000.0

    def dimple_plan_s(self) -> np.ndarray:
        return (self.dimples[:, 0] if self.dimple_plan_ms is None else self.dimple_plan_ms) / 1000.0


def _read_csv(path: Path, header: str, columns: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(rows without the plan column, plan_ms column or None)."""
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    found = lines[0].strip().replace(" ", "") if lines else ""
    with_plan = found == f"{header},{PLAN_COLUMN}"
    if found != header and not with_plan:
        raise InputError(f"{path}: expected the header line {header!r} (optionally with a last column "
                         f"{PLAN_COLUMN!r})")
    if with_plan:
        header, columns = f"{header},{PLAN_COLUMN}", columns + 1
    if len(lines) == 1:
        data = np.zeros((0, columns))
        return (data[:, :-1], data[:, -1]) if with_plan else (data, None)
    try:
        data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
    if data.shape[1] != columns or not np.all(np.isfinite(data)):
        raise InputError(f"{path}: expected {columns} finite numbers per row ({header})")
    return (data[:, :-1], data[:, -1]) if with_plan else (data, None)


def read_logs(folder: Path) -> dict[int, RobotLog]:
    """Every robot log in a folder (binary logs and CSV pairs, one level of subfolders included)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such log folder")
    logs: dict[int, RobotLog] = {}
    files = sorted(p for p in list(folder.iterdir()) + [q for d in folder.iterdir() if d.is_dir()
                                                        for q in d.iterdir()] if p.is_file())
    for path in files:
        with path.open("rb") as handle:
            magic = handle.read(4)
        if magic == b"ERGL":
            log = _read_binary(path)
            if log.robot_id in logs:
                raise InputError(f"{path}: a second log for robot {log.robot_id} ({logs[log.robot_id].source})")
            logs[log.robot_id] = log
    for path in files:
        name = path.name
        if name.startswith("robot-") and name.endswith("-poses.csv"):
            rid_text = name[len("robot-"):-len("-poses.csv")]
            if not rid_text.isdigit():
                continue
            rid = int(rid_text)
            if rid in logs:
                raise InputError(f"{path}: robot {rid} already has a log ({logs[rid].source})")
            poses, pose_plan = _read_csv(path, POSES_HEADER, 4)
            dpath = path.with_name(f"robot-{rid}-dimples.csv")
            dimples, dimple_plan = _read_csv(dpath, DIMPLES_HEADER, 3) if dpath.is_file() else (np.zeros((0, 3)), None)
            notes = [] if dpath.is_file() else [f"no {dpath.name}: no dimples logged"]
            if pose_plan is None or (len(dimples) and dimple_plan is None):
                notes.append("no plan_ms column: run time taken as plan time")
            logs[rid] = RobotLog(rid, poses, dimples, str(path), None, None, tuple(notes), pose_plan, dimple_plan)
    if not logs:
        raise InputError(f"{folder}: no robot logs (binary ERGL logs or robot-<id>-poses.csv files)")
    return logs


def _read_binary(path: Path) -> RobotLog:
    try:
        decoded = fwlog.decode_log(path.read_bytes())
    except fwlog.LogFormatError as exc:
        raise InputError(f"{path}: {exc}") from None
    poses = np.array([p[:4] for p in decoded.poses], float).reshape(-1, 4)
    dimples = np.array([d[:3] for d in decoded.dimples], float).reshape(-1, 3)
    rejoin = np.array([bool(d[3] & fwlog.DIMPLE_REJOINING) for d in decoded.dimples], bool)
    modes = np.array([p[4] for p in decoded.poses], int)
    sha = decoded.plan_sha256.hex() if any(decoded.plan_sha256) else None
    notes = []
    pose_plan = dimple_plan = None
    if decoded.version >= 2:
        pose_plan = np.array([p[5] for p in decoded.poses], float)
        dimple_plan = np.array([d[4] for d in decoded.dimples], float)
    else:
        notes.append(f"log version {decoded.version} has no plan clock: run time taken as plan time")
    if decoded.trailing_bytes:
        notes.append(f"{decoded.trailing_bytes} bytes of a partial last entry ignored")
    if decoded.unknown_entries:
        notes.append(f"{decoded.unknown_entries} entries of unknown kind skipped")
    fates = np.array(decoded.fates, float).reshape(-1, 6) if decoded.version >= 3 else None
    return RobotLog(decoded.robot_id, poses, dimples, str(path), sha, rejoin, tuple(notes), pose_plan, dimple_plan,
                    modes, fates)


def as_built_checks(folder: Path, opened, plan_motions: list[Motion], thresholds, basis, region, sd):
    """The as-built checks and the pictures of what was built."""

    logs = read_logs(folder)
    manifest = opened.manifest
    W, H = manifest.width_mm, manifest.height_mm
    radius = float(manifest.robot_model.diameter_mm) / 2.0
    offset = manifest.robot_model.offset_mm
    entries = {e.id: e for e in manifest.robots}
    checks: list[Check] = []

    problems, notes = [], []
    for rid in entries:
        if rid not in logs:
            problems.append(Where((rid,), note="no log"))
    for rid, log in logs.items():
        if rid not in entries:
            problems.append(Where((rid,), file=log.source, note="a log for a robot the plan does not have"))
            continue
        if log.plan_sha256 and log.plan_sha256 != entries[rid].files["binary"].sha256:
            problems.append(Where((rid,), file=log.source, note="the robot ran a different plan file"))
        if len(log.poses) < 2:
            problems.append(Where((rid,), file=log.source, note=f"{len(log.poses)} poses logged"))
        notes.extend(f"robot {rid}: {n}" for n in log.notes)
    detail = (f"{len(logs)} robot logs for this plan" if not problems else
              f"{len(problems)} problems: " + "; ".join(w.describe() for w in problems[:4]))
    if notes:
        detail += " (" + "; ".join(notes[:3]) + ")"
    checks.append(gate(PREFIX + "logs", float(len(problems)), "<=", 0.0, "problems", detail, None, tuple(problems)))

    used = [rid for rid in entries if rid in logs and len(logs[rid].poses) >= 2]
    if not used:
        checks.append(failed(PREFIX + "safety", "no usable robot log: nothing to check"))
        return checks, None
    motions = [Motion.from_log(rid, logs[rid].poses[:, 0] / 1000.0, logs[rid].poses[:, 1:4], offset) for rid in used]
    dimples = {rid: logs[rid].dimples for rid in used}

    for c in (dimple_safety(dimples, sd, thresholds.min_safe_margin_mm, PREFIX + "safety.dimples"),
              path_safety(motions, sd, thresholds.min_safe_margin_mm, PREFIX + "safety.tool-path",
                          "to the safe region's boundary"),
              path_safety(motions, box_distance(W, H, radius), 0.0, PREFIX + "safety.bodies-on-workpiece",
                          "of room between a body and the workpiece edge", point="centre"),
              separation(motions, 2 * radius, thresholds.allow_contacts, PREFIX + "robots.separation")):
        checks.append(c)

    plan_by_id = {m.robot_id: m for m in plan_motions}
    checks.append(tracking_check(motions, plan_by_id, logs, thresholds.max_tracking_p95_mm))
    checks.append(off_plan_check(logs, used, plan_by_id, thresholds.on_plan_mm))
    planned = {r.robot_id: r.dimples for r in opened.robots}
    rate_hz = manifest.rate_hz
    fates = {rid: planned_dimple_fates(d, logs.get(rid), thresholds.on_plan_mm, rate_hz) for rid, d in planned.items()}
    from_fw = sorted(rid for rid in planned if logs.get(rid) is not None and logs[rid].fates is not None)
    checks.append(placed_fraction_check(planned, fates, thresholds.min_placed_fraction, thresholds.on_plan_mm,
                                        from_fw))
    # the logged path is tool-on throughout for the time-history figures (the log has no tool flag)
    cov = coverage_checks(dimples, motions, opened.target, basis, region, manifest.dimple_diameter_mm, thresholds,
                          PREFIX)
    checks.extend(cov.checks)
    as_built_metric = next(c.figure for c in cov.checks if c.name == PREFIX + "coverage.dimple-metric")
    checks.append(metric_ratio_check(planned, as_built_metric, opened.target, basis, thresholds.max_as_built_ratio))
    worst = worst_safety(checks, (PREFIX + "safety.tool-path", PREFIX + "safety.dimples"))
    logged_xy = {m.robot_id: m.sample(0.05)[1] for m in motions}
    plan_used = [plan_by_id[rid] for rid in used if rid in plan_by_id]
    pictures = build_pictures(W, H, region, opened.target, cov, plan_used, dimples, worst, "as-built", logged_xy,
                              diameter_mm=2 * radius)
    all_planned = np.concatenate([d[:, 1:3] for d in planned.values()] + [np.zeros((0, 2))])
    missed = np.concatenate([planned[rid][fates[rid] < 0, 1:3] for rid in planned] + [np.zeros((0, 2))])
    pictures = replace(pictures, planned_dimples=all_planned, missed_dimples=missed)
    return checks, pictures


def match_dimples(planned_xy: np.ndarray, logged_xy: np.ndarray, tol_mm: float) -> np.ndarray:
    """For each planned dimple (P, 2) the index of the logged dimple (L, 2) matched to it, -1 if none:
    a maximum one-to-one matching (Hopcroft-Karp) among the pairs closer than tol_mm, so each logged
    dimple accounts for at most one planned one and as few planned dimples as possible are missed."""
    planned_xy = np.asarray(planned_xy, float).reshape(-1, 2)
    logged_xy = np.asarray(logged_xy, float).reshape(-1, 2)
    if len(planned_xy) == 0 or len(logged_xy) == 0:
        return np.full(len(planned_xy), -1, dtype=np.int64)
    pairs = cKDTree(planned_xy).sparse_distance_matrix(cKDTree(logged_xy), tol_mm, output_type="ndarray")
    graph = csr_matrix((np.ones(len(pairs)), (pairs["i"], pairs["j"])), shape=(len(planned_xy), len(logged_xy)))
    return maximum_bipartite_matching(graph, perm_type="column").astype(np.int64)


def planned_dimple_fates(planned: np.ndarray, log: RobotLog | None, tol_mm: float, rate_hz: float) -> np.ndarray:
    """Each planned dimple (D, 3) [t_ms, x, y]: the index of the logged dimple that placed it, -1 missed.
    The firmware's own fates when the log records them (`RobotLog.fates`: placed or made up, at a point
    within tol_mm of the planned one), else a one-to-one matching within tol_mm (`match_dimples`)."""
    if log is None or len(log.poses) < 2:
        return np.full(len(planned), -1, dtype=np.int64)
    if log.fates is not None:
        return fates_to_planned(planned, log.fates, log.dimples, tol_mm, rate_hz)
    return match_dimples(planned[:, 1:3], log.dimples[:, 1:3], tol_mm)


FATE_PLACED, FATE_MADE_UP = 1, 2        # ergofw.dimpler (kept here: no import for a constant)


def fates_to_planned(planned: np.ndarray, fates: np.ndarray, dimples: np.ndarray, tol_mm: float,
                     rate_hz: float) -> np.ndarray:
    """Per planned dimple the logged dimple (nearest to the point the fate records) that placed it, -1
    missed, from the firmware's fates (F, 6) [t_ms, instant, fate, error_mm, x_mm, y_mm]. A fate names
    its dimple by the firing instant n (at n / rate_hz): plans whose tool is off at some instants
    (stipple, raster turns) have fewer dimples than instants."""
    out = np.full(len(planned), -1, dtype=np.int64)
    fates = np.asarray(fates, float).reshape(-1, 6)
    if len(planned) == 0 or len(fates) == 0:
        return out
    instants = np.rint(np.asarray(planned[:, 0], float) * (rate_hz / 1000.0)).astype(np.int64)
    row = np.searchsorted(instants, fates[:, 1].astype(np.int64))
    row_ok = row < len(planned)
    row_ok[row_ok] &= instants[row[row_ok]] == fates[row_ok, 1].astype(np.int64)
    index = np.where(row_ok, row, -1)
    ok = np.isin(fates[:, 2], (FATE_PLACED, FATE_MADE_UP)) & (index >= 0)
    ok[ok] &= np.hypot(*(fates[ok, 4:6] - planned[index[ok], 1:3]).T) <= tol_mm
    if not ok.any():
        return out
    logged = np.asarray(dimples, float).reshape(-1, 3)
    if len(logged):
        _, nearest = cKDTree(logged[:, 1:3]).query(fates[ok, 4:6])
        out[index[ok]] = nearest
    else:   # fates without the dimple entries (a log cut short): placed, no logged dimple to name
        out[index[ok]] = 0
    return out


def placed_fraction_check(planned: dict, fates: dict, min_fraction: float, tol_mm: float,
                          from_firmware=()) -> Check:
    """Planned dimples placed (a logged dimple matched within tol_mm, or the firmware's fate for
    the robots in from_firmware) over planned dimples."""
    total = sum(len(d) for d in planned.values())
    if total == 0:
        return info(PREFIX + "placed-fraction", None, "fraction", "the plan has no dimples")
    placed = sum(int((f >= 0).sum()) for f in fates.values())
    items = []
    for rid, d in planned.items():
        for j in np.flatnonzero(fates[rid] < 0)[:10]:
            items.append(Where((rid,), float(d[j, 0] / 1000.0), float(d[j, 1]), float(d[j, 2]),
                               note="missed: not placed within tolerance"))
    per_robot = ", ".join(f"robot {rid} {int((f >= 0).sum())}/{len(f)}" for rid, f in fates.items())
    fw = [rid for rid in planned if rid in set(from_firmware)]
    how = ("the firmware's logged fates" if fw and len(fw) == len(planned) else
           "matched one to one" if not fw else
           "the firmware's logged fates for robots " + ", ".join(map(str, fw)) + ", matched one to one otherwise")
    return gate(PREFIX + "placed-fraction", placed / total, ">=", min_fraction, "fraction",
                f"{placed} of {total} planned dimples placed within {tol_mm:g} mm ({how}), "
                f"{total - placed} missed; {per_robot}", None, tuple(items))


def metric_ratio_check(planned: dict, as_built_metric, target: np.ndarray, basis, max_ratio: float) -> Check:
    """Ergodic metric of the logged dimples over that of the planned dimples (same basis and target)."""
    xy = np.concatenate([d[:, 1:3] for d in planned.values()] + [np.zeros((0, 2))])
    if len(xy) == 0 or as_built_metric is None:
        return gate(PREFIX + "metric-ratio", None, "<=", max_ratio, "x", "no planned or no logged dimples")
    plan_metric = ergodic_metric(coefficient_sums(xy, basis) / len(xy), density_coefficients(target, basis), basis)
    ratio = as_built_metric / plan_metric if plan_metric > 0 else float("inf")
    return gate(PREFIX + "metric-ratio", ratio, "<=", max_ratio, "x",
                f"as-built dimple metric {as_built_metric:.3g} vs planned {plan_metric:.3g}")


def tracking_check(motions: list[Motion], plan_by_id: dict[int, Motion], logs: dict | None = None,
                   max_p95_mm: float | None = None) -> Check:
    """Distance between the logged centre and the planned centre at the logged plan time; its 95th
    percentile gated against max_p95_mm (reported only when None).

    With the firmware's modes logged, the figure is over the poses logged while tracking; the
    excursions (recovering from a bump, rejoining, stopped by a fault) are counted beside it."""
    errors, items, away, away_max = [], [], 0, 0.0
    for m in motions:
        plan = plan_by_id.get(m.robot_id)
        if plan is None or len(plan) == 0:
            continue
        log = (logs or {}).get(m.robot_id)
        plan_t = log.pose_plan_s() if log is not None else m.t_s
        planned = plan.centre_at(*plan.index_at(plan_t))
        err = np.hypot(*(m.pose[:, :2] - planned).T)
        on = np.ones(len(err), bool)
        if log is not None and log.pose_mode is not None:
            on = log.pose_mode == MODE_TRACK
            away += int((~on).sum())
            if (~on).any():
                away_max = max(away_max, float(err[~on].max()))
        if not on.any():
            continue
        k = int(np.flatnonzero(on)[np.argmax(err[on])])
        errors.append(err[on])
        items.append(Where((m.robot_id,), float(m.t_s[k]), float(m.pose[k, 0]), float(m.pose[k, 1]), float(err[k]),
                           note=f"median {np.median(err[on]):.2f} mm, p95 {np.percentile(err[on], 95):.2f} mm"))
    if not errors:
        return info(PREFIX + "tracking", None, "mm", "no logged poses to compare")
    err = np.concatenate(errors)
    med, p95, mx = float(np.median(err)), float(np.percentile(err, 95)), float(err.max())
    worst = max(items, key=lambda w: w.value)
    extra = (f"; {away} poses logged away from the plan (recovering, rejoining or stopped), up to {away_max:.1f} mm"
             if away else "")
    detail = (f"plan vs actual centre at the plan clock: median {med:.2f} mm, 95th percentile {p95:.2f} mm, "
              f"max {mx:.2f} mm ({worst.describe()}){extra}")
    if max_p95_mm is None:
        return info(PREFIX + "tracking", p95, "mm", detail, worst, items=tuple(items))
    return gate(PREFIX + "tracking", p95, "<=", max_p95_mm, "mm", detail, worst, tuple(items))


def off_plan_check(logs: dict, used: list[int], plan_by_id: dict[int, Motion], on_plan_mm: float) -> Check:
    """Logged dimples fired where or when the plan did not have the tool on."""
    total, off, items = 0, 0, []
    for rid in used:
        d, plan = logs[rid].dimples, plan_by_id.get(rid)
        if len(d) == 0 or plan is None or len(plan) == 0:
            continue
        total += len(d)
        t = logs[rid].dimple_plan_s()
        idx, tau = plan.index_at(t)
        dist = np.hypot(*(plan.tool_at(idx, tau) - d[:, 1:3]).T)
        tool_off = ~plan.tool_on[idx] | (t > plan.end_s) | (t < plan.t_s[0])
        rejoin = logs[rid].rejoining if logs[rid].rejoining is not None else np.zeros(len(d), bool)
        bad = tool_off | (dist > on_plan_mm) | rejoin
        off += int(bad.sum())
        for j in np.flatnonzero(bad)[:10]:
            why = "plan's tool off" if tool_off[j] else ("fired while rejoining" if rejoin[j] else
                                                         f"{dist[j]:.2f} mm from the plan")
            items.append(Where((rid,), float(d[j, 0] / 1000.0), float(d[j, 1]), float(d[j, 2]), float(dist[j]),
                               note=f"{why} (plan time {t[j]:.2f} s)"))
    if total == 0:
        return info(PREFIX + "off-plan-dimples", None, "dimples", "no logged dimples")
    return info(PREFIX + "off-plan-dimples", float(off), "dimples",
                f"{off} of {total} logged dimples not on plan (tool off in the plan, farther than {on_plan_mm:g} mm "
                "from the planned tool point, or fired while rejoining)", items=tuple(items))
