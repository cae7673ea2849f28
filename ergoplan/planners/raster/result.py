"""What the raster planner returns: the plan result (whose `unreached` holds every stretch of row it
could not cover, with the reason) and the row spacing and frame it chose."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..base import PlanResult, Unreached


@dataclass(frozen=True)
class RasterResult(PlanResult):
    """A PlanResult with the raster's own figures: rows `spacing_mm` apart along x (row_axis 0) or y (1)
    and `density_scale` dimples per unit of the relative target (lam)."""

    spacing_mm: float = math.nan
    row_axis: int = 0
    density_scale: float = math.nan

    @classmethod
    def extend(cls, result: PlanResult, **figures) -> "RasterResult":
        return cls(**{f.name: getattr(result, f.name) for f in fields(PlanResult)}, **figures)


def unreached_note(unreached: tuple[Unreached, ...]) -> tuple[str, ...]:
    """The planner's note on the rows it could not cover, by reason (none when it covers every row)."""
    if not unreached:
        return ()
    by_reason: dict[str, list[Unreached]] = {}
    for u in unreached:
        by_reason.setdefault(u.reason, []).append(u)
    why = "; ".join(f"{reason}: {_amount(us)}" for reason, us in by_reason.items())
    return (f"raster: {_amount(unreached)} not covered ({why})",)


def _amount(unreached) -> str:
    rows = len({u.row for u in unreached})
    return f"{rows} row{'s' if rows != 1 else ''}, {sum(u.length_mm for u in unreached):.1f} mm of row"
