"""`ergoplan replan`: the rest of a job from the robots' poses, the placed dimples as history."""

import dataclasses
import math
import hashlib
import io

import numpy as np
import pytest

from ergofw import log as fwlog
from ergofw import planfile
from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
from ergoplan.plan import load_plan
from ergoplan.pipeline import planner_for
from ergoplan.planners.dimple_gate import gated
from ergoplan.replan import METHODS, continuation_problem
from ergoplan.verify.synthetic import circle_commands, robot_from_commands, scene_plan, scene_robots

CUT_S = 4.0


def long_robots(step_s=0.1):
    """The scene's two robots, five times round their circles (42 s each)."""
    cmds = circle_commands(40.0, 30.0, 5, step_s)
    return [robot_from_commands(1, (100.0, 45.0, 0.0), cmds, step_s),
            robot_from_commands(2, (200.0, 255.0, np.pi), cmds, step_s)]


def partial_logs(plan, folder, robots=None, cut_s=CUT_S):
    """Each robot's log as if it had run its plan to cut_s and stopped: poses and dimples up to then."""
    folder.mkdir()
    placed = {}
    for r in robots or scene_robots():
        binary = (plan / f"robot-{r.robot_id}.bin").read_bytes()
        buf = io.BytesIO()
        writer = fwlog.LogWriter(buf, r.robot_id, hashlib.sha256(binary).digest())
        t = r.records["t_ms"]
        for rec in r.records[t <= cut_s * 1000]:
            writer.pose(int(rec["t_ms"]), float(rec["x_mm"]), float(rec["y_mm"]), float(rec["heading_rad"]),
                        fwlog.MODE_TRACK)
        d = r.dimples[r.dimples[:, 0] <= cut_s * 1000]
        for ti, x, y in d:
            writer.dimple(int(ti), x, y)
        writer.flush()
        (folder / f"robot-{r.robot_id}.log").write_bytes(buf.getvalue())
        placed[r.robot_id] = d[:, 1:3]
    return placed


def test_replan_without_a_lost_robot_plans_the_rest_from_where_the_other_is(cli, tmp_path):
    parent = tmp_path / "scene.plan"
    manifest = scene_plan(parent)
    logs = tmp_path / "logs"
    placed = partial_logs(parent, logs)
    out = tmp_path / "rest.plan"
    result = cli("replan", parent, "--as-built", logs, "--robots", "1", "-o", out, "--json")
    assert result.code == 0, result.err
    doc = result.json()
    new = load_plan(out)
    assert new.manifest["parent_plan_id"] == manifest["plan_id"] == doc["parent_plan_id"]
    assert {e["robot"]: e["sha256"] for e in new.manifest["continues_logs"]} == {
        rid: hashlib.sha256((logs / f"robot-{rid}.log").read_bytes()).hexdigest() for rid in (1, 2)}
    assert [int(r["id"]) for r in new.manifest["robots"]] == [1]
    planned = sum(int(r["dimples"]) for r in manifest["robots"])
    n_placed = sum(len(p) for p in placed.values())
    assert doc["placed_dimples"] == n_placed and doc["remaining_dimples"] == planned - n_placed
    assert 0.7 * doc["remaining_dimples"] <= doc["planned_dimples"] <= 1.1 * doc["remaining_dimples"]
    # robot 1's new plan starts where its log ends, and its binary is its own
    binary = (out / "robot-1.bin").read_bytes()
    head = planfile.decode_header(binary[:planfile.HEADER_SIZE])
    assert head.robot_id == 1
    first = new.robots[0].records[0]
    last = scene_robots()[0].records
    last = last[last["t_ms"] <= CUT_S * 1000][-1]
    assert abs(first["x_mm"] - last["x_mm"]) < 1e-3 and abs(first["y_mm"] - last["y_mm"]) < 1e-3


@pytest.mark.parametrize("method", METHODS)
def test_the_placed_dimples_as_history_bring_the_union_closer_to_the_target(tmp_path, method):
    """Each robot placed its first 15 s on its own circle: planned with that history, the rest goes
    elsewhere; planned without it, it covers the circles' surroundings again (measured: smc 0.015 against
    0.034)."""
    parent = tmp_path / "long.plan"
    scene_plan(parent, long_robots())
    logs = tmp_path / "logs"
    placed = np.concatenate(list(partial_logs(parent, logs, long_robots(), 15.0).values()))
    problem, kept, _plan, _logs, _s = continuation_problem(parent, logs, [1, 2])
    planner = planner_for(method)

    def union_metric(p):
        result = planner(p)
        new = np.concatenate([t.dimples[:, 1:3] for t in result.trajectories])
        return ergodic_metric(point_coefficients(np.concatenate([placed, new]), p.basis), p.phi_k, p.basis)

    with_history = union_metric(problem)
    without = union_metric(dataclasses.replace(problem, prior_coefficients=None, prior_time_s=0.0))
    assert with_history < 0.7 * without, (with_history, without)


