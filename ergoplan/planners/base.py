"""What every planner takes and returns: the problem, the trajectories and the result.

A planner is a function `plan(problem, progress=None) -> PlanResult`. It never reads a job file:
the caller (the compile command, or a test through `problem_from_polygons`) resolves the job into a
`PlanningProblem` first. The robot model and its exact arcs are planners/kinematics.py; the safety
check, the start check and the records with their dimples along the executed path live here, so
every planner emits the same records.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import shapely

from ..ergodic import (FourierBasis, density_coefficients, ergodic_metric,
                       heterogeneity, reconstruct)
from ..errors import InputError
from ..region import SignedDistanceField, effective_tool_region, signed_distance_field
from .arc_inside import ends_have_room
from .kinematics import (RobotModel, body_speeds, max_sagitta_mm, step_pose, step_pose_scalar, tool_point,
                         tool_step_length_mm)
from .stats import SolverStats

COMMUNICATION_MODES = ("full", "none")

Progress = Callable[[float, float, float], None]


class PlanningError(InputError, ValueError):
    """The problem cannot be planned as given (e.g. a robot starts with its tool in a hole): exit 2."""


@dataclass(frozen=True)
class PlanningProblem:
    """Everything a planner needs, resolved from the job.

    Fields beyond the contract in docs/interfaces.md (all with defaults):
    - `min_separation_mm`: centre-to-centre distance robots try to keep (soft, penalized);
      None means one body diameter plus 2 mm.
    - `sdf_cell_mm`: cell of the spline table the ergodic planner builds from `sdf` (coarser is
      faster to build and compile; the planner measures the table's error and adds it to its margin);
      None means `sdf.cell_mm`.
    - `region`: the exact effective tool region (shapely geometry), optional. When given, the planner
      calibrates its distance-field margin against it and checks emitted waypoints with exact distances.
    - `target_density`: the target on its cell-centred (ny, nx) workpiece grid (row 0 at y = 0), for
      planners that place dimples at the image's own resolution (stipple); None: only phi_k is known.
    - `min_dimple_spacing_mm`: least distance between planned dimples (the job's acceptance).
    """

    width_mm: float
    height_mm: float
    basis: FourierBasis
    phi_k: np.ndarray
    sdf: SignedDistanceField
    robot: RobotModel
    start_poses: np.ndarray
    duration_s: float
    timestep_s: float = 0.2
    horizon_s: float = 2.0
    execute_s: float = 1.0
    rate_hz: float = 3.9
    communication: str = "full"
    seed: int = 0
    min_separation_mm: float | None = None
    sdf_cell_mm: float | None = None
    region: object | None = field(default=None, repr=False, compare=False)
    target_density: np.ndarray | None = field(default=None, repr=False, compare=False)
    min_dimple_spacing_mm: float = 0.17
    prior_coefficients: np.ndarray | None = field(default=None, repr=False, compare=False)
    prior_time_s: float = 0.0
    prior_points: np.ndarray | None = field(default=None, repr=False, compare=False)

    # prior_coefficients (K, K): the coefficients of what was already placed (a continuation plan's
    # history: the placed dimples' average of F_k / h_k), weighing as prior_time_s of tool-on time
    # (placed dimples / rate_hz) in the planner's running average. None: a plan from scratch.
    # prior_points (P, 2): those dimples themselves, for what judges dimples at another K (the gate).

    def __post_init__(self) -> None:
        poses = np.array(self.start_poses, dtype=float)
        problems = []
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) < 1:
            problems.append(f"start_poses must be (N, 3) [x_mm, y_mm, heading_rad], got shape {poses.shape}")
        for name in ("width_mm", "height_mm", "duration_s", "timestep_s", "horizon_s", "execute_s",
                     "rate_hz"):
            if not getattr(self, name) > 0:
                problems.append(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.communication not in COMMUNICATION_MODES:
            problems.append(f"communication must be one of {COMMUNICATION_MODES}, got {self.communication!r}")
        if self.timestep_s > 0:
            for name in ("horizon_s", "execute_s"):
                steps = getattr(self, name) / self.timestep_s
                if abs(steps - round(steps)) > 1e-6 or round(steps) < 1:
                    problems.append(f"{name} must be a whole number of timesteps ({self.timestep_s} s), "
                                    f"got {getattr(self, name)!r}")
            if self.execute_s > self.horizon_s + 1e-9:
                problems.append(f"execute_s ({self.execute_s}) must not exceed horizon_s ({self.horizon_s})")
        if np.shape(self.phi_k) != (self.basis.K, self.basis.K):
            problems.append(f"phi_k must be ({self.basis.K}, {self.basis.K}), got {np.shape(self.phi_k)}")
        if (self.basis.width_mm, self.basis.height_mm) != (self.width_mm, self.height_mm):
            problems.append("basis domain differs from the workpiece")
        if problems:
            raise ValueError("PlanningProblem: " + "; ".join(problems))
        poses.setflags(write=False)
        object.__setattr__(self, "start_poses", poses)

    @property
    def n_robots(self) -> int:
        return len(self.start_poses)

    @property
    def steps(self) -> int:
        """Waypoint steps in the whole run."""
        return int(round(self.duration_s / self.timestep_s))

    @property
    def horizon_steps(self) -> int:
        return int(round(self.horizon_s / self.timestep_s))

    @property
    def execute_steps(self) -> int:
        return int(round(self.execute_s / self.timestep_s))

    @property
    def separation_mm(self) -> float:
        return self.robot.diameter_mm + 2.0 if self.min_separation_mm is None else self.min_separation_mm


@dataclass(frozen=True)
class RobotTrajectory:
    """One robot's timed records; the command on record i is held until record i + 1."""

    t_s: np.ndarray          # (M,)
    pose: np.ndarray         # (M, 3) centre x_mm, y_mm, heading_rad
    tool_xy: np.ndarray      # (M, 2)
    speed_mm_s: np.ndarray   # (M,)
    turn_rad_s: np.ndarray   # (M,)
    tool_on: np.ndarray      # (M,) bool
    dimples: np.ndarray      # (D, 3) t_s, x_mm, y_mm


UNREACHED_ROW, UNREACHED_DIMPLE = "row", "dimple"


@dataclass(frozen=True)
class Unreached:
    """A piece of the job the planner could not reach or place, and why: a stretch of row `row` that no
    robot covers (kind "row": tool positions start_mm -> end_mm, length_mm of it; the raster), or a
    placed dimple it could not plan (kind "dimple": at start_mm == end_mm, length 0; the stipple)."""

    kind: str
    start_mm: tuple[float, float]
    end_mm: tuple[float, float]
    length_mm: float
    reason: str
    row: int | None = None

    @classmethod
    def dimple(cls, xy_mm, reason: str) -> "Unreached":
        point = (float(xy_mm[0]), float(xy_mm[1]))
        return cls(UNREACHED_DIMPLE, point, point, 0.0, reason)


@dataclass(frozen=True)
class PlanResult:
    """The planner's output. Coefficient arrays are per robot, (N, K, K): time-history coefficients
    (tool-on time average of F_k at the tool point, over `trajectory_steps` steps) and dimple
    coefficients (plain average over the robot's `dimple_counts` dimples). `trajectories` is empty
    when the records went straight to files (planners.output). `unreached`: what the planner could not
    reach or place (empty when it planned all of the job; any planner may report it)."""

    trajectories: tuple
    stats: SolverStats
    method: str
    trajectory_coefficients: np.ndarray = field(repr=False)
    dimple_coefficients: np.ndarray = field(repr=False)
    trajectory_steps: np.ndarray = field(repr=False)
    dimple_counts: np.ndarray = field(repr=False)
    unreached: tuple[Unreached, ...] = ()

    @property
    def unreached_rows(self) -> int:
        return len({u.row for u in self.unreached if u.kind == UNREACHED_ROW})

    @property
    def unreached_mm(self) -> float:
        return sum(u.length_mm for u in self.unreached)

    @property
    def unreached_dimples(self) -> int:
        return sum(u.kind == UNREACHED_DIMPLE for u in self.unreached)


# ------------------------------------------------------------------------------------ motion helpers

def wheel_speeds(trajectory: RobotTrajectory, robot: RobotModel) -> np.ndarray:
    """(M, 2) left and right wheel speeds of the records' commands."""
    half = 0.5 * trajectory.turn_rad_s * robot.wheel_base_mm
    return np.stack([trajectory.speed_mm_s - half, trajectory.speed_mm_s + half], axis=-1)


def exact_signed_distance(region, points: np.ndarray, boundary=None) -> np.ndarray:
    """Signed distance (mm, positive inside) of points (n, 2) to a shapely region's boundary (pass
    `boundary`, region.boundary, when calling often: shapely builds it anew on every access)."""
    points = np.asarray(points, float).reshape(-1, 2)
    if region is None or region.is_empty:
        return np.full(len(points), -np.inf)
    d = shapely.distance(shapely.points(points), region.boundary if boundary is None else boundary)
    inside = shapely.contains_xy(region, points[:, 0], points[:, 1])
    return np.where(inside, d, -d)


def brake_step(wheels: np.ndarray, a_dt: float) -> np.ndarray:
    """Wheel speeds (any shape) one step of braking later: each eased towards zero by a_dt."""
    return np.sign(wheels) * np.maximum(np.abs(wheels) - a_dt, 0.0)


def brake(u_last: np.ndarray, steps: int, a_dt: float) -> np.ndarray:
    """Wheel speeds easing to zero at the acceleration limit: (steps, 2)."""
    cmd = np.empty((steps, 2))
    last = np.asarray(u_last, float)
    for t in range(steps):
        last = cmd[t] = brake_step(last, a_dt)
    return cmd


class SafetyChecker:
    """Clips commands to the limits, simulates them exactly, and decides whether a segment is safe:
    body centre within the workpiece shrunk by the radius and the largest arc bulge; with the tool on,
    the tool point's true distance to the region boundary at least half the step's arc length at both
    ends of every step (planners/arc_inside.py's first stage: the whole arc is inside; the NLP plans
    with the same bound). The true distance is exact when the problem carries its region, else the
    raster field less 0.75 cell."""

    def __init__(self, problem: PlanningProblem, sagitta_mm: float | None = None):
        self.problem = problem
        self.robot = problem.robot
        self.dt = problem.timestep_s
        self.a_dt = problem.robot.max_accel_mm_s2 * problem.timestep_s
        self.vmax = problem.robot.max_wheel_speed_mm_s
        sag = max_sagitta_mm(problem.robot, self.dt) if sagitta_mm is None else sagitta_mm
        self.lo = problem.robot.radius_mm + sag
        self.hi = np.array([problem.width_mm, problem.height_mm]) - self.lo
        self.region = problem.region
        self.boundary = None
        if self.region is not None and not self.region.is_empty:
            self.boundary = self.region.boundary
            shapely.prepare(self.region)
        self.raster_err = 0.75 * problem.sdf.cell_mm

    def distance(self, points: np.ndarray) -> np.ndarray:
        if self.region is not None:
            return exact_signed_distance(self.region, points, self.boundary)
        return self.problem.sdf.sample(points) - self.raster_err

    def clip(self, u_prev: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Wheel speeds clipped to the acceleration limit from u_prev on, then to +-vmax (scalar
        Python: faster than numpy for a horizon's few steps)."""
        a, vmax = self.a_dt, self.vmax
        out = []
        l0, l1 = float(u_prev[0]), float(u_prev[1])
        for u0, u1 in np.asarray(controls, float).tolist():
            l0 = min(max(min(max(u0, l0 - a), l0 + a), -vmax), vmax)
            l1 = min(max(min(max(u1, l1 - a), l1 + a), -vmax), vmax)
            out.append((l0, l1))
        return np.array(out).reshape(-1, 2)

    def simulate(self, x0: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Exact arcs from x0 under each held command: states (n, 3) after each step (scalar form of
        `step_pose`)."""
        dt, b = self.dt, self.robot.wheel_base_mm
        x, y, th = (float(v) for v in x0)
        out = []
        for ul, ur in np.asarray(controls, float).tolist():
            x, y, th = step_pose_scalar(x, y, th, ul, ur, dt, b)
            out.append((x, y, th))
        return np.array(out).reshape(-1, 3)

    def safe(self, x0: np.ndarray, controls: np.ndarray, states: np.ndarray, tool_on) -> bool:
        """Whether the steps keep the body on the workpiece and, where the tool is on (a flag for all
        steps, or one per step), the tool's path inside the region."""
        eps = 1e-6
        if np.any(states[:, :2] < self.lo - 1e-3) or np.any(states[:, :2] > self.hi + 1e-3):
            return False
        on = np.broadcast_to(np.asarray(tool_on, bool), (len(controls),))
        if not on.any():
            return True
        tools = tool_point(np.vstack([x0, states]), self.robot.tool_offset_mm)
        d = self.distance(tools)
        half = 0.5 * tool_step_length_mm(controls, self.dt, self.robot)
        return bool(np.all(ends_have_room(d[:-1][on], d[1:][on], half[on] - eps)))



# ------------------------------------------------------------------------------------- start checks

def check_start(problem: PlanningProblem, required_mm: float = 0.0) -> np.ndarray:
    """Reject starts no planner can use; return the start tool points (N, 2).

    A robot's body must be on the workpiece and its tool point inside the effective tool region
    (a tool point in a hole, or outside the safe region, is a PlanningError naming the robot)."""
    poses = problem.start_poses
    r = problem.robot.radius_mm
    tools = tool_point(poses, problem.robot.tool_offset_mm)
    dist = problem.sdf.sample(tools)
    problems = []
    for i, (pose, tool, d) in enumerate(zip(poses, tools, dist)):
        if not (r <= pose[0] <= problem.width_mm - r and r <= pose[1] <= problem.height_mm - r):
            problems.append(f"robot {i + 1}: body centre ({pose[0]:.1f}, {pose[1]:.1f}) mm is not on the "
                            f"workpiece (must be within [{r:g}, {problem.width_mm - r:g}] x "
                            f"[{r:g}, {problem.height_mm - r:g}] mm for a {problem.robot.diameter_mm:g} mm body)")
        elif d < required_mm:
            where = "inside a hole or outside the safe region" if d < 0 else "too close to the region's edge"
            problems.append(f"robot {i + 1}: tool point ({tool[0]:.1f}, {tool[1]:.1f}) mm is {where} "
                            f"(signed distance {d:.2f} mm, needs >= {required_mm:.2f} mm)")
    if problems:
        raise PlanningError("infeasible start: " + "; ".join(problems))
    return tools


# ------------------------------------------------------------------------------- records and dimples

def dimple_times(t_start_s: float, t_end_s: float, rate_hz: float) -> np.ndarray:
    """Dimple instants n / rate_hz (phase fixed at t = 0 for the whole run) in [t_start, t_end)."""
    n0 = int(np.ceil(t_start_s * rate_hz - 1e-9))
    n1 = int(np.ceil(t_end_s * rate_hz - 1e-9))
    return np.arange(n0, n1) / rate_hz


def segment_dimples(t_s: np.ndarray, poses: np.ndarray, wheels: np.ndarray, tool_on: np.ndarray,
                    rate_hz: float, robot: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The dimple instants (D,) in [t_s[0], t_s[-1]) and every robot's tool point at them (N, D, 2), on
    the exact arc of the held command, with whether its tool was on then (N, D). t_s (s + 1,) the
    records' times, poses (N, s + 1, 3) at them, wheels (N, s, 2) held after each, tool_on (N, s)."""
    s = wheels.shape[1]
    times = dimple_times(t_s[0], t_s[-1], rate_hz)
    idx = np.clip(np.searchsorted(t_s, times, side="right") - 1, 0, s - 1)
    lag = (times - t_s[idx])[:, None]
    # exact arc over the partial step: the held wheel speeds scaled by the lag (step_pose with dt_s=1)
    xy = tool_point(step_pose(poses[:, idx], wheels[:, idx] * lag, 1.0, robot.wheel_base_mm), robot.tool_offset_mm)
    return times, xy, tool_on[:, idx]


def dimples_on_path(t_s: np.ndarray, pose: np.ndarray, wheels: np.ndarray, tool_on: np.ndarray,
                    rate_hz: float, robot: RobotModel) -> np.ndarray:
    """One robot's dimples (D, 3) [t_s, x, y] along its records (M,): where the record's tool flag is on."""
    if len(t_s) < 2:
        return np.zeros((0, 3))
    times, xy, placed = segment_dimples(np.asarray(t_s), pose[None], wheels[None, :-1], tool_on[None, :-1],
                                        rate_hz, robot)
    return np.column_stack([times[placed[0]], xy[0][placed[0]]])


def with_tool(problem: PlanningProblem, trajectory: RobotTrajectory, tool_on: np.ndarray) -> RobotTrajectory:
    """The same records with other tool flags (M,): its dimples are the firing instants of the steps on."""
    return make_trajectory(problem.timestep_s, trajectory.pose, wheel_speeds(trajectory, problem.robot)[:-1], tool_on,
                           problem.rate_hz, problem.robot)


def dimple_steps(trajectory: RobotTrajectory, dt_s: float) -> np.ndarray:
    """The step (D,) holding each of the trajectory's dimples (step k runs from record k to k + 1)."""
    return np.clip(np.floor(trajectory.dimples[:, 0] / dt_s + 1e-9).astype(int), 0, len(trajectory.t_s) - 2)


def target_grid(problem: PlanningProblem) -> np.ndarray:
    """The target density grid: the problem's own, else its series clipped at zero."""
    if problem.target_density is not None:
        return np.asarray(problem.target_density, float)
    grid = reconstruct(problem.phi_k, problem.basis, (200, 200))
    return np.maximum(grid, 0.0)


def make_trajectory(dt_s: float, poses: np.ndarray, wheels: np.ndarray, tool_on: np.ndarray,
                    rate_hz: float, robot: RobotModel) -> RobotTrajectory:
    """Records from executed poses (M, 3), the wheel commands held after each (M-1, 2) and the tool
    flag per record (M,). The last record holds a zero command."""
    m = len(poses)
    t_s = np.arange(m) * dt_s
    cmd = np.zeros((m, 2))
    cmd[:-1] = wheels
    v, w = body_speeds(cmd, robot.wheel_base_mm)
    tool_on = np.asarray(tool_on, dtype=bool).copy()
    dimples = dimples_on_path(t_s, poses, cmd, tool_on, rate_hz, robot)
    return RobotTrajectory(t_s=t_s, pose=np.asarray(poses, float), tool_xy=tool_point(poses, robot.tool_offset_mm),
                           speed_mm_s=v, turn_rad_s=w, tool_on=tool_on, dimples=dimples)


@dataclass(frozen=True)
class PlanMetrics:
    """Collective figures of a result: the dimple-set and trajectory metrics and heterogeneity."""

    dimple_metric: float
    trajectory_metric: float
    heterogeneity: float
    dimples: int


def plan_metrics(result: PlanResult, problem: PlanningProblem) -> PlanMetrics:
    """The collective figures from the per-robot averages, weighted by their counts."""
    basis, phi = problem.basis, problem.phi_k

    def collective(coefficients, counts):
        total = int(np.sum(counts))
        if total == 0:
            return float("nan")
        return ergodic_metric(np.tensordot(counts, coefficients, axes=1) / total, phi, basis)

    return PlanMetrics(collective(result.dimple_coefficients, result.dimple_counts),
                       collective(result.trajectory_coefficients, result.trajectory_steps),
                       heterogeneity(result.trajectory_coefficients, basis), int(np.sum(result.dimple_counts)))


# ------------------------------------------------------------------------------------ test problems

def default_start_poses(n: int, width_mm: float, height_mm: float, inset_mm: float) -> np.ndarray:
    """n robots spread around the workpiece corners then edges, facing counter-clockwise along it."""
    corners = [(inset_mm, inset_mm, 0.0), (width_mm - inset_mm, inset_mm, np.pi / 2),
               (width_mm - inset_mm, height_mm - inset_mm, np.pi), (inset_mm, height_mm - inset_mm, -np.pi / 2)]
    mids = [(width_mm / 2, inset_mm, 0.0), (width_mm - inset_mm, height_mm / 2, np.pi / 2),
            (width_mm / 2, height_mm - inset_mm, np.pi), (inset_mm, height_mm / 2, -np.pi / 2)]
    poses = (corners + mids) * (n // 8 + 1)
    return np.array(poses[:n], dtype=float)


def problem_from_polygons(width_mm: float, height_mm: float, safe_polygon, holes=(), margin_mm: float = 2.0,
                          density: np.ndarray | None = None, K: int = 8, robot: RobotModel | None = None,
                          start_poses=None, n_robots: int = 1, duration_s: float = 10.0,
                          timestep_s: float = 0.2, horizon_s: float = 2.0, execute_s: float = 1.0,
                          rate_hz: float = 3.9, communication: str = "full", seed: int = 0,
                          sdf_grid_mm: float = 2.0, **extra) -> PlanningProblem:
    """A PlanningProblem from plain polygons, for tests and benchmarks (no job file).

    `density` is a (ny, nx) non-negative grid on the cell-centred workpiece grid (uniform if None);
    `holes` a sequence of polygons; start poses default to `default_start_poses`."""
    robot = robot or RobotModel(29.6, 75.0, 200.0, 75.0, (0.0, 0.0))
    region = effective_tool_region(safe_polygon, list(holes), margin_mm, width_mm, height_mm,
                                   robot.diameter_mm, robot.tool_offset_mm)
    sdf = signed_distance_field(region, width_mm, height_mm, sdf_grid_mm)
    basis = FourierBasis(K, width_mm, height_mm)
    if density is None:
        density = np.ones((50, 50))
    phi_k = density_coefficients(density, basis)
    if start_poses is None:
        start_poses = default_start_poses(n_robots, width_mm, height_mm, robot.radius_mm + 25.0)
    return PlanningProblem(width_mm=width_mm, height_mm=height_mm, basis=basis, phi_k=phi_k, sdf=sdf,
                           robot=robot, start_poses=np.asarray(start_poses, float), duration_s=duration_s,
                           timestep_s=timestep_s, horizon_s=horizon_s, execute_s=execute_s, rate_hz=rate_hz,
                           communication=communication, seed=seed, region=region, **extra)
