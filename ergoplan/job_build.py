"""What a schema cannot say about a job: the checks across fields (polygons inside the workpiece, a
region left after the margin, start poses apart, whole timesteps, the image readable), each problem
placed, and the frozen Job built from the checked, default-filled data (its effective tool region
built here, once, for every later stage)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
from shapely.geometry import Point, Polygon, box
from shapely.validation import explain_validity

from .job_model import (MAX_IMAGE_PIXELS, Acceptance, Dimpling, Job, PlanSettings, Robots, SafeRegion, Target,
                        Workpiece, duration_for_coverage)
from .job_schema import fill_defaults, job_schema
from .job_yaml import Located
from .region import effective_tool_region, reachable_tool_box
from .safeyaml import dotted

REGION_LOSS_WARNING = 0.05        # warn when keeping the body on the workpiece costs more of the region


def build_job(d: dict, located: Located, path: Path, raw_bytes: bytes) -> tuple[Job | None, list[str]]:
    """The Job from schema-valid, default-filled data `d`, or None and every problem found across fields."""
    filename = path.name
    problems: list[str] = []

    def problem(field_path: tuple, message: str):
        line, col = located.at(field_path)
        problems.append(f"{filename}:{line}:{col}: {dotted(field_path)}: {message}")

    wp = Workpiece(float(d["workpiece"]["width_mm"]), float(d["workpiece"]["height_mm"]))
    workpiece_box = box(0, 0, wp.width_mm, wp.height_mm)

    # target and image
    t = d["target"]
    kind = "image" if "image" in t else "gradient" if "gradient" in t else "uniform"
    image_path, image_bytes = None, b""
    if kind == "image":
        image_path, image_bytes = check_image(path, t["image"], lambda m: problem(("target", "image"), m))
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
    safe_ok = check_polygon(polygon, ("safe_region", "polygon"), workpiece_box, problem)
    for i, hole in enumerate(holes):
        safe_ok &= check_polygon(hole, ("safe_region", "holes", i), workpiece_box, problem)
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

    p = fill_defaults(d.get("plan") or {}, job_schema(), job_schema()["properties"]["plan"])
    plan = PlanSettings(p["method"], p["communication"], int(p["fourier_terms"]), float(p["timestep_s"]),
                        float(p["horizon_s"]), float(p["execute_s"]), int(p["seed"]), bool(p.get("dimple_gate", False)),
                        int(p["refine_sweeps"]))
    if plan.execute_s > plan.horizon_s:
        problem(("plan", "execute_s"), f"{plan.execute_s:g} s is longer than the horizon ({plan.horizon_s:g} s)")
    for name, value in (("horizon_s", plan.horizon_s), ("execute_s", plan.execute_s)):
        steps = value / plan.timestep_s
        if abs(steps - round(steps)) > 1e-6:
            problem(("plan", name), f"{value:g} s is not a whole number of timesteps ({plan.timestep_s:g} s)")
    if abs(plan.timestep_s * 1000 - round(plan.timestep_s * 1000)) > 1e-6:
        problem(("plan", "timestep_s"), f"{plan.timestep_s:g} s is not a whole number of milliseconds")
    a = fill_defaults(d.get("acceptance") or {}, job_schema(), job_schema()["properties"]["acceptance"])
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


def check_polygon(points, field_path, workpiece_box, problem) -> bool:
    """A valid polygon with area inside the workpiece, else False and problem(field_path, why)."""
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


def check_image(job_path: Path, name: str, problem) -> tuple[Path | None, bytes]:
    """The target image beside the job, readable and not too large: (its path, its bytes) or (None, b"")."""
    import cv2

    candidate = job_path.parent / name
    if not candidate.exists():
        problem(f"{name}: no such image file (looked in {job_path.parent})")
        return None, b""
    if not candidate.resolve().is_file():
        problem(f"{name}: is not a regular file (it resolves to {candidate.resolve()})")
        return None, b""
    data = candidate.read_bytes()
    size = png_size(data)
    if size and size[0] * size[1] > MAX_IMAGE_PIXELS:
        problem(f"{name}: {size[0]} x {size[1]} pixels is too large (at most {MAX_IMAGE_PIXELS:,} pixels)")
        return None, b""
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if image is None:
        problem(f"{name}: OpenCV cannot read it as an image")
        return None, b""
    return candidate, data


def png_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a PNG's header, read before decoding it; None if not a PNG."""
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
