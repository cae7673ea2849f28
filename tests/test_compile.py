"""`ergoplan compile` end to end on short jobs: files, determinism, atomicity, clear errors."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from shapely.geometry import Point

from ergoplan.ergodic import FourierBasis, coefficient_sums, density_coefficients, ergodic_metric
from ergoplan.plan import decode_binary, decode_csv, load_plan

JOBS = Path(__file__).resolve().parent.parent / "jobs"

SHORT = {
    "version": 1, "name": "short",
    "workpiece": {"width_mm": 300, "height_mm": 300},
    "target": {"gradient": {"direction_deg": 0, "low": 0.2, "high": 1.0}},
    "safe_region": {"polygon": [[20, 20], [280, 20], [280, 280], [20, 280]],
                    "holes": [[[130, 130], [170, 130], [170, 170], [130, 170]]], "margin_mm": 2},
    "robots": {"count": 2, "start": [[80, 80, 0], [220, 220, 180]]},
    "dimpling": {"rate_hz": 3.9, "duration_s": 6},
    "plan": {"fourier_terms": 6, "timestep_s": 0.2, "horizon_s": 2.0, "execute_s": 1.0, "seed": 3},
}


def short_job(tmp_path, **plan):
    data = json.loads(json.dumps(SHORT))
    data["plan"].update(plan)
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_compile_writes_a_consistent_plan_folder(tmp_path, cli):
    job = short_job(tmp_path)
    out = tmp_path / "a.plan"
    result = cli("compile", job, "-o", out, "--quiet", "--json", "--no-verify")
    assert result.code == 0, result.err
    summary = result.json()
    plan = load_plan(out)
    assert summary["plan_id"] == plan.plan_id
    assert [r.robot_id for r in plan.robots] == [1, 2]
    region = plan.region
    for entry, robot in zip(plan.manifest["robots"], plan.robots):
        assert entry["records"] == len(robot.records) == 31
        _, _, _, records = decode_binary((out / entry["files"]["binary"]["name"]).read_bytes())
        assert decode_csv((out / entry["files"]["csv"]["name"]).read_bytes()).tobytes() == records.tobytes()
        assert all(region.contains(Point(x, y)) for _, x, y in robot.dimples)
        assert len(robot.dimples) == entry["dimples"]
    assert summary["dimples"] == sum(len(r.dimples) for r in plan.robots) > 0
    assert plan.manifest["job"]["name"] == "short" and plan.manifest["fourier"]["K"] == 6


def test_same_job_and_seed_give_byte_identical_files(tmp_path, cli):
    job = short_job(tmp_path)
    for name in ("a.plan", "b.plan"):
        assert cli("compile", job, "-o", tmp_path / name, "--quiet", "--no-verify").code == 0
    a = {p.name: p.read_bytes() for p in (tmp_path / "a.plan").iterdir() if p.is_file()}
    b = {p.name: p.read_bytes() for p in (tmp_path / "b.plan").iterdir() if p.is_file()}
    assert a.keys() == b.keys()
    assert {k for k in a if a[k] != b[k]} <= {"build.json"}


def test_existing_output_needs_overwrite(tmp_path, cli):
    job = short_job(tmp_path)
    out = tmp_path / "a.plan"
    out.mkdir()
    result = cli("compile", job, "-o", out, "--quiet")
    assert result.code == 2 and "--overwrite" in result.err


def interrupting_planner(after_s: float):
    """A stand-in for pipeline.planner_for whose planner raises KeyboardInterrupt (Ctrl-C) once
    after_s of robot time are planned."""
    import ergoplan.pipeline as pipeline

    real = pipeline.planner_for

    def planner_for(method, *args):
        plan = real(method, *args)

        def run(problem, progress=None, output=None):
            def progress_then_interrupt(done_s, total_s, metric):
                if done_s >= after_s:
                    raise KeyboardInterrupt
            return plan(problem, progress=progress_then_interrupt, output=output)
        return run
    return planner_for


def test_interrupted_compile_leaves_no_output_folder(tmp_path, cli, monkeypatch):
    import ergoplan.pipeline as pipeline

    monkeypatch.setattr(pipeline, "planner_for", interrupting_planner(2.0))
    result = cli("compile", short_job(tmp_path), "-o", tmp_path / "a.plan", "--quiet")
    assert result.code == 130
    assert not (tmp_path / "a.plan").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["short.yaml"]


def test_resumed_compile_writes_the_same_files(tmp_path, cli, monkeypatch):
    """Interrupted after 3 s of robot time, with only the first round's checkpoint kept (the files
    ran on past it), then `--resume`: the files are cut back to the checkpoint and end as those of an
    uninterrupted compile, and the partial folder is gone."""
    import ergoplan.pipeline as pipeline
    from ergoplan.planners import ergodic

    job = short_job(tmp_path)
    assert cli("compile", job, "-o", tmp_path / "whole.plan", "--quiet", "--no-verify").code == 0
    save = ergodic.save_checkpoint
    saves = []

    def save_once(*args):
        saves.append(args[2].rnd)
        if len(saves) == 1:
            save(*args)

    partial = tmp_path / "a.plan.partial"
    with monkeypatch.context() as patch:
        patch.setattr(pipeline, "planner_for", interrupting_planner(3.0))
        patch.setattr(ergodic, "save_checkpoint", save_once)
        cut = cli("compile", job, "-o", tmp_path / "a.plan", "--no-verify", "--checkpoint-every", "0")
    assert cut.code == 130 and not (tmp_path / "a.plan").exists()
    assert "kept" in cut.err and "--resume` continues it" in cut.err
    assert (partial / "checkpoint").is_file() and saves[0] < saves[-1]
    ran_on = (partial / "robot-1.bin").stat().st_size
    resumed = cli("compile", job, "-o", tmp_path / "a.plan", "--quiet", "--no-verify", "--resume")
    assert resumed.code == 0, resumed.err
    assert not partial.exists()
    whole_records = (tmp_path / "whole.plan" / "robot-1.bin").stat().st_size
    assert ran_on < whole_records
    for name in sorted(p.name for p in (tmp_path / "whole.plan").iterdir() if p.is_file()):
        if name != "build.json":
            assert (tmp_path / "a.plan" / name).read_bytes() == (tmp_path / "whole.plan" / name).read_bytes(), name


def test_resume_without_a_checkpoint_is_a_clear_error(tmp_path, cli):
    result = cli("compile", short_job(tmp_path), "-o", tmp_path / "a.plan", "--quiet", "--resume")
    assert result.code == 2 and "no checkpoint to resume from" in result.err and "Traceback" not in result.err
    result = cli("compile", short_job(tmp_path), "-o", tmp_path / "b.plan", "--quiet", "--resume", "--method", "smc")
    assert result.code == 2 and "--resume is for the ergodic planner" in result.err


def test_tool_starting_in_a_hole_is_a_clear_error(tmp_path, cli):
    data = json.loads(json.dumps(SHORT))
    data["robots"]["start"] = [[150, 150, 0], [220, 220, 180]]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    result = cli("compile", path, "-o", tmp_path / "x.plan", "--quiet")
    assert result.code == 2
    assert "robot 1" in result.err and "hole" in result.err
    assert "Traceback" not in result.err
    assert not (tmp_path / "x.plan").exists()


def test_overrides_from_the_command_line(tmp_path, cli):
    result = cli("compile", short_job(tmp_path), "-o", tmp_path / "a.plan", "--quiet", "--json", "--no-verify",
                 "--comm", "none", "--robots", "3", "--duration", "3", "--refine", "0")
    assert result.code == 0, result.err
    summary = result.json()
    assert summary["communication"] == "none" and len(summary["robots"]) == 3
    assert all(r["records"] == 16 for r in summary["robots"])
    manifest = json.loads((tmp_path / "a.plan" / "manifest.json").read_text())
    assert manifest["job"]["resolved"]["plan"]["refine_sweeps"] == 0
    bad = cli("compile", short_job(tmp_path), "-o", tmp_path / "b.plan", "--quiet", "--refine", "-1")
    assert bad.code == 2 and "--refine" in bad.err and not (tmp_path / "b.plan").exists()


def _job_with_acceptance(tmp_path, name, **acceptance):
    data = json.loads(json.dumps(SHORT))
    data["acceptance"] = acceptance
    job = tmp_path / f"{name}.yaml"
    job.write_text(yaml.safe_dump(data, sort_keys=False))
    return job


def test_compile_runs_the_verify_gate_and_exits_1_when_a_check_fails(tmp_path, cli):
    """Without --no-verify compile runs the gate: an unreachable metric threshold fails the plan (exit 1),
    and the same job with a threshold just above the plan's own metric, recomputed here from its files,
    passes (exit 0)."""
    strict = cli("compile", _job_with_acceptance(tmp_path, "strict", max_ergodic_metric=1e-12),
                 "-o", tmp_path / "s.plan", "--quiet", "--json")
    assert strict.code == 1, strict.err
    checks = {c["name"]: c for c in strict.json()["verify"]["checks"]}
    failed = [name for name, c in checks.items() if c["status"] == "FAIL"]
    assert failed == ["coverage.dimple-metric"], failed
    assert (tmp_path / "s.plan" / "report" / "report.html").is_file()

    plan = load_plan(tmp_path / "s.plan")
    basis = FourierBasis(plan.fourier_terms, plan.width_mm, plan.height_mm)
    xy = np.concatenate([r.dimples[:, 1:3] for r in plan.robots])
    metric = ergodic_metric(coefficient_sums(xy, basis) / len(xy), density_coefficients(plan.target, basis), basis)
    assert checks["coverage.dimple-metric"]["figure"] == pytest.approx(metric, rel=1e-6)
    assert checks["coverage.dimple-metric"]["threshold"] == 1e-12

    reachable = cli("compile", _job_with_acceptance(tmp_path, "reachable", max_ergodic_metric=1.05 * metric),
                    "-o", tmp_path / "r.plan", "--quiet", "--json")
    assert reachable.code == 0, reachable.err
    verdict = reachable.json()["verify"]
    assert verdict["passed"] and all(c["status"] != "FAIL" for c in verdict["checks"])
    again = {c["name"]: c for c in verdict["checks"]}["coverage.dimple-metric"]
    assert again["figure"] == pytest.approx(metric, rel=1e-6) and again["threshold"] == pytest.approx(1.05 * metric)


def test_an_unknown_planner_is_an_input_error():
    import pytest

    from ergoplan.errors import InputError
    from ergoplan.pipeline import PLANNERS, planner_for
    with pytest.raises(InputError, match="'stippel': not a planner; expected one of ergodic, smc, raster, stipple"):
        planner_for("stippel")
    assert sorted(PLANNERS) == ["ergodic", "raster", "smc", "stipple"]


def test_version(cli):
    from ergoplan import __version__
    result = cli("--version")
    assert result.code == 0 and result.out.startswith(f"ergoplan {__version__} (CasADi ")


@pytest.mark.parametrize("method", ["ergodic", "smc", "raster"])
def test_every_planner_keeps_the_headroom(tmp_path, cli, method):
    data = json.loads(json.dumps(SHORT))
    data["robots"].update(headroom_fraction=0.6, clearance_mm=4.0)
    data["plan"]["method"] = method
    if method == "raster":          # its lawnmower rows need the sheet without the keep-out, and the time
        data["safe_region"]["holes"] = []
        data["dimpling"]["duration_s"] = 40
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    result = cli("compile", path, "-o", tmp_path / "a.plan", "--quiet", "--json")
    assert result.code in (0, 1), result.err
    plan = load_plan(tmp_path / "a.plan")
    model = plan.manifest["robot_model"]
    assert model["headroom_fraction"] == 0.6 and model["clearance_mm"] == 4.0
    b = model["wheel_base_mm"]
    for robot in plan.robots:
        rec = robot.records
        v, w = rec["speed_mm_s"].astype(float), rec["turn_rad_s"].astype(float)
        wheels = np.stack([v - 0.5 * w * b, v + 0.5 * w * b], 1)
        step_s = np.diff(rec["t_ms"].astype(float)) / 1000.0
        accel = np.abs(np.diff(np.vstack([np.zeros((1, 2)), wheels]), axis=0)).max(1) / np.r_[step_s[:1], step_s]
        assert np.abs(wheels).max() <= 0.6 * model["max_wheel_speed_mm_s"] * (1 + 1e-5)
        assert accel.max() <= 0.6 * model["max_accel_mm_s2"] * (1 + 1e-5)
    checks = {c["name"]: c for c in result.json()["verify"]["checks"]}
    assert checks["dynamics.wheel-speed"]["passed"] and checks["dynamics.wheel-accel"]["passed"]
    assert checks["dynamics.wheel-speed"]["threshold"] == pytest.approx(0.6 * 75.0)
    assert checks["dynamics.wheel-accel"]["threshold"] == pytest.approx(0.6 * 200.0)
    assert checks["robots.separation"]["threshold"] == 4.0


def test_the_planning_problem_carries_the_headroom_and_the_clearance(tmp_path):
    from ergoplan.density import compile_density
    from ergoplan.job import load_job
    from ergoplan.pipeline import build_problem

    data = json.loads(json.dumps(SHORT))
    data["robots"].update(headroom_fraction=0.7, clearance_mm=9.0, max_wheel_speed_mm_s=80)
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    job = load_job(path)
    problem = build_problem(job, compile_density(job))
    assert problem.robot.max_wheel_speed_mm_s == pytest.approx(0.7 * 80)
    assert problem.robot.max_accel_mm_s2 == pytest.approx(0.7 * 200)
    assert problem.separation_mm == pytest.approx(75 + 9.0)


def test_compile_reports_the_rows_the_raster_cannot_reach(tmp_path, cli):
    """An island of the safe region no robot starts in: compile warns with the rows and mm of row not
    covered, and the JSON summary counts them (the planner's own record of the same job); a job the
    raster covers whole has no such warning and zeros."""
    from ergoplan.density import compile_density
    from ergoplan.job import load_job
    from ergoplan.pipeline import build_problem
    from ergoplan.planners import raster

    data = json.loads(json.dumps(SHORT))
    data["safe_region"] = {"polygon": [[40, 40], [260, 40], [260, 130], [151.5, 130], [151.5, 170], [260, 170],
                                       [260, 260], [40, 260], [40, 170], [148.5, 170], [148.5, 130], [40, 130]],
                           "holes": [], "margin_mm": 2}          # two lobes; the margin cuts the 3 mm neck
    data["robots"].update(count=1, start=[[60, 60, 0]])
    data["plan"]["method"] = "raster"
    data["dimpling"]["duration_s"] = 40
    path = tmp_path / "island.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    result = cli("compile", path, "-o", tmp_path / "a.plan", "--json", "--no-verify")
    assert result.code == 0, result.err
    job = load_job(path)
    planned = raster.plan(build_problem(job, compile_density(job)))
    assert planned.unreached_rows >= 2 and all(u.start_mm[1] > 170 for u in planned.unreached)
    summary = result.json()
    assert summary["unreached_rows"] == planned.unreached_rows
    assert summary["unreached_mm"] == pytest.approx(planned.unreached_mm, abs=1e-3)
    warnings = [line for line in result.err.splitlines() if "not covered" in line]
    assert warnings == [f"warning: raster: {planned.unreached_rows} rows, {planned.unreached_mm:.1f} mm of row not "
                        "covered (no robot starts in its part of the region: "
                        f"{planned.unreached_rows} rows, {planned.unreached_mm:.1f} mm of row)"]
    assert "unreached" not in json.loads((tmp_path / "a.plan" / "manifest.json").read_text())

    data["safe_region"] = {"polygon": [[20, 20], [280, 20], [280, 280], [20, 280]], "holes": [], "margin_mm": 2}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    result = cli("compile", path, "-o", tmp_path / "b.plan", "--json", "--no-verify")
    assert result.code == 0, result.err
    assert "not covered" not in result.err
    assert result.json()["unreached_rows"] == 0 and result.json()["unreached_mm"] == 0
    assert result.json()["unreached_dimples"] == 0


def test_the_manifest_carries_every_solver_count(tmp_path, cli, monkeypatch):
    """The manifest's "solver" record is the planner's counts, whole: its solves and IPOPT iterations
    are those of the NLP's solve calls, counted here around them (in this process: no solver processes);
    no wall time in it."""
    import ergoplan.planners.ergodic as ergodic
    from ergoplan.planners._nlp import HorizonNlp
    from ergoplan.planners.pool import InlinePool
    from ergoplan.planners.stats import COUNTS

    calls = {"solves": 0, "iterations": 0}
    solve = HorizonNlp.solve

    def counted(self, *args, **kwargs):
        answer = solve(self, *args, **kwargs)
        calls["solves"] += 1
        calls["iterations"] += int(answer.iterations)
        return answer

    monkeypatch.setattr(HorizonNlp, "solve", counted)
    monkeypatch.setattr(ergodic, "make_pool", lambda problem, settings, stepper, *rest: InlinePool(stepper))
    out = tmp_path / "a.plan"
    result = cli("compile", short_job(tmp_path), "-o", out, "--quiet", "--no-verify")
    assert result.code == 0, result.err
    solver = load_plan(out).manifest["solver"]
    assert list(solver) == list(COUNTS)
    assert solver["solves"] == calls["solves"] >= 2 * 6          # two robots, six rounds
    assert solver["iterations"] == calls["iterations"] > solver["solves"]
    assert solver["failures"] == solver["fallbacks_shift"] + solver["fallbacks_stop"]


def test_a_compile_builds_the_effective_region_once(tmp_path, cli, monkeypatch):
    """The tool region is built while the job is validated and handed on (job -> density -> plan): a
    counter around the builder, wherever a module holds it, sees one call in a whole compile and verify."""
    import sys

    import ergoplan.region

    built = []
    original = ergoplan.region.effective_tool_region

    def counting(*args, **kwargs):
        built.append(args)
        return original(*args, **kwargs)

    for name, module in list(sys.modules.items()):
        if name.startswith("ergoplan") and getattr(module, "effective_tool_region", None) is original:
            monkeypatch.setattr(module, "effective_tool_region", counting)
    job = _job_with_acceptance(tmp_path, "lenient", max_ergodic_metric=1.0)     # verify runs and passes
    result = cli("compile", job, "-o", tmp_path / "a.plan", "--quiet", "--json")
    assert result.code == 0, result.err
    assert result.json()["verify"]["passed"]
    assert len(built) == 1
    assert built[0][:3] == (((20.0, 20.0), (280.0, 20.0), (280.0, 280.0), (20.0, 280.0)),
                            (((130.0, 130.0), (170.0, 130.0), (170.0, 170.0), (130.0, 170.0)),), 2.0)
