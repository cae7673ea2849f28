"""What the raster planner returns: the plan result, the row spacing and frame it chose, and every row
segment it could not cover, with the reason."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from ..base import PlanResult
from .rows import Frame, Segment

NO_ROBOT = "no robot starts in its part of the region"
NO_PATH = "no clear path reaches it from the robot's other rows"


@dataclass(frozen=True)
class Unreached:
    """A row segment (tool positions start_mm -> end_mm along row `row`) that no robot covers."""

    row: int
    start_mm: tuple[float, float]
    end_mm: tuple[float, float]
    length_mm: float
    reason: str

    @classmethod
    def of(cls, segment: Segment, frame: Frame, reason: str) -> "Unreached":
        start, end = frame.xy(segment.u_a, segment.r), frame.xy(segment.u_b, segment.r)
        return cls(segment.row, (float(start[0]), float(start[1])), (float(end[0]), float(end[1])),
                   float(segment.length), reason)


@dataclass(frozen=True)
class RasterResult(PlanResult):
    """A PlanResult with the raster's own figures: rows `spacing_mm` apart along x (row_axis 0) or y (1),
    and the segments of them no robot covers (empty when every row is swept)."""

    spacing_mm: float = math.nan
    row_axis: int = 0
    unreached: tuple[Unreached, ...] = ()

    @classmethod
    def extend(cls, result: PlanResult, **figures) -> "RasterResult":
        return cls(**{f.name: getattr(result, f.name) for f in fields(PlanResult)}, **figures)

    @property
    def unreached_mm(self) -> float:
        return sum(u.length_mm for u in self.unreached)

    @property
    def unreached_rows(self) -> int:
        return len({u.row for u in self.unreached})


def unreached_note(unreached: tuple[Unreached, ...]) -> tuple[str, ...]:
    """The planner's note on what it could not cover, by reason (none when it covers every row)."""
    if not unreached:
        return ()
    by_reason = {}
    for u in unreached:
        by_reason.setdefault(u.reason, []).append(u)
    parts = [f"{len({u.row for u in us})} rows, {sum(u.length_mm for u in us):.1f} mm: {reason}"
             for reason, us in by_reason.items()]
    rows = len({u.row for u in unreached})
    total = sum(u.length_mm for u in unreached)
    return (f"raster: {len(unreached)} row segments on {rows} rows ({total:.1f} mm of row) are not covered "
            f"({'; '.join(parts)})",)
