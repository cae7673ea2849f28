"""Density compiler: orientation, normalization, masking, gradient direction, the preview command."""

import cv2
import numpy as np
import pytest
from pathlib import Path
import yaml

from ergoplan.density import compile_density
from ergoplan.job import load_job

JOBS = Path(__file__).resolve().parent.parent / "jobs"


def job_with(tmp_path, target, polygon=((0, 0), (400, 0), (400, 200), (0, 200)), holes=()):
    data = {"version": 1, "name": "d", "workpiece": {"width_mm": 400, "height_mm": 200},
            "target": target,
            "safe_region": {"polygon": [list(p) for p in polygon], "holes": [[list(p) for p in h] for h in holes],
                            "margin_mm": 0},
            "robots": {"count": 1, "diameter_mm": 20, "start": [[100, 100, 0]]},
            "dimpling": {"rate_hz": 1, "duration_s": 10}}
    path = tmp_path / "d.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_job(path)


def cell_area(d):
    return d.cell_mm * d.height_mm / d.values.shape[0]


def test_density_integrates_to_one_and_is_zero_outside_the_region(tmp_path):
    hole = ((150, 50), (250, 50), (250, 150), (150, 150))
    d = compile_density(job_with(tmp_path, {"uniform": True}, holes=[hole]))
    assert d.values.sum() * cell_area(d) == pytest.approx(1.0)
    ny, nx = d.values.shape
    xs = (np.arange(nx) + 0.5) * d.cell_mm
    ys = (np.arange(ny) + 0.5) * d.height_mm / ny
    inside_hole = (xs[None, :] > 150) & (xs[None, :] < 250) & (ys[:, None] > 50) & (ys[:, None] < 150)
    assert np.all(d.values[inside_hole] == 0)
    # uniform inside the tool region (20 mm body keeps the tool 10 mm from the edges)
    region_values = d.values[d.mask]
    assert region_values.max() == pytest.approx(region_values.min())
    assert region_values[0] == pytest.approx(1.0 / d.region.area, rel=0.02)


def test_image_top_is_the_workpiece_top_and_dark_is_dense(tmp_path):
    image = np.full((100, 200), 255, np.uint8)
    image[:50, :] = 0                       # top half black
    cv2.imwrite(str(tmp_path / "top.png"), image)
    d = compile_density(job_with(tmp_path, {"image": "top.png", "blur_mm": 0, "floor": 0.1}))
    ny = d.values.shape[0]
    upper, lower = d.values[int(ny * 0.75), 200], d.values[int(ny * 0.25), 200]
    assert upper == pytest.approx(lower * 10, rel=1e-6)
    inverted = compile_density(job_with(tmp_path, {"image": "top.png", "blur_mm": 0, "floor": 0.1, "invert": True}))
    assert inverted.values[int(ny * 0.25), 200] > inverted.values[int(ny * 0.75), 200]


def test_gamma_and_place(tmp_path):
    image = np.full((10, 10), 127, np.uint8)
    cv2.imwrite(str(tmp_path / "g.png"), image)
    d = compile_density(job_with(tmp_path, {"image": "g.png", "blur_mm": 0, "floor": 0.01, "gamma": 2.0,
                                            "place_mm": [0, 0, 200, 200]}))
    ny, nx = d.values.shape
    rel = (1 - 127 / 255) ** 2
    assert d.values[ny // 2, nx // 4] / d.values[ny // 2, 3 * nx // 4] == pytest.approx(rel / 0.01, rel=1e-4)


def test_gradient_increases_towards_its_direction(tmp_path):
    d = compile_density(job_with(tmp_path, {"gradient": {"direction_deg": 180, "low": 0.1, "high": 1.0}}))
    row = d.values[d.values.shape[0] // 2]
    inside = row[row > 0]
    assert np.all(np.diff(inside) <= 1e-12) and inside[0] / inside[-1] == pytest.approx(10, rel=0.05)


def test_shipped_gradient_job_ramps_over_its_safe_square():
    job = load_job(JOBS / "gradient.yaml")
    d = compile_density(job)
    minx, miny, maxx, maxy = d.region.bounds
    y = (miny + maxy) / 2
    j = int(y / (d.height_mm / d.values.shape[0]))
    left, right = d.values[j, int((minx + 1) / d.cell_mm)], d.values[j, int((maxx - 1) / d.cell_mm)]
    assert left > 5 * right


@pytest.mark.parametrize("name", ["club", "dog", "gradient", "hull-panel"])
def test_density_preview_of_every_shipped_job(tmp_path, cli, name):
    out = tmp_path / f"{name}.png"
    result = cli("density", JOBS / f"{name}.yaml", "-o", out, "--json")
    assert result.code == 0, result.err
    assert result.json()["integral"] == pytest.approx(1.0)
    image = cv2.imread(str(out))
    assert image is not None and image.shape[1] == 800
    assert not list(tmp_path.glob(".*.tmp"))


def test_density_output_folder_must_exist(tmp_path, cli):
    result = cli("density", JOBS / "club.yaml", "-o", tmp_path / "no" / "such.png")
    assert result.code == 2 and "does not exist" in result.err


def test_the_distance_field_does_not_depend_on_opencv_threads():
    """OpenCV's parallel distance transform gave other last bits with other thread counts (so plans did
    too); the field must not depend on them: same job, same bytes on any machine."""
    import cv2
    from shapely.geometry import box

    from ergoplan.region import signed_distance_field

    region = box(40, 40, 1960, 960).difference(box(500, 250, 550, 300))
    before = cv2.getNumThreads()
    try:
        fields = []
        for threads in (1, 2, 4):
            cv2.setNumThreads(threads)
            fields.append(signed_distance_field(region, 2000, 1000, 2.0).values)
    finally:
        cv2.setNumThreads(before)
    assert all(np.array_equal(fields[0], f) for f in fields[1:])
