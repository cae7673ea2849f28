"""What `verify` returns: named checks with their figure, threshold and verdict, and the report.

A check compares one figure with one threshold (`compare` is "<=" or ">="), or only reports a figure
("info"), or could not run ("skip", e.g. the job hash when no `--job` was given). `passed` is the
verdict: info and skip checks always pass. `where` is the worst place (robot, time, point);
`items` lists every place worth naming (contacts, damaged files, off-plan dimples).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

GATE = ("<=", ">=")
MAX_LISTED = 20                 # places a check lists at the most (then "and N more")


@dataclass(frozen=True)
class Where:
    """A place in the plan: robots involved, plan time, a point on the workpiece, a file."""

    robots: tuple[int, ...] = ()
    t_s: float | None = None
    x_mm: float | None = None
    y_mm: float | None = None
    value: float | None = None
    file: str | None = None
    note: str = ""

    def describe(self) -> str:
        parts = []
        if self.robots:
            parts.append(("robots " if len(self.robots) > 1 else "robot ") + " & ".join(map(str, self.robots)))
        if self.t_s is not None:
            parts.append(f"t = {self.t_s:.3f} s")
        if self.x_mm is not None and self.y_mm is not None:
            parts.append(f"at ({self.x_mm:.2f}, {self.y_mm:.2f}) mm")
        if self.file:
            parts.append(self.file)
        if self.note:
            parts.append(self.note)
        return ", ".join(parts)

    def to_dict(self) -> dict:
        out = {"robots": list(self.robots), "t_s": _num(self.t_s), "x_mm": _num(self.x_mm),
               "y_mm": _num(self.y_mm), "value": _num(self.value), "file": self.file, "note": self.note}
        return {k: v for k, v in out.items() if v not in (None, "", [])}


@dataclass(frozen=True)
class Check:
    """One named check: `figure` against `threshold` in `unit`, its verdict and where it is worst."""

    name: str
    figure: float | None
    threshold: float | None
    unit: str
    passed: bool
    detail: str
    where: Where | None = None
    compare: str = "<="
    items: tuple[Where, ...] = ()

    @property
    def status(self) -> str:
        if not self.passed:
            return "FAIL"
        return {"info": "info", "skip": "skip"}.get(self.compare, "pass")

    def to_dict(self) -> dict:
        return {"name": self.name, "status": self.status, "passed": self.passed, "figure": _num(self.figure),
                "compare": self.compare, "threshold": _num(self.threshold), "unit": self.unit,
                "detail": self.detail, "where": self.where.to_dict() if self.where else None,
                "items": [item.to_dict() for item in self.items]}


def gate(name: str, figure: float, compare: str, threshold: float, unit: str, detail: str,
         where: Where | None = None, items: tuple[Where, ...] = (), tolerance: float = 0.0) -> Check:
    """A check whose verdict is `figure compare threshold` (within `tolerance`, for float rounding)."""
    if figure is None or (isinstance(figure, float) and math.isnan(figure)):
        passed = False
    elif compare == "<=":
        passed = figure <= threshold + tolerance
    else:
        passed = figure >= threshold - tolerance
    return Check(name, _f(figure), _f(threshold), unit, bool(passed), detail, where, compare, tuple(items))


def info(name: str, figure, unit: str, detail: str, where: Where | None = None, reference=None,
         items: tuple[Where, ...] = ()) -> Check:
    return Check(name, _f(figure), _f(reference), unit, True, detail, where, "info", tuple(items))


def skip(name: str, detail: str) -> Check:
    return Check(name, None, None, "", True, detail, None, "skip")


def failed(name: str, detail: str, items: tuple[Where, ...] = (), figure=None, threshold=None, unit="") -> Check:
    return Check(name, _f(figure), _f(threshold), unit, False, detail, None, "<=", tuple(items))


@dataclass(frozen=True)
class Thresholds:
    """The acceptance thresholds in force and where they came from (manifest, job, command line)."""

    max_ergodic_metric: float
    min_safe_margin_mm: float
    allow_contacts: bool
    max_tv_distance: float
    feature_mm: float | None = None        # smoothing sigma for the density figures; None: Fourier resolution
    on_plan_mm: float = 2.0                 # as-built: a dimple farther than this from the plan is off plan
    source: str = "manifest"
    min_placed_fraction: float = 0.98       # as-built gates (job acceptance.*)
    max_as_built_ratio: float = 1.5
    max_tracking_p95_mm: float = 1.0
    min_dimple_spacing_mm: float | None = None   # gate: planned dimples closer than this; None: reported only

    def to_dict(self) -> dict:
        return {"max_ergodic_metric": self.max_ergodic_metric, "min_safe_margin_mm": self.min_safe_margin_mm,
                "allow_contacts": self.allow_contacts, "max_tv_distance": self.max_tv_distance,
                "feature_mm": self.feature_mm, "on_plan_mm": self.on_plan_mm,
                "min_placed_fraction": self.min_placed_fraction, "max_as_built_ratio": self.max_as_built_ratio,
                "max_tracking_p95_mm": self.max_tracking_p95_mm, "source": self.source,
                "min_dimple_spacing_mm": self.min_dimple_spacing_mm}


@dataclass(frozen=True)
class RobotPicture:
    """One robot's data for the pictures: its sampled tool path (tool-on flag per sample) and dimples."""

    robot_id: int
    path_xy: np.ndarray          # (n, 2) tool point sampled along the exact path
    path_on: np.ndarray          # (n,) bool
    dimples: np.ndarray          # (D, 3) t_s, x_mm, y_mm
    start_xy: np.ndarray         # (2,) robot centre at the start
    logged_xy: np.ndarray | None = None   # as-built tool path, when logs were given


