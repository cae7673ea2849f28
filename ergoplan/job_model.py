"""The job as the rest of the code sees it: frozen dataclasses, resolved and validated (job.py loads
them), and the dimple budget they imply. No I/O, no validation here."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from shapely.geometry.base import BaseGeometry

MAX_IMAGE_PIXELS = 64_000_000     # the most pixels a target image may have
MAX_IMAGE_SIDE = 4096             # a longer side is downsampled (density.read_image)


@dataclass(frozen=True)
class Workpiece:
    width_mm: float
    height_mm: float


@dataclass(frozen=True)
class Target:
    kind: str                       # "image" | "gradient" | "uniform"
    image_path: Path | None = None
    invert: bool = False
    gamma: float = 1.0
    blur_mm: float = 2.0
    floor: float = 0.02
    place_mm: tuple[float, float, float, float] | None = None
    direction_deg: float = 0.0
    low: float = 0.1
    high: float = 1.0


@dataclass(frozen=True)
class SafeRegion:
    polygon: tuple[tuple[float, float], ...]
    holes: tuple[tuple[tuple[float, float], ...], ...]
    margin_mm: float


@dataclass(frozen=True)
class Robots:
    count: int
    diameter_mm: float
    wheel_base_mm: float
    max_wheel_speed_mm_s: float
    max_accel_mm_s2: float
    tool_offset_mm: tuple[float, float]
    start: tuple[tuple[float, float, float], ...]    # x_mm, y_mm, heading_rad (resolved)
    start_given: bool
    headroom_fraction: float         # plans use at most this fraction of the wheel speed and accel limits
    clearance_mm: float              # planned bodies keep this much beyond contact


@dataclass(frozen=True)
class Dimpling:
    rate_hz: float
    dimple_diameter_mm: float
    duration_s: float
    area_coverage: float | None      # as asked; the achieved figure is in JobBudget


@dataclass(frozen=True)
class PlanSettings:
    method: str
    communication: str
    fourier_terms: int
    timestep_s: float
    horizon_s: float
    execute_s: float
    seed: int
    dimple_gate: bool = False        # lift the tool where that brings the dimples nearer (planners/dimple_gate.py)
    refine_sweeps: int = 1           # ergodic: the run re-planned on the final metric this often (planners/_finish.py)


@dataclass(frozen=True)
class Acceptance:
    max_ergodic_metric: float
    min_safe_margin_mm: float
    allow_contacts: bool
    max_tv_distance: float
    min_placed_fraction: float       # the as-built gates (defaults in the schema)
    max_as_built_ratio: float
    max_tracking_p95_mm: float
    min_dimple_spacing_mm: float | None = None    # None: the dimple diameter


@dataclass(frozen=True)
class Job:
    name: str
    source: Path
    job_hash: str
    resolved: str                     # the job with defaults filled, as canonical JSON
    workpiece: Workpiece
    target: Target
    safe_region: SafeRegion
    robots: Robots
    dimpling: Dimpling
    plan: PlanSettings
    acceptance: Acceptance
    effective_region: BaseGeometry = field(compare=False, repr=False)   # built once, at validation
    warnings: tuple[str, ...] = ()

    @property
    def min_dimple_spacing_mm(self) -> float:
        """Least spacing between planned dimples: acceptance.min_dimple_spacing_mm, else the dimple diameter."""
        given = self.acceptance.min_dimple_spacing_mm
        return self.dimpling.dimple_diameter_mm if given is None else given

    def budget(self) -> "JobBudget":
        return job_budget(self.robots.count, self.dimpling.rate_hz, self.dimpling.duration_s,
                          self.dimpling.dimple_diameter_mm, self.effective_region.area)


@dataclass(frozen=True)
class JobBudget:
    """Dimple budget: robots x rate x duration dimples, their area over the safe area."""

    duration_s: float
    expected_dimples: int
    area_coverage: float
    safe_area_mm2: float


def job_budget(robots: int, rate_hz: float, duration_s: float, dimple_diameter_mm: float,
               safe_area_mm2: float) -> JobBudget:
    dimples = int(math.floor(robots * rate_hz * duration_s))
    coverage = dimples * math.pi * dimple_diameter_mm ** 2 / 4 / safe_area_mm2 if safe_area_mm2 > 0 else 0.0
    return JobBudget(duration_s, dimples, coverage, safe_area_mm2)


def duration_for_coverage(coverage: float, robots: int, rate_hz: float, dimple_diameter_mm: float,
                          safe_area_mm2: float) -> float:
    """Robot time that gives the asked area coverage, rounded up to whole seconds."""
    dimples = coverage * safe_area_mm2 / (math.pi * dimple_diameter_mm ** 2 / 4)
    return float(math.ceil(dimples / (robots * rate_hz)))
