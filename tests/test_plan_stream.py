"""Plans streamed to their files while planning: the same bytes as the folder built in memory, cut back
and continued exactly on resume, and a planner state that does not grow with the robot time."""

import pickle

import numpy as np
import pytest
from shapely.geometry import box

from ergoplan.errors import InputError
from ergoplan.plan import RobotPlan
from ergoplan.plan_writer import StreamingPlanWriter, build_plan_files, dimples_ms, make_records
from ergoplan.planners import ergodic, raster
from ergoplan.planners.base import problem_from_polygons
from ergoplan.planners.output import PlanOutput
from ergoplan.verify.synthetic import manifest_base

REGION = box(10, 10, 290, 290).difference(box(140, 140, 160, 160))
BASE = manifest_base(300, 300, REGION, K=4, step_ms=200)


def rows(n, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.2
    pose = np.column_stack([100 + np.cumsum(rng.normal(0, 1, n)), 100 + np.cumsum(rng.normal(0, 1, n)),
                            rng.uniform(-4, 4, n)])
    dimples = np.column_stack([t[::3] + 0.05, pose[::3, 0], pose[::3, 1]])
    return t, pose, rng.uniform(-75, 75, n), rng.uniform(-5, 5, n), rng.random(n) > 0.3, dimples


def in_segments(columns, cuts):
    t, pose, speed, turn, tool, dimples = columns
    for a, b in zip(cuts[:-1], cuts[1:]):
        keep = (dimples[:, 0] >= t[a]) & (dimples[:, 0] < (t[b] if b < len(t) else np.inf))
        yield t[a:b], pose[a:b], speed[a:b], turn[a:b], tool[a:b], dimples[keep]


def folder_files(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_streamed_folder_equals_the_folder_built_in_memory(tmp_path):
    robots = {1: rows(90, 0), 2: rows(70, 1)}
    writer = StreamingPlanWriter(tmp_path, [1, 2], 200, REGION)
    for rid, columns in robots.items():
        for segment in in_segments(columns, [0, 5, 6, 40, len(columns[0])]):
            writer.append(rid - 1, *segment)
    manifest = writer.finish(BASE, np.ones((10, 10)))
    whole = [RobotPlan(rid, make_records(*c[:5]), dimples_ms(c[5])) for rid, c in robots.items()]
    expected_manifest, expected = build_plan_files(BASE, whole, np.ones((10, 10)), 200, REGION)
    assert manifest == expected_manifest
    assert folder_files(tmp_path) == expected


def test_restore_cuts_the_files_back_to_the_snapshot(tmp_path):
    columns = rows(80, 2)
    segments = list(in_segments(columns, [0, 20, 40, 60, 80]))
    (tmp_path / "a").mkdir()
    writer = StreamingPlanWriter(tmp_path / "a", [1], 200, REGION)
    writer.append(0, *segments[0])
    snap = pickle.loads(pickle.dumps(writer.snapshot()))
    writer.append(0, *segments[1])
    writer.append(0, *segments[2])          # written past the snapshot, then interrupted
    writer.close_files()
    resumed = StreamingPlanWriter(tmp_path / "a", [1], 200, REGION, fresh=False)
    resumed.restore(snap)
    for segment in segments[1:]:
        resumed.append(0, *segment)
    resumed.finish(BASE, np.ones((10, 10)))
    (tmp_path / "b").mkdir()
    straight = StreamingPlanWriter(tmp_path / "b", [1], 200, REGION)
    for segment in segments:
        straight.append(0, *segment)
    straight.finish(BASE, np.ones((10, 10)))
    assert folder_files(tmp_path / "a") == folder_files(tmp_path / "b")
    (tmp_path / "a" / "robot-1.bin").write_bytes(b"short")
    with pytest.raises(InputError, match="shorter than its checkpoint"):
        StreamingPlanWriter(tmp_path / "a", [1], 200, REGION, fresh=False).restore(snap)


def _problem(duration_s):
    return problem_from_polygons(300, 300, box(20, 20, 280, 280), n_robots=2, duration_s=duration_s, K=6)


@pytest.mark.parametrize("planner", [ergodic.plan, raster.plan], ids=["ergodic", "raster"])
def test_planner_streamed_to_files_writes_what_it_returns_in_memory(tmp_path, planner):
    """Round-by-round segments (their dimples computed per segment) give the records and dimples of the
    whole trajectories built in memory."""
    problem = _problem(12.0)
    in_memory = planner(problem)
    writer = StreamingPlanWriter(tmp_path, [1, 2], 200, problem.region)
    streamed = planner(problem, output=PlanOutput(problem, writer))
    assert streamed.trajectories == ()
    manifest = writer.finish(BASE, np.ones((10, 10)))
    whole = []
    for rid, tr in enumerate(in_memory.trajectories, start=1):
        whole.append(RobotPlan(rid, make_records(tr.t_s, tr.pose, tr.speed_mm_s, tr.turn_rad_s, tr.tool_on),
                               dimples_ms(tr.dimples)))
    assert sum(len(r.dimples) for r in whole) > 20
    expected_manifest, expected = build_plan_files(BASE, whole, np.ones((10, 10)), 200, problem.region)
    assert manifest == expected_manifest and folder_files(tmp_path) == expected
    assert np.array_equal(streamed.dimple_coefficients, in_memory.dimple_coefficients)
    assert np.array_equal(streamed.dimple_counts, [len(tr.dimples) for tr in in_memory.trajectories])


def test_planner_state_does_not_grow_with_robot_time(tmp_path):
    """The checkpoint (the whole state carried between rounds) of a run streamed to files is the same
    size after 4 s and after 16 s of robot time."""
    sizes = []
    for duration_s in (4.0, 16.0):
        folder = tmp_path / f"d{duration_s:g}"
        folder.mkdir()
        problem = _problem(duration_s)
        path = str(folder / "checkpoint")
        writer = StreamingPlanWriter(folder, [1, 2], 200, problem.region)
        ergodic.plan(problem, settings=ergodic.ErgodicSettings(checkpoint=path, checkpoint_every_s=0.0),
                     output=PlanOutput(problem, writer))
        sizes.append(len(pickle.dumps(pickle.load(open(path, "rb"))["state"].__dict__)))
    assert abs(sizes[1] - sizes[0]) < 64, sizes
