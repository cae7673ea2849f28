"""The job spec: load YAML, validate it against `schemas/job.schema.json` and what a schema cannot say,
fill defaults, and hand the rest of the code frozen dataclasses.

Every problem is reported at once, each as `file:line:col: field.path: what is wrong`.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import yaml
from shapely.geometry import Point, Polygon, box
from shapely.geometry.base import BaseGeometry
from shapely.validation import explain_validity

from . import safeyaml
from .errors import JobError
from .files import schema_text
from .region import effective_tool_region, reachable_tool_box

MAX_IMAGE_PIXELS = 64_000_000
MAX_IMAGE_SIDE = 4096
REGION_LOSS_WARNING = 0.05


# ---------------------------------------------------------------- the frozen model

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


# ---------------------------------------------------------------- YAML with positions

class _Located:
    """Maps a field path to the (line, column) where it appears in the YAML file."""

    def __init__(self):
        self.marks: dict[tuple, tuple[int, int]] = {}

    def at(self, path: tuple) -> tuple[int, int]:
        path = tuple(path)
        while path and path not in self.marks:
            path = path[:-1]
        return self.marks.get(path, (1, 1))


def _load_yaml(text: str, filename: str) -> tuple[Any, _Located, list[str]]:
    located = _Located()
    problems: list[str] = []
    loader = safeyaml.BoundedLoader(text)
    try:
        node = loader.get_single_node()
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{filename}:{mark.line + 1}:{mark.column + 1}" if mark else filename
        reason = getattr(exc, "problem", None) or str(exc)
        raise JobError([f"{where}: not valid YAML: {reason}"]) from None
    finally:
        loader.dispose()
    if node is None:
        raise JobError([f"{filename}:1:1: the job file is empty"])

    def walk(n, path):
        located.marks[path] = (n.start_mark.line + 1, n.start_mark.column + 1)
        if isinstance(n, yaml.MappingNode):
            out = {}
            for key_node, value_node in n.value:
                key = loader.construct_object(key_node, deep=True)
                if key in out:
                    line, col = key_node.start_mark.line + 1, key_node.start_mark.column + 1
                    problems.append(f"{filename}:{line}:{col}: {_dotted(path + (key,))}: duplicate key")
                    continue
                located.marks[path + (key,)] = (key_node.start_mark.line + 1,
                                                key_node.start_mark.column + 1)
                out[key] = walk(value_node, path + (key,))
                located.marks[path + (key,)] = (key_node.start_mark.line + 1,
                                                key_node.start_mark.column + 1)
            return out
        if isinstance(n, yaml.SequenceNode):
            return [walk(item, path + (i,)) for i, item in enumerate(n.value)]
        return loader.construct_object(n, deep=True)

    try:
        data = walk(node, ())
    except yaml.YAMLError as exc:
        raise JobError([f"{filename}: not valid YAML: {exc}"]) from None
    return data, located, problems


_dotted = safeyaml.dotted


def _value_at(data, path):
    for part in path:
        data = data[part]
    return data


# ---------------------------------------------------------------- schema

@lru_cache(maxsize=None)
def job_schema() -> dict:
    """The job schema shipped with the package."""
    return json.loads(schema_text("job.schema.json"))


def _schema_at(schema: dict, path) -> dict:
    node = schema
    for part in path:
        if isinstance(part, int):
            node = node.get("items", {})
        else:
            node = node.get("properties", {}).get(part, {})
        if "$ref" in node:
            node = schema["definitions"][node["$ref"].split("/")[-1]]
    return node


def _schema_problems(data, located: _Located, filename: str) -> list[str]:
    schema = job_schema()
    validator = jsonschema.Draft7Validator(schema)
    problems = []
    for error in sorted(validator.iter_errors(data), key=lambda e: [str(p) for p in e.absolute_path]):
        path = tuple(error.absolute_path)
        if error.validator == "additionalProperties":
            known = sorted(_schema_at(schema, path).get("properties", {}))
            extras = sorted(set(error.instance) - set(known)) if isinstance(error.instance, dict) else []
            for extra in extras:
                line, col = located.at(path + (extra,))
                hint = difflib.get_close_matches(extra, known, n=1)
                suggestion = f"; did you mean '{hint[0]}'?" if hint else f"; expected one of: {', '.join(known)}"
                problems.append(f"{filename}:{line}:{col}: {_dotted(path + (extra,))}: unknown key{suggestion}")
            continue
        line, col = located.at(path)
        if error.validator == "oneOf" and path == ("target",):
            message = "give exactly one of image, gradient or uniform"
        elif error.validator == "required":
            message = error.message.replace("'", "") if "is a required property" in error.message else error.message
        elif error.validator == "enum":
            message = f"{error.instance!r} is not one of {', '.join(map(str, error.validator_value))}"
        elif error.validator == "const" and path == ("version",):
            message = f"{error.instance!r} is not a known job format version (expected 1)"
        else:
            message = error.message
        problems.append(f"{filename}:{line}:{col}: {_dotted(path)}: {message}")
    return problems


def _fill_defaults(data: dict, schema: dict, node: dict | None = None) -> dict:
    node = node or schema
    props = node.get("properties", {})
    out = dict(data)
    for key, sub in props.items():
        if "$ref" in sub:
            sub = schema["definitions"][sub["$ref"].split("/")[-1]]
        if key not in out and "default" in sub:
            out[key] = json.loads(json.dumps(sub["default"]))
        if key in out and isinstance(out[key], dict) and sub.get("type") == "object":
            out[key] = _fill_defaults(out[key], schema, sub)
    return out


# ---------------------------------------------------------------- load

def load_job(path: str | os.PathLike, overrides: dict | None = None, drop_start: bool = False) -> Job:
    """Load, validate and resolve a job file. `overrides` maps dotted fields to values (CLI flags);
    `drop_start` forgets the job's start poses (when the robot count is overridden) for the default spread."""
    path = Path(path)
    filename = path.name
    if not path.is_file():
        raise JobError([f"{path}: no such job file"])
    try:
        raw_bytes = path.read_bytes()
        text = raw_bytes.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise JobError([f"{path}: cannot read the job file: {exc}"]) from None
    if (large := safeyaml.too_large(len(raw_bytes))) is not None:
        raise JobError([f"{path}: {large}"])
    data, located, problems = _load_yaml(text, filename)
    if not isinstance(data, dict):
        raise JobError([f"{filename}:1:1: a job is a mapping of fields (version, name, workpiece, ...)"])
    if drop_start and isinstance(data.get("robots"), dict):
        data["robots"].pop("start", None)
    for dotted, value in (overrides or {}).items():
        if value is None:
            continue
        *parents, leaf = dotted.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {}) if isinstance(node, dict) else node
        if isinstance(node, dict):
            node[leaf] = value
            if dotted == "dimpling.duration_s":
                node.pop("area_coverage", None)
    for bad in safeyaml.nonfinite_paths(data):
        line, col = located.at(bad)
        problems.append(f"{filename}:{line}:{col}: {_dotted(bad)}: expected a finite number, found {_value_at(data, bad)}")
    problems += _schema_problems(data, located, filename)
    if problems:
        raise JobError(problems)
    resolved = _fill_defaults(data, job_schema())
    job, problems = _build(resolved, located, path, raw_bytes)
    if problems:
        raise JobError(problems)
    return job


