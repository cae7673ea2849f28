"""`verify --as-built`: logs read in both layouts, checked like the plan, compared with it."""

import io

import numpy as np
import pytest

from ergofw import log as fwlog
from ergoplan.errors import InputError
from ergoplan.plan import sha256
from ergoplan.verify import run_checks
from ergoplan.verify.asbuilt import read_logs
from ergoplan.verify.motion import Motion
from ergoplan.verify.synthetic import scene_plan, scene_robots


@pytest.fixture(scope="module")
def plan(tmp_path_factory):
    folder = tmp_path_factory.mktemp("asbuilt") / "scene.plan"
    scene_plan(folder)
    return folder


def logged(robot, shift_mm=(0.0, 0.0), every_s=0.05):
    """Poses sampled along the planned path (plus a shift) and the planned dimples (shifted too)."""
    m = Motion.from_records(robot.robot_id, robot.records, 100, (0.0, 0.0))
    t = np.arange(0.0, m.end_s + 1e-9, every_s)
    pose = m.pose_at(*m.index_at(t))
    pose[:, :2] += shift_mm
    d = robot.dimples.copy()
    d[:, 1:3] += shift_mm
    return t, pose, d


def write_csv_logs(folder, robots, shifts=None):
    folder.mkdir(parents=True, exist_ok=True)
    for r in robots:
        t, pose, d = logged(r, (shifts or {}).get(r.robot_id, (0.0, 0.0)))
        rows = "\n".join(f"{int(round(ti * 1000))},{x:.4f},{y:.4f},{h:.6f}" for ti, (x, y, h) in zip(t, pose))
        (folder / f"robot-{r.robot_id}-poses.csv").write_text("t_ms,x_mm,y_mm,heading_rad\n" + rows + "\n")
        drows = "\n".join(f"{int(ti)},{x:.4f},{y:.4f}" for ti, x, y in d)
        (folder / f"robot-{r.robot_id}-dimples.csv").write_text("t_ms,x_mm,y_mm\n" + drows + "\n")


def test_logs_that_follow_the_plan_pass(plan, tmp_path):
    write_csv_logs(tmp_path / "logs", scene_robots())
    report = run_checks(plan, as_built=tmp_path / "logs")
    assert report.passed, [c.to_dict() for c in report.failures]
    tracking = report.check("as-built.tracking")
    assert tracking.figure < 1e-3
    assert report.check("as-built.off-plan-dimples").figure == 0
    # logged at 50 ms, straight between poses: a chord of the 40 mm circle bulges 1.5 mm / 40 * ... < 0.01 mm
    assert report.check("as-built.safety.tool-path").figure == pytest.approx(
        report.check("safety.tool-path").figure, abs=0.01)
    assert report.check("as-built.coverage.dimple-metric").figure == pytest.approx(
        report.check("coverage.dimple-metric").figure, rel=1e-4)
    assert report.pictures.source == "as-built"


def test_a_shifted_robot_shows_its_tracking_error_and_off_plan_dimples(plan, tmp_path):
    robots = scene_robots()
    write_csv_logs(tmp_path / "logs", robots, {2: (0.0, 3.0)})
    report = run_checks(plan, as_built=tmp_path / "logs")
    tracking = report.check("as-built.tracking")
    assert tracking.where.robots == (2,) and tracking.where.value == pytest.approx(3.0, abs=1e-3)
    assert "median" in tracking.detail
    off = report.check("as-built.off-plan-dimples")
    assert off.figure == len(robots[1].dimples)                   # every robot-2 dimple is 3 mm off (> 2 mm)
    assert run_checks(plan, as_built=tmp_path / "logs", overrides={"on_plan_mm": 3.5}).check(
        "as-built.off-plan-dimples").figure == 0


def test_a_logged_dimple_in_the_keep_out_fails(plan, tmp_path):
    robots = scene_robots()
    write_csv_logs(tmp_path / "logs", robots)
    path = tmp_path / "logs" / "robot-1-dimples.csv"
    path.write_text(path.read_text() + "5000,150.0,150.0\n")
    report = run_checks(plan, as_built=tmp_path / "logs")
    check = report.check("as-built.safety.dimples")
    assert not check.passed and check.figure == pytest.approx(-12.0, abs=1e-6)
    assert report.check("safety.dimples").passed                  # the plan itself was fine


def test_a_missing_robot_log_fails(plan, tmp_path):
    write_csv_logs(tmp_path / "logs", scene_robots()[:1])
    report = run_checks(plan, as_built=tmp_path / "logs")
    check = report.check("as-built.logs")
    assert not check.passed and check.items[0].robots == (2,)


def test_the_firmware_binary_log_is_read(plan, tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    robots = scene_robots()
    for r in robots:
        buf = io.BytesIO()
        binary = (plan / f"robot-{r.robot_id}.bin").read_bytes()
        writer = fwlog.LogWriter(buf, r.robot_id, bytes.fromhex(sha256(binary)))
        t, pose, d = logged(r)
        for ti, (x, y, h) in zip(t, pose):
            writer.pose(int(round(ti * 1000)), x, y, h, fwlog.MODE_TRACK)
        for ti, x, y in d:
            writer.dimple(int(ti), x, y)
        writer.flush()
        (folder / f"robot{r.robot_id}-run.log").write_bytes(buf.getvalue() + b"\x01\x02")   # a partial entry
    logs = read_logs(folder)
    assert sorted(logs) == [1, 2] and logs[1].notes and logs[1].plan_sha256
    report = run_checks(plan, as_built=folder)
    assert report.check("as-built.logs").passed
    assert report.check("as-built.tracking").figure < 1e-3        # heading stored to 1e-4 rad, positions float32
    # a log of another plan is caught (the plan SHA-256 sits at bytes 12..44 of the header)
    data = (folder / "robot1-run.log").read_bytes()
    (folder / "robot1-run.log").write_bytes(data[:12] + b"\x11" * 32 + data[44:])
    check = run_checks(plan, as_built=folder).check("as-built.logs")
    assert not check.passed and "different plan" in check.detail


def test_unusable_log_folders_are_input_errors(plan, tmp_path):
    with pytest.raises(InputError):
        run_checks(plan, as_built=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError):
        run_checks(plan, as_built=tmp_path / "empty")
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "robot-1-poses.csv").write_text("time,x,y\n1,2,3\n")
    with pytest.raises(InputError, match="header"):
        run_checks(plan, as_built=tmp_path / "bad")


def test_cli_as_built(plan, tmp_path, cli):
    write_csv_logs(tmp_path / "logs", scene_robots())
    result = cli("verify", plan, "--as-built", tmp_path / "logs", "--json")
    assert result.code == 0, result.err
    names = [c["name"] for c in result.json()["checks"]]
    assert "as-built.tracking" in names and "as-built.robots.separation" in names
    assert cli("verify", plan, "--as-built", tmp_path / "none").code == 2
