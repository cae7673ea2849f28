"""`ergoplan verify`: each check passes on a good plan and fails on one crafted to break it.

Plans are built directly from wheel commands (ergoplan.verify.synthetic) and written with the same
writer compile uses; the scene is a 300 mm sheet with a square keep-out whose effective tool region
is [39.5, 260.5]^2 minus [138, 172]^2 (75 mm robots, 2 mm margin).
"""

import json
import math
import shutil

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString

from ergoplan.errors import InputError
from ergoplan.job import load_job
from ergoplan.plan import RobotPlan
from ergoplan.verify import run_checks
from ergoplan.verify.motion import Motion
from ergoplan.verify.synthetic import (robot_from_commands, scene_plan, scene_region, scene_robots,
                                       scene_target, write_synthetic_plan)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    folder = tmp_path_factory.mktemp("good") / "scene.plan"
    scene_plan(folder)
    return folder


def copy_plan(src, tmp_path):
    dst = tmp_path / "copy.plan"
    shutil.copytree(src, dst)
    return dst


def test_good_plan_passes_every_check(good):
    report = run_checks(good)
    assert report.passed, [c.to_dict() for c in report.failures]
    names = {c.name for c in report.checks}
    for name in ("integrity.manifest", "integrity.files", "integrity.binary", "integrity.csv-twin",
                 "integrity.robot-ids", "integrity.plan-id", "safety.dimples", "safety.tool-path",
                 "safety.bodies-on-workpiece", "dynamics.wheel-speed", "dynamics.wheel-accel",
                 "robots.separation", "coverage.dimple-metric", "coverage.trajectory-metric",
                 "coverage.tv-distance", "task.heterogeneity", "task.area-per-robot", "plan.dimples-on-path"):
        assert name in names
    # the circles keep 5.5 mm from the region (lowest tool y 45 vs edge 39.5) and 7.5 mm of body room
    assert report.check("safety.tool-path").figure == pytest.approx(5.5, abs=2e-3)
    assert report.check("safety.bodies-on-workpiece").figure == pytest.approx(7.5, abs=2e-3)


# ---------------------------------------------------------------- safety

def test_a_dimple_a_tenth_of_a_mm_outside_fails(tmp_path):
    robots = scene_robots()
    d = robots[0].dimples.copy()
    d[5, 1:3] = (39.5 - 0.1, 120.0)            # the region's left edge is x = 39.5
    robots[0] = RobotPlan(1, robots[0].records, d)
    scene_plan(tmp_path / "p", robots)
    report = run_checks(tmp_path / "p")
    check = report.check("safety.dimples")
    assert not check.passed
    assert check.figure == pytest.approx(-0.1, abs=1e-9)
    assert check.where.robots == (1,) and check.where.t_s == pytest.approx(d[5, 0] / 1000)
    assert "outside the safe region" in check.where.note


def cutting_robot(rid=1):
    """Straight at 40 mm/s along x + y = 278 (heading -45 deg), records every 0.5 s at s = -50 ... 50 mm
    from (139, 139): the records at s = +-10 lie 6.1 mm outside the keep-out [138, 172]^2, the chord
    between them cuts its corner 1 mm deep."""
    u = np.array([1.0, -1.0]) / math.sqrt(2)
    start = np.array([139.0, 139.0]) - 50 * u
    return robot_from_commands(rid, (start[0], start[1], -math.pi / 4), [(40.0, 0.0)] * 5, 0.5)


def test_a_path_that_cuts_a_hole_corner_between_two_safe_waypoints_fails(tmp_path):
    region = scene_region()
    robot = cutting_robot()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0, step_ms=500)
    # independent: every record is inside, the straight chord is not
    xy = np.stack([robot.records["x_mm"], robot.records["y_mm"]], 1).astype(float)
    assert shapely.contains_xy(region, xy[:, 0], xy[:, 1]).all()
    assert not region.contains(LineString(xy))
    report = run_checks(tmp_path / "p")
    check = report.check("safety.tool-path")
    assert not check.passed
    assert check.figure == pytest.approx(-1.0, abs=2e-3)          # deepest at (139, 139)
    assert check.where.x_mm == pytest.approx(139.0, abs=0.05) and check.where.y_mm == pytest.approx(139.0, abs=0.05)
    assert check.where.t_s == pytest.approx(1.25, abs=2e-3)
    assert any(w.note == "between records" for w in check.items)
    assert "keep-out" in check.where.note


