"""The acceptance thresholds a verify run gates on: from the job (with --job) or the plan's manifest,
then the command-line overrides, each validated."""

from __future__ import annotations

from ..errors import InputError
from ..job_schema import job_schema
from .model import Thresholds

AS_BUILT_GATES = ("min_placed_fraction", "max_as_built_ratio", "max_tracking_p95_mm")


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
    return float(job_schema()["properties"]["acceptance"]["properties"][key]["default"])


def _min_dimple_spacing_mm(manifest: dict, job=None) -> float | None:
    """acceptance.min_dimple_spacing_mm as the job (or the manifest) gives it; None when it is not given
    (the path planners stack dimples by design: the spacing is then reported against the diameter)."""
    if job is not None:
        return job.acceptance.min_dimple_spacing_mm
    return (manifest.get("acceptance") or {}).get("min_dimple_spacing_mm")