@dataclass(frozen=True)
class Pictures:
    """Arrays the report draws (kept out of the JSON document)."""

    width_mm: float
    height_mm: float
    region: object                         # shapely geometry of the effective tool region
    target: np.ndarray                     # (ny, nx) density, row 0 at y = 0
    target_smoothed: np.ndarray            # both smoothed at the feature scale, each summing to 1
    dimples_smoothed: np.ndarray
    sigma_mm: tuple[float, float]
    robots: tuple[RobotPicture, ...]
    metric_t_s: np.ndarray                 # (T,) times of the metric-over-time curves
    metric_collective: np.ndarray          # (T,) dimple-set metric of all dimples placed so far
    metric_per_robot: np.ndarray           # (N, T)
    heterogeneity: np.ndarray              # (N, N) pairwise trajectory heterogeneity
    terciles: tuple                        # ((name, achieved, expected), ...) area coverage fractions
    worst: Where | None = None             # worst safety point
    source: str = "plan"                   # "plan" or "as-built"
    robot_diameter_mm: float = 0.0
    planned_dimples: np.ndarray | None = None   # as built: every planned dimple (P, 2) x_mm, y_mm
    missed_dimples: np.ndarray | None = None    # as built: the planned dimples no logged dimple placed (M, 2)


@dataclass(frozen=True)
class VerifyReport:
    """Every check of one plan folder (and, with logs, of what was built)."""

    folder: str
    plan_id: str | None
    checks: tuple[Check, ...]
    thresholds: Thresholds | None
    pictures: Pictures | None = field(default=None, repr=False, compare=False)
    as_built: str | None = None
    chain: tuple[dict, ...] = ()        # with --chain: each link {plan, plan_id, parent_plan_id, logs}, root first

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failures(self) -> tuple[Check, ...]:
        return tuple(c for c in self.checks if not c.passed)

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_json(self) -> dict:
        """The JSON document `verify --json` prints (a dict of plain values)."""
        return self.to_dict()

    def to_dict(self) -> dict:
        return {"plan": self.folder, "plan_id": self.plan_id, "as_built": self.as_built, "passed": self.passed,
                "failed": [c.name for c in self.failures],
                "thresholds": self.thresholds.to_dict() if self.thresholds else None,
                "chain": [dict(link) for link in self.chain], "checks": [c.to_dict() for c in self.checks]}


def _f(value):
    if value is None:
        return None
    if isinstance(value, (bool, np.bool_)):
        return float(value)
    return float(value)


def _num(value):
    """JSON-safe number: NaN and infinities become None."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None