def test_the_path_between_records_is_the_arc_not_the_chord(tmp_path):
    """One step of 1 s on a 18.17 mm circle: the chord x = 136 keeps 2 mm from the keep-out's edge at
    x = 138, the arc bulges 3 mm to x = 139 and enters it 1 mm deep."""
    c, sag = 20.0, 3.0
    radius = (c * c / 4 + sag * sag) / (2 * sag)
    theta = 2 * math.asin(c / 2 / radius)
    robot = robot_from_commands(1, (136.0, 145.0, math.pi / 2 - theta / 2), [(radius * theta, theta)], 1.0)
    assert robot.records["x_mm"][1] == pytest.approx(136.0, abs=1e-4)
    assert robot.records["y_mm"][1] == pytest.approx(165.0, abs=1e-4)
    region = scene_region()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0, step_ms=1000)
    check = run_checks(tmp_path / "p").check("safety.tool-path")
    assert not check.passed
    assert check.figure == pytest.approx(-1.0, abs=2e-3)
    assert check.where.y_mm == pytest.approx(155.0, abs=0.05)


def test_a_body_leaving_the_sheet_fails(tmp_path):
    # a robot centred 36 mm from the left edge: its 75 mm body overhangs by 1.5 mm, the tool point is fine
    robot = robot_from_commands(1, (36.0, 100.0, math.pi / 2), [(20.0, 0.0)] * 10, 0.1)
    region = shapely.geometry.box(20, 20, 280, 280)
    write_synthetic_plan(tmp_path / "p", [robot], region, np.ones((30, 30)), 300.0, 300.0)
    report = run_checks(tmp_path / "p")
    assert report.check("safety.tool-path").passed
    check = report.check("safety.bodies-on-workpiece")
    assert not check.passed and check.figure == pytest.approx(-1.5, abs=1e-4)


def test_min_safe_margin_is_enforced_and_overridable(good):
    assert not run_checks(good, overrides={"min_safe_margin_mm": 6.0}).check("safety.tool-path").passed
    assert run_checks(good, overrides={"min_safe_margin_mm": 5.0}).check("safety.tool-path").passed


# ---------------------------------------------------------------- dynamics

def straight_robot(top_speed, rid=1):
    ramp = [top_speed * k / 5 for k in range(1, 5)]
    cmds = [(v, 0.0) for v in ramp + [top_speed] * 3 + ramp[::-1]]
    return robot_from_commands(rid, (60.0, 85.0, 0.0), cmds, 0.1)


@pytest.mark.parametrize("factor, passes", [(1.0, True), (1.01, False)])
def test_a_wheel_speed_one_percent_over_fails(tmp_path, factor, passes):
    robot = straight_robot(75.0 * factor)
    region = scene_region()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0)
    check = run_checks(tmp_path / "p").check("dynamics.wheel-speed")
    assert check.passed is passes
    assert check.figure == pytest.approx(75.0 * factor, rel=1e-6)


@pytest.mark.parametrize("top_speed, passes", [(60.0, True), (60.6, False)])
def test_wheel_checks_hold_a_plan_to_its_headroom(tmp_path, top_speed, passes):
    # headroom 0.8 of 75 mm/s and 200 mm/s^2: 60 mm/s and 160 mm/s^2; the ramp's steps are top/5 per 0.1 s
    robot = straight_robot(top_speed)
    region = scene_region()
    model = {"headroom_fraction": 0.8}
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0, robot_model=model)
    report = run_checks(tmp_path / "p")
    speed, accel = report.check("dynamics.wheel-speed"), report.check("dynamics.wheel-accel")
    assert speed.threshold == pytest.approx(0.8 * 75.0) and accel.threshold == pytest.approx(0.8 * 200.0)
    assert speed.passed is passes and speed.figure == pytest.approx(top_speed, rel=1e-6)
    assert accel.figure == pytest.approx(top_speed / 5 / 0.1, rel=1e-5)
    assert accel.passed is (top_speed / 5 / 0.1 <= 160.0 * (1 + 1e-3))
    assert "headroom 0.8 x 75" in speed.detail


