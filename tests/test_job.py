"""The job spec: every shipped job validates; every bad input gets its one-line error and exit 2."""

import copy
import math
import struct
import zlib

import cv2
import numpy as np
import pytest
from pathlib import Path
import yaml

from ergoplan.errors import JobError
from ergoplan.job import load_job

JOBS = Path(__file__).resolve().parent.parent / "jobs"

SHIPPED = sorted(JOBS.glob("*.yaml"))

BASE = {
    "version": 1, "name": "t",
    "workpiece": {"width_mm": 300, "height_mm": 300},
    "target": {"uniform": True},
    "safe_region": {"polygon": [[20, 20], [280, 20], [280, 280], [20, 280]], "holes": [], "margin_mm": 2},
    "robots": {"count": 2, "start": [[60, 60, 0], [240, 240, 180]]},
    "dimpling": {"rate_hz": 3.9, "duration_s": 10},
    "plan": {"fourier_terms": 8},
}


def test_there_are_the_four_example_jobs():
    assert {p.stem for p in SHIPPED} >= {"club", "dog", "gradient", "hull-panel"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_job_validates(path, cli):
    job = load_job(path)
    assert job.robots.count == len(job.robots.start)
    result = cli("check", path, "--json")
    assert result.code == 0, result.err
    assert result.json()["expected_dimples"] == job.budget().expected_dimples


def write_job(tmp_path, data, name="job.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def mutate(**changes):
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        *parents, leaf = dotted.split("__")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        if value is DELETE:
            del node[leaf]
        else:
            node[leaf] = value
    return data


DELETE = object()

BAD_JOBS = [
    ("count zero", mutate(robots__count=0, robots__start=DELETE), "robots.count: 0 is less than the minimum of 1"),
    ("unknown key", mutate(robots__diamter_mm=75), "robots.diamter_mm: unknown key; did you mean 'diameter_mm'?"),
    ("missing name", mutate(name=DELETE), "name is a required property"),
    ("bad enum", mutate(plan__communication="some"), "plan.communication: 'some' is not one of full, none"),
    ("two targets", mutate(target={"uniform": True, "gradient": {"low": 0.1}}),
     "target: give exactly one of image, gradient or uniform"),
    ("both budgets", mutate(dimpling__area_coverage=0.05), "dimpling: give duration_s or area_coverage, not both"),
    ("no budget", mutate(dimpling__duration_s=DELETE), "dimpling: give duration_s or area_coverage"),
    ("region outside", mutate(safe_region__polygon=[[20, 20], [380, 20], [380, 280], [20, 280]]),
     "safe_region.polygon: reaches outside the workpiece"),
    ("self-intersecting", mutate(safe_region__polygon=[[20, 20], [280, 280], [280, 20], [20, 280]]),
     "safe_region.polygon: not a valid polygon: Self-intersection"),
    ("empty after holes", mutate(safe_region__holes=[[[10, 10], [290, 10], [290, 290], [10, 290]]]),
     "safe_region: nothing is left of the safe region"),
    ("start count", mutate(robots__start=[[60, 60, 0]]), "robots.start: 1 start poses for 2 robots"),
    ("start off the workpiece", mutate(robots__start=[[20, 60, 0], [240, 240, 0]]),
     "robots.start[0]: robot at (20, 60) mm: its 75 mm body is not on the workpiece"),
    ("start overlap", mutate(robots__start=[[60, 60, 0], [100, 60, 0]]), "robots.start[1]: robot 2 overlaps robot 1"),
    ("version", mutate(version=2), "version: 2 is not a known job format version"),
    ("missing image", mutate(target={"image": "nope.png"}), "target.image: nope.png: no such image file"),
    ("not whole steps", mutate(plan__horizon_s=1.05), "plan.horizon_s: 1.05 s is not a whole number of timesteps"),
    ("too big to fit", mutate(robots__diameter_mm=400, robots__start=DELETE), "robots.diameter_mm"),
    ("no headroom", mutate(robots__headroom_fraction=0), "robots.headroom_fraction: 0 is less than or equal to"),
    ("headroom over 1", mutate(robots__headroom_fraction=1.2), "robots.headroom_fraction: 1.2 is greater than"),
    ("negative clearance", mutate(robots__clearance_mm=-1), "robots.clearance_mm: -1 is less than the minimum of 0"),
    ("placed fraction over 1", mutate(acceptance__min_placed_fraction=1.5),
     "acceptance.min_placed_fraction: 1.5 is greater than the maximum of 1"),
    ("tracking gate", mutate(acceptance__max_tracking_p95_mm="1 mm"), "acceptance.max_tracking_p95_mm: '1 mm' is not of type"),
    ("refine sweeps", mutate(plan__refine_sweeps=-1), "plan.refine_sweeps: -1 is less than the minimum of 0"),
]


@pytest.mark.parametrize("label,data,expected", BAD_JOBS, ids=[b[0] for b in BAD_JOBS])
def test_bad_job_is_one_clear_line_and_exit_2(tmp_path, cli, label, data, expected):
    path = write_job(tmp_path, data)
    result = cli("check", path)
    assert result.code == 2
    assert expected in result.err
    assert "Traceback" not in result.err
    assert result.out == ""
    line = next(l for l in result.err.splitlines() if expected in l)
    assert line.startswith("ergoplan: job.yaml:")


def test_error_names_line_and_column(tmp_path):
    path = tmp_path / "club.yaml"
    text = (JOBS / "club.yaml").read_text().replace("count: 4", "count: 0")
    path.write_text(text)
    (tmp_path / "club.png").write_bytes((JOBS / "club.png").read_bytes())
    lineno = next(i for i, l in enumerate(text.splitlines(), 1) if "count: 0" in l)
    col = text.splitlines()[lineno - 1].index("count") + 1
    with pytest.raises(JobError) as info:
        load_job(path)
    assert f"club.yaml:{lineno}:{col}: robots.count: 0 is less than the minimum of 1" in info.value.problems


def test_every_problem_is_reported_at_once(tmp_path):
    data = mutate(robots__count=0, plan__communication="x", robots__speed=1)
    with pytest.raises(JobError) as info:
        load_job(write_job(tmp_path, data))
    assert len(info.value.problems) == 3


def test_duplicate_keys_are_rejected(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text(yaml.safe_dump(BASE, sort_keys=False) + "name: again\n")
    with pytest.raises(JobError) as info:
        load_job(path)
    assert any("name: duplicate key" in p for p in info.value.problems)


def test_yaml_syntax_error_has_a_position(tmp_path, cli):
    path = tmp_path / "broken.yaml"
    path.write_text("version: 1\nname: [unclosed\n")
    result = cli("check", path)
    assert result.code == 2 and "broken.yaml:" in result.err and "not valid YAML" in result.err


def test_image_symlink_to_a_directory_is_refused(tmp_path):
    (tmp_path / "pic.png").symlink_to(tmp_path)
    with pytest.raises(JobError) as info:
        load_job(write_job(tmp_path, mutate(target={"image": "pic.png"})))
    assert "target.image: pic.png: is not a regular file" in info.value.problems[0]


def test_unreadable_image_is_refused(tmp_path):
    (tmp_path / "pic.png").write_bytes(b"not an image at all")
    with pytest.raises(JobError) as info:
        load_job(write_job(tmp_path, mutate(target={"image": "pic.png"})))
    assert "OpenCV cannot read it" in info.value.problems[0]


def test_absurd_image_size_is_refused_before_decoding(tmp_path):
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
    header = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 40000, 40000, 8, 0, 0, 0, 0))
    (tmp_path / "huge.png").write_bytes(header + chunk(b"IEND", b""))
    with pytest.raises(JobError) as info:
        load_job(write_job(tmp_path, mutate(target={"image": "huge.png"})))
    assert "40000 x 40000 pixels is too large" in info.value.problems[0]


def test_large_image_is_downsampled_with_a_warning(tmp_path):
    from ergoplan.density import compile_density
    image = np.full((100, 5000), 255, np.uint8)
    image[:, :2500] = 0
    cv2.imwrite(str(tmp_path / "wide.png"), image)
    density = compile_density(load_job(write_job(tmp_path, mutate(target={"image": "wide.png"}))))
    assert any("downsampled" in w for w in density.warnings)


def test_area_coverage_gives_the_duration(tmp_path):
    data = mutate(dimpling__duration_s=DELETE, dimpling__area_coverage=0.054)
    job = load_job(write_job(tmp_path, data))
    area = job.effective_region.area
    dimples = 0.054 * area / (math.pi * 0.17 ** 2 / 4)
    assert job.dimpling.duration_s == math.ceil(dimples / (2 * 3.9))
    assert job.budget().area_coverage == pytest.approx(0.054, rel=1e-3)


def test_paper_budget_one_robot_100_minutes(tmp_path):
    data = mutate(robots__count=1, robots__start=[[150, 150, 0]], dimpling__duration_s=6000)
    budget = load_job(write_job(tmp_path, data)).budget()
    assert budget.expected_dimples == 23400          # the paper: "approximately 20 thousand"


def test_defaults_are_filled_and_start_poses_spread(tmp_path):
    job = load_job(write_job(tmp_path, mutate(robots__count=4, robots__start=DELETE)))
    assert job.robots.diameter_mm == 75 and job.plan.communication == "full"
    assert job.safe_region.margin_mm == 2
    assert job.robots.headroom_fraction == 0.85 and job.robots.clearance_mm == 5
    assert job.plan.refine_sweeps == 1
    assert load_job(write_job(tmp_path, mutate(plan__refine_sweeps=3))).plan.refine_sweeps == 3
    a = job.acceptance
    assert (a.min_placed_fraction, a.max_as_built_ratio, a.max_tracking_p95_mm) == (0.98, 1.5, 1.0)
    starts = np.array([s[:2] for s in job.robots.start])
    assert len(starts) == 4
    gaps = [np.hypot(*(starts[i] - starts[j])) for i in range(4) for j in range(i)]
    assert min(gaps) >= 75
    region = job.effective_region
    from shapely.geometry import Point
    assert all(region.contains(Point(*p)) for p in starts)


def test_body_on_workpiece_shrinks_the_tool_region_with_a_warning(tmp_path):
    data = mutate(safe_region__polygon=[[0, 0], [300, 0], [300, 300], [0, 300]])
    job = load_job(write_job(tmp_path, data))
    assert job.effective_region.bounds == pytest.approx((37.5 + 2, 37.5 + 2, 262.5 - 2, 262.5 - 2))
    assert any("removes" in w for w in job.warnings)


def test_job_hash_covers_the_image_bytes(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((20, 20), np.uint8))
    path = write_job(tmp_path, mutate(target={"image": "a.png"}))
    first = load_job(path).job_hash
    cv2.imwrite(str(tmp_path / "a.png"), np.full((20, 20), 9, np.uint8))
    assert load_job(path).job_hash != first