def _build(d: dict, located: _Located, path: Path, raw_bytes: bytes) -> tuple[Job | None, list[str]]:
    filename = path.name
    problems: list[str] = []

    def problem(field_path: tuple, message: str):
        line, col = located.at(field_path)
        problems.append(f"{filename}:{line}:{col}: {_dotted(field_path)}: {message}")

    wp = Workpiece(float(d["workpiece"]["width_mm"]), float(d["workpiece"]["height_mm"]))
    workpiece_box = box(0, 0, wp.width_mm, wp.height_mm)

    # target and image
    t = d["target"]
    kind = "image" if "image" in t else "gradient" if "gradient" in t else "uniform"
    image_path, image_bytes = None, b""
    if kind == "image":
        image_path, image_bytes = _check_image(path, t["image"], lambda m: problem(("target", "image"), m))
    place = t.get("place_mm")
    if place is not None and not (place[0] < place[2] and place[1] < place[3]):
        problem(("target", "place_mm"), f"{place} needs x0 < x1 and y0 < y1")
    g = t.get("gradient") or {}
    g = {"direction_deg": 0.0, "low": 0.1, "high": 1.0, **g}
    if kind == "gradient" and g["low"] > g["high"]:
        problem(("target", "gradient"), f"low ({g['low']}) is above high ({g['high']})")
    target = Target(kind, image_path, bool(t["invert"]), float(t["gamma"]), float(t["blur_mm"]),
                    float(t["floor"]), tuple(map(float, place)) if place else None,
                    float(g["direction_deg"]), float(g["low"]), float(g["high"]))

    # safe region
    s = d.get("safe_region") or {}
    polygon = s.get("polygon") or [[0, 0], [wp.width_mm, 0], [wp.width_mm, wp.height_mm], [0, wp.height_mm]]
    holes = s.get("holes") or []
    margin = float(s.get("margin_mm", 2.0))
    safe_ok = _check_polygon(polygon, ("safe_region", "polygon"), workpiece_box, problem)
    for i, hole in enumerate(holes):
        safe_ok &= _check_polygon(hole, ("safe_region", "holes", i), workpiece_box, problem)
    safe = SafeRegion(tuple(tuple(map(float, p)) for p in polygon),
                      tuple(tuple(tuple(map(float, p)) for p in h) for h in holes), margin)

    r = d["robots"]
    offset = tuple(map(float, r["tool_offset_mm"]))
    diameter = float(r["diameter_mm"])
    warnings: list[str] = []
    region = None
    if safe_ok:
        region = effective_tool_region(safe.polygon, safe.holes, safe.margin_mm, wp.width_mm, wp.height_mm,
                                       diameter, offset)
        if region.is_empty or region.area <= 0:
            problem(("safe_region",), "nothing is left of the safe region after the holes, the margin and "
                                      f"keeping the {diameter:g} mm robot body on the workpiece")
            region = None
        else:
            asked = Polygon(polygon)
            for hole in holes:
                asked = asked.difference(Polygon(hole))
            asked = asked.buffer(-margin, join_style="mitre") if margin > 0 else asked
            lost = 1.0 - region.area / asked.area if asked.area > 0 else 0.0
            if lost > REGION_LOSS_WARNING:
                warnings.append(f"{filename}: safe_region: the robot body ({diameter:g} mm) must stay on the "
                                f"workpiece, which removes {lost:.0%} of the asked tool region")

    # robots and start poses
    count = int(r["count"])
    radius = diameter / 2
    start_given = "start" in r
    if start_given:
        starts = [(float(x), float(y), math.radians(float(h))) for x, y, h in r["start"]]
        if len(starts) != count:
            problem(("robots", "start"), f"{len(starts)} start poses for {count} robots")
        for i, (x, y, _) in enumerate(starts):
            if not (radius <= x <= wp.width_mm - radius and radius <= y <= wp.height_mm - radius):
                problem(("robots", "start", i), f"robot at ({x:g}, {y:g}) mm: its {diameter:g} mm body "
                                                "is not on the workpiece")
            for j in range(i):
                dist = math.hypot(x - starts[j][0], y - starts[j][1])
                if dist < diameter:
                    problem(("robots", "start", i), f"robot {i + 1} overlaps robot {j + 1} "
                                                    f"({dist:.1f} mm apart, bodies need {diameter:g})")
    elif region is not None:
        starts = default_start_poses(region, count, wp, diameter)
        if len(starts) < count:
            problem(("robots", "count"), f"{count} robots of {diameter:g} mm do not fit on the workpiece apart")
    else:
        starts = []
    if reachable_tool_box(wp.width_mm, wp.height_mm, diameter, offset).is_empty:
        problem(("robots", "diameter_mm"), f"a {diameter:g} mm robot does not fit on the workpiece")
    robots = Robots(count, diameter, float(r["wheel_base_mm"]), float(r["max_wheel_speed_mm_s"]),
                    float(r["max_accel_mm_s2"]), offset, tuple(starts), start_given,
                    float(r["headroom_fraction"]), float(r["clearance_mm"]))

    # dimpling budget
    dm = d["dimpling"]
    has_duration, has_coverage = "duration_s" in dm, "area_coverage" in dm
    if has_duration and has_coverage:
        problem(("dimpling",), "give duration_s or area_coverage, not both")
    elif not has_duration and not has_coverage:
        problem(("dimpling",), "give duration_s or area_coverage")
    duration = float(dm.get("duration_s", 0.0))
    if has_coverage and not has_duration and region is not None:
        duration = duration_for_coverage(float(dm["area_coverage"]), count, float(dm["rate_hz"]),
                                         float(dm["dimple_diameter_mm"]), region.area)
    dimpling = Dimpling(float(dm["rate_hz"]), float(dm["dimple_diameter_mm"]), duration,
                        float(dm["area_coverage"]) if has_coverage else None)

    p = _fill_defaults(d.get("plan") or {}, job_schema(), job_schema()["properties"]["plan"])
    plan = PlanSettings(p["method"], p["communication"], int(p["fourier_terms"]), float(p["timestep_s"]),
                        float(p["horizon_s"]), float(p["execute_s"]), int(p["seed"]))
    if plan.execute_s > plan.horizon_s:
        problem(("plan", "execute_s"), f"{plan.execute_s:g} s is longer than the horizon ({plan.horizon_s:g} s)")
    for name, value in (("horizon_s", plan.horizon_s), ("execute_s", plan.execute_s)):
        steps = value / plan.timestep_s
        if abs(steps - round(steps)) > 1e-6:
            problem(("plan", name), f"{value:g} s is not a whole number of timesteps ({plan.timestep_s:g} s)")
    if abs(plan.timestep_s * 1000 - round(plan.timestep_s * 1000)) > 1e-6:
        problem(("plan", "timestep_s"), f"{plan.timestep_s:g} s is not a whole number of milliseconds")
    a = _fill_defaults(d.get("acceptance") or {}, job_schema(), job_schema()["properties"]["acceptance"])
    acceptance = Acceptance(float(a["max_ergodic_metric"]), float(a["min_safe_margin_mm"]),
                            bool(a["allow_contacts"]), float(a["max_tv_distance"]), float(a["min_placed_fraction"]),
                            float(a["max_as_built_ratio"]), float(a["max_tracking_p95_mm"]),
                            None if a.get("min_dimple_spacing_mm") is None else float(a["min_dimple_spacing_mm"]))
    if problems:
        return None, problems

    digest = hashlib.sha256()
    digest.update(raw_bytes)
    digest.update(image_bytes)
    resolved = dict(d)
    resolved["dimpling"] = {**dm, "duration_s": duration}
    resolved["robots"] = {**r, "start": [[x, y, math.degrees(h)] for x, y, h in starts]}
    resolved["plan"], resolved["acceptance"] = p, a
    job = Job(str(d["name"]), path, digest.hexdigest(), json.dumps(resolved, sort_keys=True),
              wp, target, safe, robots, dimpling, plan, acceptance, region, tuple(warnings))
    return job, problems


