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
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .model import Check, Where, failed, gate, info
from .motion import Motion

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
                                              # dimple's fate (ergofw.dimpler FATE_* / MISS_*), log version >= 3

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
    from ergofw import log as fwlog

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
    from .checks import (_pictures, _worst_safety, box_distance, coverage_checks, dimple_safety, path_safety,
                         separation)

    logs = read_logs(folder)
    manifest = opened.manifest
    model = manifest["robot_model"]
    W, H = float(manifest["domain"]["width_mm"]), float(manifest["domain"]["height_mm"])
    radius = float(model["diameter_mm"]) / 2.0
    offset = tuple(model["tool_offset_mm"])
    entries = {e["id"]: e for e in manifest["robots"]}
    checks: list[Check] = []

    problems, notes = [], []
    for rid in entries:
        if rid not in logs:
            problems.append(Where((rid,), note="no log"))
    for rid, log in logs.items():
        if rid not in entries:
            problems.append(Where((rid,), file=log.source, note="a log for a robot the plan does not have"))
            continue
        if log.plan_sha256 and log.plan_sha256 != entries[rid]["files"]["binary"]["sha256"]:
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
    checks.append(tracking_check(motions, plan_by_id, logs))
    checks.append(off_plan_check(logs, used, plan_by_id, thresholds.on_plan_mm))
    dimple_d = float((manifest.get("dimpling") or {}).get("dimple_diameter_mm", 0.17))
    # the logged path is tool-on throughout for the time-history figures (the log has no tool flag)
    cov = coverage_checks(dimples, motions, opened.target, basis, region, dimple_d, thresholds, PREFIX)
    checks.extend(cov.checks)
    worst = _worst_safety(checks, (PREFIX + "safety.tool-path", PREFIX + "safety.dimples"))
    logged_xy = {m.robot_id: m.sample(0.05)[1] for m in motions}
    plan_used = [plan_by_id[rid] for rid in used if rid in plan_by_id]
    pictures = _pictures(W, H, region, opened.target, cov, plan_used, dimples, worst, "as-built", logged_xy,
                         diameter_mm=2 * radius)
    return checks, pictures


def tracking_check(motions: list[Motion], plan_by_id: dict[int, Motion], logs: dict | None = None) -> Check:
    """Distance between the logged centre and the planned centre at the logged plan time.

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
    return info(PREFIX + "tracking", p95, "mm",
                f"plan vs actual centre at the plan clock: median {med:.2f} mm, 95th percentile {p95:.2f} mm, "
                f"max {mx:.2f} mm ({worst.describe()}){extra}", worst, items=tuple(items))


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