def test_a_turn_counts_on_the_outer_wheel(tmp_path):
    # v = 60, w = 1.2 rad/s, b = 29.6 mm: outer wheel 60 + 1.2 * 14.8 = 77.76 > 75
    robot = robot_from_commands(1, (100.0, 100.0, 0.0), [(20.0, 0.4), (40.0, 0.8), (60.0, 1.2), (40.0, 0.8), (20.0, 0.4)], 0.1)
    region = scene_region()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0)
    check = run_checks(tmp_path / "p").check("dynamics.wheel-speed")
    assert not check.passed and check.figure == pytest.approx(60 + 1.2 * 14.8, rel=1e-6)


def test_an_acceleration_over_the_limit_fails(tmp_path):
    # 0.1 s steps, 200 mm/s^2: at most 20 mm/s change per step; a 25 mm/s jump is 250 mm/s^2
    cmds = [(20.0, 0.0), (45.0, 0.0), (40.0, 0.0), (20.0, 0.0)]
    robot = robot_from_commands(1, (60.0, 85.0, 0.0), cmds, 0.1)
    region = scene_region()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0)
    check = run_checks(tmp_path / "p").check("dynamics.wheel-accel")
    assert not check.passed and check.figure == pytest.approx(250.0, rel=1e-5)
    assert check.where.t_s == pytest.approx(0.1)


# ---------------------------------------------------------------- robots

def approaching_robots():
    """Centres 140 mm apart, each drives 36 mm towards the other: 68 mm apart, bodies overlap 7 mm."""
    cmds = [(20.0, 0.0)] * 18
    return [robot_from_commands(1, (60.0, 100.0, 0.0), cmds, 0.1),
            robot_from_commands(2, (200.0, 100.0, math.pi), cmds, 0.1)]


def test_two_robots_overlapping_fail_unless_contacts_are_allowed(tmp_path):
    scene_plan(tmp_path / "p", approaching_robots())
    report = run_checks(tmp_path / "p")
    check = report.check("robots.separation")
    assert not check.passed
    assert check.figure == pytest.approx(68.0 - 75.0, abs=1e-3)
    assert check.where.robots == (1, 2)
    assert check.where.x_mm == pytest.approx(130.0, abs=1e-3) and check.where.y_mm == pytest.approx(100.0, abs=1e-3)
    assert len(check.items) == 1
    # the bodies touch when the centres are 75 mm apart: 140 - 2 * 20 t = 75 at t = 1.625 s
    assert "from 1.60 s" in check.items[0].note
    allowed = run_checks(tmp_path / "p", overrides={"allow_contacts": True}).check("robots.separation")
    assert allowed.passed and allowed.items


def test_separation_is_checked_between_records(tmp_path):
    # two robots crossing paths: at the records they are far apart, the closest pass is mid-step
    r1 = robot_from_commands(1, (100.0, 150.0 - 60.0, math.pi / 2), [(60.0, 0.0)] * 2, 1.0)
    r2 = robot_from_commands(2, (100.0 - 60.0 - 30, 150.0, 0.0), [(60.0, 0.0)] * 2, 1.0)
    region = shapely.geometry.box(10, 10, 290, 290)
    write_synthetic_plan(tmp_path / "p", [r1, r2], region, np.ones((30, 30)), 300.0, 300.0, step_ms=1000)
    check = run_checks(tmp_path / "p").check("robots.separation")
    # independent: positions (100, 90 + 60 t), (10 + 60 t, 150): closest at t = 1.25, distance 90 / sqrt(2) ... min
    t = np.linspace(0, 3, 300001)
    p1 = np.stack([np.full_like(t, 100.0), 90 + 60 * np.minimum(t, 2)], 1)
    p2 = np.stack([10 + 60 * np.minimum(t, 2), np.full_like(t, 150.0)], 1)
    expected = np.hypot(*(p1 - p2).T).min() - 75.0
    assert check.figure == pytest.approx(expected, abs=2e-3)
    assert not check.passed


