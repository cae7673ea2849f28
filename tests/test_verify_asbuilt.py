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


def write_bumped_binary_logs(plan, folder, held_s=3.0, at_s=2.0, version=2):
    """Binary logs of robots that follow the plan exactly but stop for held_s at plan time at_s (as
    while recovering from a bump): the plan clock holds there, so afterwards the run time is ahead
    of the plan time by held_s. version=1 writes what the old firmware wrote: run times only."""
    import struct

    folder.mkdir(parents=True, exist_ok=True)
    for r in scene_robots():
        binary = (plan / f"robot-{r.robot_id}.bin").read_bytes()
        entries = []
        t, pose, d = logged(r)
        for ti, (x, y, h) in zip(t, pose):
            if ti < at_s:
                entries.append((fwlog.KIND_POSE, fwlog.MODE_TRACK, h, ti, ti, x, y))
                continue
            if not entries or entries[-1][1] == fwlog.MODE_TRACK and entries[-1][4] < at_s:
                for k in range(int(held_s / 0.05)):      # stopped on the spot, recovering
                    entries.append((fwlog.KIND_POSE, fwlog.MODE_RECOVER, h, at_s + 0.05 * k, ti, x, y))
            entries.append((fwlog.KIND_POSE, fwlog.MODE_TRACK, h, ti + held_s, ti, x, y))
        for ti, x, y in d:
            tp = ti / 1000.0
            entries.append((fwlog.KIND_DIMPLE, 0, 0.0, tp + (held_s if tp >= at_s else 0.0), tp, x, y))
        entries.sort(key=lambda e: e[3])
        if version == 2:
            writer = fwlog.LogWriter(io.BytesIO(), r.robot_id, bytes.fromhex(sha256(binary)))
            for kind, flags, h, run_s, plan_s, x, y in entries:
                writer.plan_ms = int(round(plan_s * 1000))
                if kind == fwlog.KIND_POSE:
                    writer.pose(int(round(run_s * 1000)), x, y, h, flags)
                else:
                    writer.dimple(int(round(run_s * 1000)), x, y, flags)
            writer.flush()
            data = writer.stream.getvalue()
        else:
            data = struct.pack(fwlog.LOG_HEADER_FMT, fwlog.LOG_MAGIC, 1, fwlog.LOG_HEADER_SIZE, fwlog.ENTRY_SIZE_V1,
                               r.robot_id, bytes.fromhex(sha256(binary)))
            for kind, flags, h, run_s, plan_s, x, y in entries:
                aux = int(h * fwlog.HEADING_SCALE) if kind == fwlog.KIND_POSE else 0
                data += struct.pack(fwlog.ENTRY_FMT_V1, kind, flags, aux, int(round(run_s * 1000)), x, y)
        (folder / f"robot-{r.robot_id}.log").write_bytes(data)


def test_tracking_is_measured_at_the_logged_plan_clock(plan, tmp_path):
    """After a bump the plan clock lags the run time: poses and dimples are compared with the plan at
    the plan time the firmware logged, not at the run time (which would count the lag as error)."""
    write_bumped_binary_logs(plan, tmp_path / "v2")
    report = run_checks(plan, as_built=tmp_path / "v2")
    tracking = report.check("as-built.tracking")
    assert tracking.figure < 1e-3, tracking.detail
    assert "away from the plan" in tracking.detail            # the held poses, reported beside the figure
    assert report.check("as-built.off-plan-dimples").figure == 0
    logs = read_logs(tmp_path / "v2")
    assert logs[1].pose_plan_ms is not None and logs[1].pose_mode is not None

    # the same run logged by the version-1 firmware (run times only): still read, but the lag shows as error
    write_bumped_binary_logs(plan, tmp_path / "v1", version=1)
    old = run_checks(plan, as_built=tmp_path / "v1")
    assert any("no plan clock" in n for n in read_logs(tmp_path / "v1")[1].notes)
    assert old.check("as-built.tracking").figure > 50.0      # 3 s behind at 30 mm/s on a 40 mm circle
    assert old.check("as-built.off-plan-dimples").figure > 0


def test_csv_logs_may_carry_the_plan_clock(plan, tmp_path):
    folder = tmp_path / "logs"
    folder.mkdir()
    for r in scene_robots():
        t, pose, d = logged(r)
        lag = np.where(t >= 2.0, 3000, 0)
        rows = "\n".join(f"{int(round(ti * 1000)) + g},{x:.4f},{y:.4f},{h:.6f},{int(round(ti * 1000))}"
                         for ti, g, (x, y, h) in zip(t, lag, pose))
        (folder / f"robot-{r.robot_id}-poses.csv").write_text("t_ms,x_mm,y_mm,heading_rad,plan_ms\n" + rows + "\n")
        drows = "\n".join(f"{int(ti) + (3000 if ti >= 2000 else 0)},{x:.4f},{y:.4f},{int(ti)}" for ti, x, y in d)
        (folder / f"robot-{r.robot_id}-dimples.csv").write_text("t_ms,x_mm,y_mm,plan_ms\n" + drows + "\n")
    report = run_checks(plan, as_built=folder)
    assert report.check("as-built.tracking").figure < 1e-3
    assert report.check("as-built.off-plan-dimples").figure == 0


