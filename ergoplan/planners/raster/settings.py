"""The raster planner's tuning: one frozen record, the measured defaults."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RasterSettings:
    """Tuning of the raster planner (defaults are the measured ones)."""

    clearance_mm: float = 0.1          # row ends trimmed this far inside the region
    min_efficiency: float = 0.9        # widen rows while more than this share of row time is gated off
    profile_cell_mm: float = 1.0       # sampling of the speed profile along a row (at most)
    check_spacing_mm: float = 0.25     # dense sampling of moves against the region
    brake_fraction: float = 0.8        # share of the acceleration the look-ahead braking plans with
    time_iterations: int = 8           # discrete solves for the density scale lam
    fit_target: bool = True            # fit the target's series to the region (rows.region_target)