@pytest.mark.parametrize("clearance_mm, passes", [(0.0, True), (9.9, True), (10.1, False)])
def test_separation_needs_the_clearance(tmp_path, clearance_mm, passes):
    # centres 90 mm apart, each drives 2.5 mm towards the other: 85 mm, a gap of 10 mm between 75 mm bodies
    cmds = [(5.0, 0.0)] * 5
    robots = [robot_from_commands(1, (60.0, 100.0, 0.0), cmds, 0.1),
              robot_from_commands(2, (150.0, 100.0, math.pi), cmds, 0.1)]
    scene_plan(tmp_path / "p", robots, robot_model={"clearance_mm": clearance_mm})
    check = run_checks(tmp_path / "p").check("robots.separation")
    assert check.figure == pytest.approx(90.0 - 2 * 2.5 - 75.0, abs=1e-3)
    assert check.threshold == pytest.approx(clearance_mm)
    assert check.passed is passes and not check.items


# ---------------------------------------------------------------- plan consistency

def test_a_dimple_off_the_path_is_named(tmp_path):
    robots = scene_robots()
    d = robots[1].dimples.copy()
    d[3, 1] += 1.0
    robots[1] = RobotPlan(2, robots[1].records, d)
    scene_plan(tmp_path / "p", robots)
    check = run_checks(tmp_path / "p").check("plan.dimples-on-path")
    assert not check.passed and check.where.robots == (2,) and check.figure == pytest.approx(1.0, abs=0.05)


# ---------------------------------------------------------------- integrity

def flip_byte(path, offset):
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


def failed_names(report):
    return {c.name for c in report.failures}


def test_a_flipped_byte_in_the_records_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    path = plan / "robot-1.bin"
    flip_byte(path, path.stat().st_size - 30)
    report = run_checks(plan)
    assert {"integrity.files", "integrity.binary", "integrity.plan-id"} <= failed_names(report)
    assert "records CRC" in report.check("integrity.binary").detail
    assert report.check("integrity.files").items[0].file == "robot-1.bin"


def test_a_truncated_file_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    path = plan / "robot-2.bin"
    path.write_bytes(path.read_bytes()[:-10])
    report = run_checks(plan)
    assert {"integrity.files", "integrity.binary"} <= failed_names(report)
    assert "bytes, the manifest says" in report.check("integrity.files").detail


def test_a_missing_robot_file_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    (plan / "robot-2.bin").unlink()
    report = run_checks(plan)
    assert {"integrity.files", "integrity.binary", "integrity.plan-id"} <= failed_names(report)
    assert any(w.file == "robot-2.bin" and w.note == "missing" for w in report.check("integrity.files").items)


