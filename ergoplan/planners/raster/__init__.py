"""Raster planner: the lawnmower path a gantry or laser-texturing machine would run.

Rows parallel to the region's longer side (or its shorter, when bands across the longer one would be
thinner than 1.3 robot separations), at spacing s, cover the effective tool region; each robot gets one
contiguous band of rows (robots never share a row), bands sized to equal estimated work. Along a row
the speed is modulated, and the tool gated, so the dimples per mm follow the target (run.py); the
density scale is fitted so every robot finishes within the duration (planner.py), and a path that does
not fit even at full speed (the time model counts its turns short) is planned again with rows 1.25x
apart.

Rows are split where they leave the region (holes, concave edges) and trimmed `clearance_mm` inside it
(rows.py). Within a band the robot sweeps row after row, and where no link is clear it transits, tool
off, along the shortest grid path in the region (planners/free_space.py, order.py). Every move starts and ends at
rest, every step holds one wheel command, and wheel speeds change by at most a dt between steps
(profile.py). Links and transits are checked densely against the region (exact distances where the
problem carries the region), and the finished tool paths again (check.py). With a tool offset o, rows
run in the region eroded by 2|o| so the tool's circle about a turning centre stays inside.

What no robot covers (a part of the region no robot starts in, one that no clear path reaches, a
stretch of row shorter than half the spacing) is not dropped silently: the result lists those stretches
of row (the result's `unreached`, each with its reason) and notes them.

Not handled: robots are not kept apart (bands are ~one body apart when the sweeps are in step, but
a robot sweeping sparse rows catches up with its neighbour; the benchmark reports the separation).

Modules: settings (tuning), profile (speed profiles of a straight), rows (frame, rows, target along
them), spacing (time model, spacing), run (executing moves), bands (dividing the rows), order (the
sweep of a band), check (paths against the region), result, planner (the solve); free space and
transits are planners/free_space.py.
"""

from .check import dense_tool_path
from .planner import METHOD, plan
from .result import RasterResult
from .rows import region_target
from .settings import RasterSettings

__all__ = ["METHOD", "RasterResult", "RasterSettings", "dense_tool_path", "plan", "region_target"]