def _check_polygon(points, field_path, workpiece_box, problem) -> bool:
    polygon = Polygon(points)
    if not polygon.is_valid:
        problem(field_path, f"not a valid polygon: {explain_validity(polygon)}")
        return False
    if polygon.area <= 0:
        problem(field_path, "the polygon has no area")
        return False
    if not workpiece_box.buffer(1e-9).contains(polygon):
        minx, miny, maxx, maxy = polygon.bounds
        problem(field_path, f"reaches outside the workpiece (bounds {minx:g}, {miny:g}, {maxx:g}, {maxy:g} mm)")
        return False
    return True


def _check_image(job_path: Path, name: str, problem) -> tuple[Path | None, bytes]:
    import cv2

    candidate = job_path.parent / name
    if not candidate.exists():
        problem(f"{name}: no such image file (looked in {job_path.parent})")
        return None, b""
    if not candidate.resolve().is_file():
        problem(f"{name}: is not a regular file (it resolves to {candidate.resolve()})")
        return None, b""
    data = candidate.read_bytes()
    size = _png_size(data)
    if size and size[0] * size[1] > MAX_IMAGE_PIXELS:
        problem(f"{name}: {size[0]} x {size[1]} pixels is too large (at most {MAX_IMAGE_PIXELS:,} pixels)")
        return None, b""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if image is None:
        problem(f"{name}: OpenCV cannot read it as an image")
        return None, b""
    return candidate, data