def test_swapped_robot_files_fail(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    a, b = (plan / "robot-1.bin").read_bytes(), (plan / "robot-2.bin").read_bytes()
    (plan / "robot-1.bin").write_bytes(b)
    (plan / "robot-2.bin").write_bytes(a)
    report = run_checks(plan)
    assert {"integrity.files", "integrity.robot-ids"} <= failed_names(report)
    assert "header says robot 2" in report.check("integrity.robot-ids").detail


def test_a_csv_twin_that_differs_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    lines = (plan / "robot-1.csv").read_text().splitlines()
    fields = lines[5].split(",")
    fields[1] = str(float(fields[1]) + 0.5)
    lines[5] = ",".join(fields)
    (plan / "robot-1.csv").write_text("\n".join(lines) + "\n")
    report = run_checks(plan)
    assert "integrity.csv-twin" in failed_names(report)
    assert "row 4" in report.check("integrity.csv-twin").detail


def test_a_manifest_edited_after_compile_fails_the_plan_id(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    manifest = json.loads((plan / "manifest.json").read_text())
    manifest["acceptance"]["min_safe_margin_mm"] = 0.0
    manifest["robot_model"]["max_wheel_speed_mm_s"] = 500.0     # loosening a limit
    (plan / "manifest.json").write_text(json.dumps(manifest))
    assert failed_names(run_checks(plan)) == {"integrity.plan-id"}


def test_a_manifest_that_does_not_validate_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    manifest = json.loads((plan / "manifest.json").read_text())
    del manifest["robot_model"]
    manifest["robots"][0]["files"]["binary"]["sha256"] = "xyz"
    (plan / "manifest.json").write_text(json.dumps(manifest))
    report = run_checks(plan)
    check = report.check("integrity.manifest")
    assert not check.passed and check.figure == 2
    assert "robot_model" in check.detail


def test_an_unknown_format_version_fails(good, tmp_path):
    plan = copy_plan(good, tmp_path)
    manifest = json.loads((plan / "manifest.json").read_text())
    manifest["format_version"] = 99
    (plan / "manifest.json").write_text(json.dumps(manifest))
    assert "integrity.format-version" in failed_names(run_checks(plan))


@pytest.mark.parametrize("make", ["missing", "empty", "other-json", "bad-json"])
def test_a_folder_that_is_not_a_plan_is_an_input_error(tmp_path, make):
    folder = tmp_path / "x.plan"
    if make != "missing":
        folder.mkdir()
    if make == "other-json":
        (folder / "manifest.json").write_text('{"format": "something-else"}')
    if make == "bad-json":
        (folder / "manifest.json").write_text("{not json")
    with pytest.raises(InputError):
        run_checks(folder)


JOB_YAML = """\
version: 1
name: tiny
workpiece: {width_mm: 300, height_mm: 300}
target: {uniform: true}
robots: {count: 1, diameter_mm: 75, wheel_base_mm: 29.6, max_wheel_speed_mm_s: 75, max_accel_mm_s2: 200}
dimpling: {rate_hz: 3.9, dimple_diameter_mm: 0.17, duration_s: 10}
plan: {fourier_terms: 8, timestep_s: 0.1}
acceptance: {max_ergodic_metric: 1.0, max_tv_distance: 1.0, min_safe_margin_mm: 1.0}
"""


def test_the_job_hash_is_compared_with_job(tmp_path):
    job_file = tmp_path / "tiny.yaml"
    job_file.write_text(JOB_YAML)
    job = load_job(job_file)
    scene_plan(tmp_path / "p", job_hash=job.job_hash, job_name="tiny")
    report = run_checks(tmp_path / "p", job=job)
    assert report.check("integrity.job-hash").passed and report.check("integrity.job-hash").status == "pass"
    assert report.thresholds.source == "job" and report.thresholds.min_safe_margin_mm == 1.0
    job_file.write_text(JOB_YAML.replace("duration_s: 10", "duration_s: 11"))
    other = run_checks(tmp_path / "p", job=load_job(job_file))
    assert failed_names(other) == {"integrity.job-hash"}
    assert run_checks(tmp_path / "p").check("integrity.job-hash").status == "skip"


# ---------------------------------------------------------------- the command

def test_cli_exit_codes_and_json(good, tmp_path, cli):
    ok = cli("verify", good)
    assert ok.code == 0, ok.err
    assert "safety.tool-path" in ok.out and "passed" in ok.out
    doc = cli("verify", good, "--json").json()
    assert doc["passed"] is True and doc["plan_id"]
    check = {c["name"]: c for c in doc["checks"]}["safety.tool-path"]
    assert check["status"] == "pass" and check["compare"] == ">=" and check["unit"] == "mm"
    assert check["where"]["robots"] in ([1], [2])

    bad = cli("verify", good, "--json", "--max-ergodic-metric", "0.001", "--min-safe-margin-mm", "10")
    assert bad.code == 1
    doc = bad.json()
    assert set(doc["failed"]) == {"coverage.dimple-metric", "safety.dimples", "safety.tool-path"}
    assert doc["thresholds"]["max_ergodic_metric"] == 0.001
    assert "ergoplan: 3 checks failed" in bad.err

    plan = copy_plan(good, tmp_path)
    (plan / "robot-2.bin").unlink()
    assert cli("verify", plan).code == 1
    assert cli("verify", tmp_path / "nothing.plan").code == 2
    assert "not a plan folder" in cli("verify", tmp_path / "nothing.plan").err
    assert cli("verify", good, "--max-tv-distance", "2").code == 2


def test_cli_with_contacts_allowed(tmp_path, cli):
    scene_plan(tmp_path / "p", approaching_robots())
    assert cli("verify", tmp_path / "p").code == 1
    assert cli("verify", tmp_path / "p", "--allow-contacts").code == 0


def test_motion_arc_matches_the_planner_kinematics():
    """The verify path integrator and planners.base.step_pose agree on one step."""
    from ergoplan.planners.base import step_pose

    pose = np.array([[10.0, 20.0, 0.3]])
    wheels = np.array([[30.0, 50.0]])
    v, w = 40.0, 20.0 / 29.6
    m = Motion(1, np.zeros(1), np.array([0.2]), pose, np.array([v]), np.array([w]), np.ones(1, bool))
    np.testing.assert_allclose(m.pose_at(np.array([0]), np.array([0.2]))[0],
                               step_pose(pose, wheels, 0.2, 29.6)[0], atol=1e-9)


def test_a_first_command_out_of_reach_from_rest_fails(tmp_path):
    # from rest, 0.1 s steps at 200 mm/s^2 allow 20 mm/s; starting at 30 mm/s is 300 mm/s^2
    robot = robot_from_commands(1, (60.0, 85.0, 0.0), [(30.0, 0.0), (30.0, 0.0), (20.0, 0.0)], 0.1)
    region = scene_region()
    write_synthetic_plan(tmp_path / "p", [robot], region, scene_target(region), 300.0, 300.0)
    check = run_checks(tmp_path / "p").check("dynamics.wheel-accel")
    assert not check.passed and check.figure == pytest.approx(300.0, rel=1e-5)
    assert check.where.t_s == pytest.approx(0.0)


def test_any_flipped_byte_in_any_plan_file_fails_and_names_the_file(tmp_path):
    """Property over 100 random trials: a bit flipped anywhere in manifest, robot files, target or build.json."""
    from ergoplan.plan_writer import build_json_text
    source = tmp_path / "source.plan"
    scene_plan(source)
    (source / "build.json").write_text(build_json_text({"created_utc": "2026-12-17T00:00:00+00:00", "wall_s": 1.5}))
    names = sorted(p.name for p in source.iterdir())
    rng = np.random.default_rng(20)
    for trial in range(100):
        plan = tmp_path / f"t{trial}.plan"
        shutil.copytree(source, plan)
        name = names[rng.integers(len(names))]
        path = plan / name
        flip_byte(path, int(rng.integers(path.stat().st_size)))
        try:
            report = run_checks(plan)
        except InputError as error:
            assert "manifest.json" in str(error), (name, error)
            shutil.rmtree(plan)
            continue
        assert report.failures, name
        named = {w.file for c in report.failures for w in (c.items or ((c.where,) if c.where else ()))}
        assert name in named, (name, [(c.name, c.detail) for c in report.failures])
        shutil.rmtree(plan)


def test_a_symlink_in_a_plan_folder_is_refused(good, tmp_path, cli):
    plan = copy_plan(good, tmp_path)
    target = plan / "robot-1.bin"
    outside = tmp_path / "elsewhere.bin"
    target.rename(outside)
    target.symlink_to(outside)
    result = cli("verify", plan)
    assert result.code == 2 and "robot-1.bin: a symbolic link" in result.err
