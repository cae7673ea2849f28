"""The dimple gate: greedy removal on the dimple metric, checked against direct recomputation (each
removal's figure, local optimality by brute force), on a planned path, and through the CLI."""

import json

import numpy as np
import pytest
import yaml

from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
from ergoplan.planners import smc
from ergoplan.planners.base import problem_from_polygons, wheel_speeds
from ergoplan.planners.dimple_gate import gate_units, gated

from test_planner_stipple import SQUARE, STIPPLE_JOB, ring_density


def metric_of(points, phi, basis):
    return ergodic_metric(point_coefficients(points, basis), phi, basis)


@pytest.mark.parametrize("per_unit", [1, 3])
def test_the_gate_lowers_the_metric_and_no_single_removal_would_lower_it_further(per_unit):
    rng = np.random.default_rng(4)
    W, H = 300.0, 200.0
    basis = FourierBasis(10, W, H)
    phi = density_coefficients(ring_density(60)[:40], basis)
    points = rng.uniform([0, 0], [W, H], (240, 2))
    unit = np.arange(len(points)) // per_unit          # several instants in one step
    keep = gate_units(points, unit, phi, basis)
    kept = points[keep[unit]]
    before, after = metric_of(points, phi, basis), metric_of(kept, phi, basis)
    assert 0 < len(kept) < len(points)
    assert after < 0.5 * before
    for u in np.flatnonzero(keep):                     # brute force: every further removal
        rest = points[keep[unit] & (unit != u)]
        assert metric_of(rest, phi, basis) >= after * (1 - 1e-9)


def test_with_fixed_points_the_gate_judges_the_union_and_never_removes_them():
    """Points placed before (a continuation's history) on the ring's left half: the gate keeps the new
    points that complete the union, which a gate blind to them would judge otherwise."""
    rng = np.random.default_rng(5)
    W, H = 300.0, 200.0
    basis = FourierBasis(10, W, H)
    phi = density_coefficients(ring_density(60)[:40], basis)
    fixed = rng.uniform([0, 0], [W / 2, H], (150, 2))
    points = rng.uniform([0, 0], [W, H], (200, 2))
    unit = np.arange(len(points))
    keep = gate_units(points, unit, phi, basis, fixed)
    blind = gate_units(points, unit, phi, basis)
    union = np.concatenate([fixed, points[keep]])
    after = metric_of(union, phi, basis)
    assert after < metric_of(np.concatenate([fixed, points[blind]]), phi, basis)
    assert after < 0.6 * metric_of(np.concatenate([fixed, points]), phi, basis)
    assert not np.array_equal(keep, blind)
    for u in np.flatnonzero(keep):                     # brute force on the union
        rest = np.concatenate([fixed, points[keep & (unit != u)]])
        assert metric_of(rest, phi, basis) >= after * (1 - 1e-9)


def test_a_gated_plan_keeps_its_paths_and_fires_a_subset_nearer_the_target():
    problem = problem_from_polygons(500, 500, SQUARE, density=ring_density(), K=8, n_robots=2, duration_s=60.0,
                                    start_poses=[[100, 100, 0.0], [400, 400, 3.0]])
    result = smc.plan(problem)
    trajectories, dropped = gated(problem, result.trajectories)
    basis = FourierBasis(16, 500, 500)
    phi = density_coefficients(ring_density(), basis)
    every = np.concatenate([t.dimples[:, 1:3] for t in result.trajectories])
    kept = np.concatenate([t.dimples[:, 1:3] for t in trajectories])
    assert dropped > 0 and len(kept) == len(every) - dropped
    assert metric_of(kept, phi, basis) < metric_of(every, phi, basis)
    for before, after in zip(result.trajectories, trajectories):
        assert np.array_equal(before.pose, after.pose)
        assert np.allclose(wheel_speeds(before, problem.robot), wheel_speeds(after, problem.robot), atol=1e-9)
        assert not np.any(after.tool_on & ~before.tool_on)           # the gate only lifts the tool
        lifted = before.dimples[~np.isin(before.dimples[:, 0], after.dimples[:, 0])]
        assert len(lifted) + len(after.dimples) == len(before.dimples)
        assert np.isin(after.dimples[:, 0], before.dimples[:, 0]).all()   # the same instants, a subset


def write_job(tmp_path, name, **plan):
    data = json.loads(json.dumps(STIPPLE_JOB))
    data["plan"].update(method="raster", **plan)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_the_job_switches_the_gate_on_and_plans_stay_byte_identical(tmp_path, cli):
    plain, gate = write_job(tmp_path, "plain"), write_job(tmp_path, "gate", dimple_gate=True)
    for job, name in ((plain, "plain.plan"), (gate, "a.plan"), (gate, "b.plan")):
        assert cli("compile", job, "-o", tmp_path / name, "--quiet").code == 0
    a = {p.name: p.read_bytes() for p in (tmp_path / "a.plan").iterdir() if p.is_file()}
    b = {p.name: p.read_bytes() for p in (tmp_path / "b.plan").iterdir() if p.is_file()}
    assert {k for k in a if a[k] != b[k]} <= {"build.json"}
    figures = {}
    for name in ("plain.plan", "a.plan"):
        report = cli("verify", tmp_path / name, "--json")
        assert report.code == 0, report.out
        checks = {c["name"]: c["figure"] for c in report.json()["checks"]}
        figures[name] = checks["coverage.dimple-metric"]
    assert figures["a.plan"] < figures["plain.plan"]


def test_a_gate_that_is_not_true_or_false_is_refused_naming_the_field(tmp_path, cli):
    result = cli("compile", write_job(tmp_path, "bad", dimple_gate="yes"), "-o", tmp_path / "x.plan", "--quiet")
    assert result.code == 2
    assert "dimple_gate" in result.err and "Traceback" not in result.err
    assert not (tmp_path / "x.plan").exists()


def test_the_command_line_switch_overrides_the_job(tmp_path, cli):
    job = write_job(tmp_path, "plain")
    dimples = {}
    for name, flags in (("plain.plan", ()), ("gated.plan", ("--dimple-gate",))):
        assert cli("compile", job, "-o", tmp_path / name, "--quiet", *flags).code == 0
        manifest = json.loads((tmp_path / name / "manifest.json").read_text())
        dimples[name] = manifest["metrics"]["dimples"]
        assert manifest["job"]["resolved"]["plan"].get("dimple_gate", False) == bool(flags)
    assert 0 < dimples["gated.plan"] < dimples["plain.plan"]