def test_a_gated_continuation_counts_the_placed_dimples(cli, tmp_path):
    """`replan --dimple-gate`: the gate judges the union with what was placed (the problem's prior
    points; measured 0.0043 at 2K against 0.019 ungated and 0.038 for a gate blind to them, which
    lifts the tool on twice as many steps); off by default, as the parent's job says."""
    parent = tmp_path / "long.plan"
    scene_plan(parent, long_robots())
    logs = tmp_path / "logs"
    placed = np.concatenate(list(partial_logs(parent, logs, long_robots(), 15.0).values()))
    problem, *_ = continuation_problem(parent, logs, [1, 2])
    assert np.allclose(problem.prior_points, placed, atol=1e-3)
    result = planner_for("smc")(problem)
    basis = FourierBasis(2 * problem.basis.K, problem.width_mm, problem.height_mm)
    phi = density_coefficients(problem.target_density, basis)

    def union(trajectories):
        new = np.concatenate([t.dimples[:, 1:3] for t in trajectories])
        return ergodic_metric(point_coefficients(np.concatenate([placed, new]), basis), phi, basis)

    aware, _ = gated(problem, result.trajectories)
    blind, _ = gated(dataclasses.replace(problem, prior_points=None), result.trajectories)
    assert union(aware) < 0.5 * union(result.trajectories)
    assert union(aware) < 0.5 * union(blind)         # blind, it lifts what completes the union
    assert sum(len(t.dimples) for t in aware) > sum(len(t.dimples) for t in blind)

    runs = {}
    for name, flags in (("plain", ()), ("gate", ("--dimple-gate",))):
        out = tmp_path / f"{name}.plan"
        done = cli("replan", parent, "--as-built", logs, "-o", out, "--method", "smc", *flags, "--json")
        assert done.code == 0, done.err
        runs[name] = done.json()
    assert runs["plain"]["dimple_gate"] is False and runs["gate"]["dimple_gate"] is True
    assert runs["gate"]["planned_dimples"] < runs["plain"]["planned_dimples"]
    assert load_plan(tmp_path / "gate.plan").manifest["continuation"]["dimple_gate"] is True


def test_replan_bad_input_is_one_line_exit_2(cli, tmp_path):
    parent = tmp_path / "scene.plan"
    scene_plan(parent)
    logs = tmp_path / "logs"
    partial_logs(parent, logs)
    bad = cli("replan", parent, "--as-built", logs, "--robots", "one", "-o", tmp_path / "x.plan")
    assert bad.code == 2 and "--robots 'one'" in bad.err and bad.err.count("\n") == 1
    (logs / "robot-2.log").unlink()
    gone = cli("replan", parent, "--as-built", logs, "--robots", "1,2", "-o", tmp_path / "x.plan")
    assert gone.code == 2 and "robot 2 has no log" in gone.err and not (tmp_path / "x.plan").exists()


def test_a_robot_left_standing_is_cut_out_of_the_region_the_others_plan_in():
    from shapely.geometry import Point, box

    from ergoplan.replan import standing_obstacles

    region = box(0, 0, 500, 500)
    lost = [np.array([250.0, 250.0, 0.0])]
    far = np.array([[100.0, 100.0, 0.0]])
    cut, obstacles = standing_obstacles(region, lost, far, 75.0, 5.0, (0.0, 0.0))
    assert obstacles == [{"x_mm": 250.0, "y_mm": 250.0, "radius_mm": 80.0}]
    assert abs(region.area - cut.area - math.pi * 80.0 ** 2) < 0.01 * math.pi * 80.0 ** 2
    assert not cut.contains(Point(250 + 79, 250)) and cut.contains(Point(250 + 81, 250))
    near = np.array([[250.0 + 60.0, 250.0, 0.0]])  # a kept robot already 60 mm away: it must stay outside
    cut, obstacles = standing_obstacles(region, lost, near, 75.0, 5.0, (0.0, 0.0))
    assert obstacles[0]["radius_mm"] == 59.0 and cut.contains(Point(*near[0, :2]))