# ---------------------------------------------------------------- gates: placed fraction, metric ratio, tracking

def write_logs_missing(folder, robots, missing: dict, jitter_mm: float = 0.0, seed: int = 3):
    """CSV logs that follow the plan, without the dimples listed per robot (indices into its plan), the
    others moved by jitter_mm in a random direction."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    kept = {}
    for r in robots:
        t, pose, d = logged(r)
        rows = "\n".join(f"{int(round(ti * 1000))},{x:.4f},{y:.4f},{h:.6f}" for ti, (x, y, h) in zip(t, pose))
        (folder / f"robot-{r.robot_id}-poses.csv").write_text("t_ms,x_mm,y_mm,heading_rad\n" + rows + "\n")
        d = np.delete(d, missing.get(r.robot_id, []), axis=0)
        angle = rng.uniform(0, 2 * np.pi, len(d))
        d[:, 1:3] += jitter_mm * np.column_stack([np.cos(angle), np.sin(angle)])
        kept[r.robot_id] = d
        drows = "\n".join(f"{int(ti)},{x:.4f},{y:.4f}" for ti, x, y in d)
        (folder / f"robot-{r.robot_id}-dimples.csv").write_text("t_ms,x_mm,y_mm\n" + drows + "\n")
    return kept


def test_missed_dimples_are_counted_and_gate_the_placed_fraction(plan, tmp_path):
    robots = scene_robots()
    total = sum(len(r.dimples) for r in robots)
    missing = {1: [10, 20, 21, 22], 2: [15, 30]}          # on the circle, 7.7 mm from their neighbours
    kept = write_logs_missing(tmp_path / "logs", robots, missing, jitter_mm=1.5)
    report = run_checks(plan, as_built=tmp_path / "logs")
    placed = report.check("as-built.placed-fraction")
    assert placed.figure == pytest.approx((total - 6) / total)
    assert placed.passed is ((total - 6) / total >= 0.98)
    assert f"{total - 6} of {total}" in placed.detail and "6 missed" in placed.detail
    named = {(w.robots[0], round(w.x_mm, 3), round(w.y_mm, 3)) for w in placed.items}
    expected = {(r.robot_id, round(float(r.dimples[j, 1]), 3), round(float(r.dimples[j, 2]), 3))
                for r in robots for j in missing.get(r.robot_id, [])}
    assert named == expected
    missed = report.pictures.missed_dimples
    assert len(missed) == 6 and len(report.pictures.planned_dimples) == total
    # the dimples moved 1.5 mm are placed within the 2 mm tolerance, not within 1 mm
    tight = run_checks(plan, as_built=tmp_path / "logs", overrides={"on_plan_mm": 1.0})
    assert tight.check("as-built.placed-fraction").figure == 0.0
    loose = run_checks(plan, as_built=tmp_path / "logs", overrides={"min_placed_fraction": 0.5})
    assert loose.check("as-built.placed-fraction").passed
    # the metric ratio: an independent sum over the dimples (the scene's own target, K = 8)
    from ergoplan.ergodic import FourierBasis, coefficient_sums, density_coefficients, ergodic_metric
    from ergoplan.verify.synthetic import scene_region, scene_target

    basis = FourierBasis(8, 300.0, 300.0)
    phi = density_coefficients(scene_target(scene_region()), basis)

    def metric(xy):
        return ergodic_metric(coefficient_sums(xy, basis) / len(xy), phi, basis)

    planned_xy = np.concatenate([r.dimples[:, 1:3] for r in robots])
    built_xy = np.concatenate([d[:, 1:3] for d in kept.values()])
    ratio = report.check("as-built.metric-ratio")
    assert ratio.figure == pytest.approx(metric(built_xy) / metric(planned_xy), rel=1e-6)
    assert ratio.passed is (ratio.figure <= 1.5)


def test_one_logged_dimple_places_one_planned_dimple():
    from ergoplan.verify.asbuilt import match_dimples

    planned = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0]])
    logged = np.array([[0.5, 0.0], [10.0, 3.0], [1.2, 0.0]])
    fates = match_dimples(planned, logged, 2.0)
    assert sorted(fates[:2].tolist()) == [0, 2] and fates[2] == -1      # (10, 3) is 3 mm from (10, 0)
    # a greedy nearest match would leave one of these two unplaced; a maximum matching places both
    planned = np.array([[0.0, 0.0], [1.9, 0.0]])
    logged = np.array([[1.0, 0.0], [3.5, 0.0]])
    assert sorted(match_dimples(planned, logged, 2.0).tolist()) == [0, 1]
    assert match_dimples(planned, np.zeros((0, 2)), 2.0).tolist() == [-1, -1]


def test_the_placed_fraction_takes_the_firmwares_fates_when_the_log_has_them():
    """One seam, RobotLog.fates: a planned dimple is placed when the firmware logged it placed or made up
    within the tolerance, whatever other dimples lie near it; without fates the matching decides."""
    from ergoplan.verify.asbuilt import RobotLog, planned_dimple_fates

    planned = np.array([[0.0, 0.0, 0.0], [500.0, 10.0, 0.0], [1000.0, 20.0, 0.0], [1500.0, 30.0, 0.0]])
    dimples = np.array([[0.0, 0.3, 0.0], [520.0, 10.2, 0.0], [1500.0, 20.5, 0.0]])
    poses = np.array([[0.0, 0.0, 0.0, 0.0], [1000.0, 1.0, 0.0, 0.0]])
    # [t_ms, index, fate, error_mm, x, y]: 0 placed, 1 made up, 2 logged missed (a logged dimple is near it
    # all the same), 3 placed but 4 mm away (beyond the 2 mm tolerance); no fate: missed
    fates = np.array([[0.0, 0, 1, 0.3, 0.3, 0.0], [1500.0, 1, 2, 0.2, 10.2, 0.0], [1000.0, 2, 3, 2.5, 20.0, 2.5],
                      [1600.0, 3, 1, 4.0, 34.0, 0.0]])
    log = RobotLog(1, poses, dimples, "x", fates=fates)
    assert planned_dimple_fates(planned, log, 2.0, 2.0).tolist() == [0, 1, -1, -1]
    log = RobotLog(1, poses, dimples, "x", fates=fates[:1])       # a run cut short: no fates after the first
    assert planned_dimple_fates(planned, log, 2.0, 2.0).tolist() == [0, -1, -1, -1]
    log = RobotLog(1, poses, dimples, "x")                         # no fates (a v2 log, CSV): matched
    assert planned_dimple_fates(planned, log, 2.0, 2.0).tolist() == [0, 1, 2, -1]


def test_a_fate_names_its_dimple_by_the_firing_instant_not_by_its_row():
    """Stipple and raster plans leave the tool off at some instants: the firmware's fate for instant n
    belongs to the planned dimple at n / rate_hz, whatever its row in the dimple file."""
    from ergoplan.verify.asbuilt import RobotLog, planned_dimple_fates

    rate_hz = 3.9
    instants = np.array([15, 25, 47, 54])
    planned = np.column_stack([np.rint(instants * 1000.0 / rate_hz), [10.0, 20.0, 30.0, 40.0], np.zeros(4)])
    dimples = np.array([[3846.0, 10.1, 0.0], [12051.0, 30.2, 0.0]])
    poses = np.array([[0.0, 0.0, 0.0, 0.0], [14000.0, 1.0, 0.0, 0.0]])
    fates = np.array([[3846.0, 15, 1, 0.1, 10.1, 0.0], [6410.0, 25, 3, 3.0, 23.0, 0.0],
                      [12051.0, 47, 1, 0.2, 30.2, 0.0], [13846.0, 2, 1, 0.0, 30.0, 0.0]])  # instant 2: no dimple
    log = RobotLog(1, poses, dimples, "x", fates=fates)
    assert planned_dimple_fates(planned, log, 2.0, rate_hz).tolist() == [0, -1, 1, -1]


def test_the_gates_fail_through_the_cli_and_can_be_overridden(plan, tmp_path, cli):
    robots = scene_robots()
    write_logs_missing(tmp_path / "missing", robots, {1: list(range(0, 40, 2))})
    result = cli("verify", plan, "--as-built", tmp_path / "missing", "--json")
    assert result.code == 1
    doc = result.json()
    assert "as-built.placed-fraction" in doc["failed"]
    assert doc["thresholds"]["min_placed_fraction"] == 0.98
    ok = cli("verify", plan, "--as-built", tmp_path / "missing", "--json", "--min-placed-fraction", "0.5",
             "--max-as-built-ratio", "100")
    assert ok.code == 0, ok.json()["failed"]

    write_csv_logs(tmp_path / "shifted", robots, {2: (0.0, 3.0)})
    result = cli("verify", plan, "--as-built", tmp_path / "shifted", "--json", "--on-plan-mm", "3.5")
    assert result.code == 1 and result.json()["failed"] == ["as-built.tracking"]
    tracking = next(c for c in result.json()["checks"] if c["name"] == "as-built.tracking")
    assert tracking["threshold"] == 1.0
    assert cli("verify", plan, "--as-built", tmp_path / "shifted", "--on-plan-mm", "3.5",
               "--max-tracking-p95-mm", "3.5").code == 0
    bad = cli("verify", plan, "--as-built", tmp_path / "shifted", "--min-placed-fraction", "1.5")
    assert bad.code == 2 and "--min-placed-fraction" in bad.err and len(bad.err.strip().splitlines()) == 1


def test_the_report_shows_planned_and_as_built_dimples(plan, tmp_path, cli):
    write_logs_missing(tmp_path / "logs", scene_robots(), {1: [10, 20]})
    result = cli("verify", plan, "--as-built", tmp_path / "logs", "--report", tmp_path / "report", "--json")
    assert next(c for c in result.json()["checks"] if c["name"] == "as-built.placed-fraction")["items"]
    assert (tmp_path / "report" / "dimples.png").stat().st_size > 0
    assert "dimples.png" in (tmp_path / "report" / "report.html").read_text()
