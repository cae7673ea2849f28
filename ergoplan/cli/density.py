"""`ergoplan density JOB -o density.png`: a picture of the target density with the region outlined.

OpenCV, numpy and the job and density code are imported when the command runs: `ergoplan --help`
does not load them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

from . import common
from . import options as opt
from .common import atomic_write_bytes, output_path, print_json, warn
from .main import app

if TYPE_CHECKING:
    import numpy as np

    from ..density import Density

PREVIEW_PX = 800


def render_density(density: Density, holes) -> np.ndarray:
    """BGR image: the density in a perceptual colour map, the tool region in white, holes in red."""
    import cv2
    import numpy as np

    from ..region import region_rings

    values = density.values
    scale = values.max() if values.max() > 0 else 1.0
    gray = (255 * (1 - values / scale)).astype(np.uint8)
    px = PREVIEW_PX / max(density.width_mm, density.height_mm)
    size = (max(1, round(density.width_mm * px)), max(1, round(density.height_mm * px)))
    image = cv2.applyColorMap(cv2.resize(np.flipud(gray), size, interpolation=cv2.INTER_NEAREST),
                              cv2.COLORMAP_BONE)

    def to_px(points):
        pts = np.asarray(points, dtype=float)
        return np.stack([pts[:, 0] * px, (density.height_mm - pts[:, 1]) * px], axis=1).round().astype(np.int32)

    for _, ring in region_rings(density.region):
        cv2.polylines(image, [to_px(ring)], True, (80, 200, 80), 2, cv2.LINE_AA)
    for hole in holes:
        cv2.polylines(image, [to_px(hole)], True, (40, 40, 220), 2, cv2.LINE_AA)
    return image


@app.command()
def density(job_file: opt.JobFile,
            output: Annotated[Path, opt.output("PNG file to write.")] = Path("density.png"),
            json_output: opt.Json = False, quiet: opt.Quiet = False) -> None:
    """Write a preview of the target density (green: effective tool region, red: holes)."""
    import cv2

    from ..density import compile_density
    from ..job import load_job

    job = load_job(job_file)
    dens = compile_density(job)
    for message in job.warnings + dens.warnings:
        warn(message, quiet)
    ok, encoded = cv2.imencode(".png", render_density(dens, job.safe_region.holes))
    atomic_write_bytes(output_path(output), encoded.tobytes())
    cell_area = dens.cell_mm * (dens.height_mm / dens.values.shape[0])
    summary = {"job": job.name, "output": str(output), "grid": list(dens.values.shape[::-1]),
               "cell_mm": dens.cell_mm, "region_area_mm2": float(dens.mask.sum() * cell_area),
               "integral": float(dens.values.sum() * cell_area), "max_density_per_mm2": float(dens.values.max())}
    if json_output:
        print_json(summary)
    elif not quiet:
        common.out_console.print(f"wrote {output} ({summary['grid'][0]} x {summary['grid'][1]} cells of "
                          f"{dens.cell_mm:.3g} mm)")