def _png_size(data: bytes) -> tuple[int, int] | None:
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    return None


def default_start_poses(region, count: int, wp: Workpiece, diameter_mm: float
                        ) -> list[tuple[float, float, float]]:
    """Spread robots over the tool region: farthest-point picks from a lattice of centres whose body is
    on the workpiece and whose tool (at the centre) is inside the region; headings face the centroid."""
    radius = diameter_mm / 2
    step = max(diameter_mm / 4, min(wp.width_mm, wp.height_mm) / 60)
    xs = np.arange(radius, wp.width_mm - radius + 1e-9, step)
    ys = np.arange(radius, wp.height_mm - radius + 1e-9, step)
    inner = region.buffer(-min(10.0, diameter_mm / 8))
    inner = inner if not inner.is_empty else region
    candidates = np.array([(x, y) for y in ys for x in xs if inner.contains(Point(x, y))])
    if len(candidates) == 0:
        return []
    cx, cy = region.centroid.x, region.centroid.y
    picked = [int(np.argmax(np.hypot(candidates[:, 0] - cx, candidates[:, 1] - cy)))]
    nearest = np.hypot(*(candidates - candidates[picked[0]]).T)
    while len(picked) < count:
        best = int(np.argmax(nearest))
        if nearest[best] < diameter_mm:
            break
        picked.append(best)
        nearest = np.minimum(nearest, np.hypot(*(candidates - candidates[best]).T))
    return [(float(x), float(y), math.atan2(cy - y, cx - x)) for x, y in candidates[picked]]
