"""The digital twin: the firmware's own code in closed loop with simulated bodies, camera and contacts."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ergofw import log as fwlog
from ergoplan.sim.conditions import Conditions, conditions_from_dict, noiseless
from ergoplan.sim.metrics import run_metrics
from ergoplan.sim.runner import simulate
from ergoplan.sim.synthetic import plan_from_trajectories, segments_trajectory, wander_trajectory

MAX_WHEEL = 75.0
CONTROL_S = 0.02
# the paper's collision protocol in full (back off, random heading in the half plane, escape, random wait)
# with the schedule shifted; the firmware's default keeps the robots in step instead (tests/test_sim_nocomm.py)
PAPER_PROTOCOL = {"bump_rejoin": "shift", "escape_from": 1, "backoff_ms": 400, "backoff_doublings": 0,
                  "wait_max_ms": 2000, "wait_doublings": 2}


@pytest.fixture(scope="module")
def apart_plan():
    """Two robots wandering in their own halves of a 500 mm sheet: they never meet."""
    a = wander_trajectory((120, 250, 0.3), 30, (40, 40, 230, 460), seed=1)
    b = wander_trajectory((380, 250, 2.5), 30, (270, 40, 460, 460), seed=2)
    return plan_from_trajectories([a, b], 500, 500)


def line(p0, heading, speed, duration_s, step_s=0.2):
    return segments_trajectory((p0[0], p0[1], heading), [(speed, 0.0, int(round(duration_s / step_s)))], step_s)


def test_noiseless_run_places_the_planned_dimples(apart_plan):
    run = simulate(apart_plan, noiseless(), seed=0)
    assert run.contacts == 0
    for r, planned in zip(run.robots, apart_plan.robots):
        assert r.finished and r.bumps == 0 and r.faults == 0
        # position-synchronized: every planned dimple placed, each where the tool point passed its planned
        # point: at most half a control step of travel along the path (the tool fires on the 20 ms grid),
        # plus the wheels' ramps at the acceleration limit where the plan's commands step (start: from rest)
        assert len(r.placed) == len(planned.dimples)
        d = np.hypot(*(r.placed[:, 1:] - r.aimed).T)
        assert d.max() <= 0.5 * MAX_WHEEL * CONTROL_S + 0.1
        assert np.median(d) < 0.25 * MAX_WHEEL * CONTROL_S   # uniform over the half step: a quarter
        # the points aimed at are the plan's dimples (float32 records: ~1e-4 mm)
        assert np.abs(np.sort(r.aimed, axis=0) - np.sort(planned.dimples[:, 1:], axis=0)).max() < 1e-3
        # and the firmware logs what happened (its estimate is the truth here), as float32
        assert np.abs(r.logged - r.placed[:, 1:]).max() < 1e-3
        lg = fwlog.decode_log(r.log_bytes)
        assert len(lg.fates) == len(planned.dimples) and all(f[2] == 1 for f in lg.fates)


def test_default_noise_tracking_stays_bounded(apart_plan):
    run = simulate(apart_plan, Conditions(), seed=3)
    m = run_metrics(apart_plan, run)
    assert m.finished == 2 and m.faults == 0 and m.bumps == 0
    assert m.tracking_error_p95_mm < 2.0 and m.tracking_error_max_mm < 5.0
    assert m.estimate_error_rms_mm < 1.0
    assert m.aim_error_p95_mm < 3.0                     # the firmware's tolerance gate
    assert m.dimples_placed >= 0.97 * m.dimples_planned
    # the dimples converge like the plan's own
    assert m.ergodic_metric_placed == pytest.approx(m.ergodic_metric_planned, rel=0.05)


def test_runs_are_deterministic_per_seed(apart_plan):
    a = simulate(apart_plan, Conditions(), seed=5)
    b = simulate(apart_plan, Conditions(), seed=5)
    c = simulate(apart_plan, Conditions(), seed=6)
    assert [r.log_bytes for r in a.robots] == [r.log_bytes for r in b.robots]
    assert [r.log_bytes for r in a.robots] != [r.log_bytes for r in c.robots]


def test_trials_do_not_depend_on_the_worker_count(tmp_path, apart_plan):
    from ergoplan.sim.trials import run_trials

    folder = tmp_path / "apart.plan"
    plan_from_trajectories([(t[:51], p[:51], v[:51], w[:51]) for t, p, v, w in
                            (wander_trajectory((120, 250, 0.3), 10, (40, 40, 230, 460), seed=1),
                             wander_trajectory((380, 250, 2.5), 10, (270, 40, 460, 460), seed=2))],
                           500, 500, folder=folder)
    one = run_trials(folder, Conditions(), range(3), workers=1)
    two = run_trials(folder, Conditions(), range(3), workers=2)
    assert one.to_dict() == two.to_dict()
    assert len({t.performance for t in one.trials}) == 3


def test_a_collision_triggers_the_protocol_and_the_robot_rejoins():
    """Two robots whose plans cross at 45 degrees at the same moment: bump, de-correlate (the paper's
    protocol), rejoin, finish."""
    a = line((100, 250), 0.0, 30.0, 20)
    th = math.radians(45)
    b = line((250 - 150 * math.cos(th), 250 - 150 * math.sin(th)), th, 30.0, 20)
    plan = plan_from_trajectories([a, b], 500, 500)
    run = simulate(plan, Conditions(firmware=PAPER_PROTOCOL), seed=1)
    assert run.contacts >= 1
    for r in run.robots:
        log = fwlog.decode_log(r.log_bytes)
        codes = [e[1] for e in log.events]
        if fwlog.EV_BUMP not in codes:
            continue
        t_bump = next(e[0] for e in log.events if e[1] == fwlog.EV_BUMP)
        assert fwlog.EV_RECOVERED in codes
        modes = {p[4] for p in log.poses if p[0] > t_bump}
        assert {fwlog.MODE_RECOVER, fwlog.MODE_REJOIN, fwlog.MODE_TRACK} <= modes
        # it came back to the plan: finished, and every dimple after the bump on the planned tool point
        assert r.finished and codes[-1] == fwlog.EV_DONE
        after = r.placed[:, 0] > t_bump / 1000.0
        assert after.sum() > 10
        # the gate is on the firmware's estimate (tolerance 3 mm); just after a manoeuvre the estimate
        # itself is off by up to a millimetre
        aim = np.hypot(*(r.placed[after, 1:] - r.aimed[after]).T)
        assert aim.max() < 4.0 and np.median(aim) < 1.0
    assert sum(r.bumps for r in run.robots) >= 1


def test_verify_compares_the_logs_at_the_plan_clock_after_bumps(cli, tmp_path):
    """After a bump the plan clock holds, then skips ahead: the firmware logs it, and verify's tracking
    and off-plan figures compare each pose and dimple with the plan at the logged plan time. (Taken at
    the run time instead, as before, the same logs gave a p95 of 180-280 mm.)"""
    from ergoplan.sim.runner import write_run

    a = line((100, 250), 0.0, 30.0, 10)
    th = math.radians(45)
    b = line((250 - 150 * math.cos(th), 250 - 150 * math.sin(th)), th, 30.0, 10)
    folder = tmp_path / "cross.plan"
    plan_from_trajectories([a, b], 500, 500, folder=folder)
    from ergoplan.plan import load_plan

    run = simulate(load_plan(folder), Conditions(firmware={**PAPER_PROTOCOL, "bump_rejoin": "skip"}), seed=3)
    assert sum(r.bumps for r in run.robots) >= 2
    write_run(run, tmp_path / "logs")
    checks = _as_built_checks(cli, folder, tmp_path / "logs")
    tracking = checks["as-built.tracking"]
    assert tracking["figure"] < 3.0, tracking["detail"]
    assert "away from the plan" in tracking["detail"]
    assert checks["as-built.off-plan-dimples"]["figure"] <= 2


def test_conditions_validation_lists_every_problem():
    from ergoplan.errors import InputError

    with pytest.raises(InputError) as err:
        conditions_from_dict({"camera_rate_hz": 0, "contact": "bounce", "nosie": 1, "firmware": {"damping": "x"}})
    text = "\n".join(err.value.problems)
    for word in ("camera_rate_hz", "bounce", "nosie", "damping"):
        assert word in text


def test_cli_simulate_writes_the_robots_logs(cli, tmp_path):
    folder = tmp_path / "p.plan"
    plan_from_trajectories([line((100, 100), 0.0, 30.0, 6), line((100, 300), 0.0, 30.0, 6)], 500, 500, folder=folder)
    logs = tmp_path / "logs"
    result = cli("simulate", folder, "-o", logs, "--seed", "2", "--json")
    assert result.code == 0, result.err
    doc = result.json()
    assert [r["log"] for r in doc["robots"]] == ["robot-1.log", "robot-2.log"]
    for rid in (1, 2):
        log = fwlog.read_log(logs / f"robot-{rid}.log")
        assert log.robot_id == rid and len(log.dimples) == doc["robots"][rid - 1]["dimples"]
    assert (logs / "simulation.json").is_file()


def test_cli_simulate_rejects_bad_conditions(cli, tmp_path):
    folder = tmp_path / "p.plan"
    plan_from_trajectories([line((100, 100), 0.0, 30.0, 2)], 500, 500, folder=folder)
    bad = tmp_path / "c.yaml"
    bad.write_text("camera_rate_hz: -3\nwheel_slip: lots\n")
    result = cli("simulate", folder, "-o", tmp_path / "logs", "--conditions", bad)
    assert result.code == 2
    lines = [ln for ln in result.err.splitlines() if ln.startswith("ergoplan:")]
    assert len(lines) == 2 and "camera_rate_hz" in lines[0] + lines[1] and "wheel_slip" in lines[0] + lines[1]


def _as_built_checks(cli, plan_folder, logs):
    result = cli("verify", plan_folder, "--as-built", logs, "--json")
    assert result.code in (0, 1), result.err
    return {c["name"]: c for c in result.json()["checks"]}


def test_verify_reads_the_simulated_logs(cli, tmp_path):
    folder = tmp_path / "apart.plan"
    plan_from_trajectories([wander_trajectory((120, 250, 0.3), 15, (40, 40, 230, 460), seed=1),
                            wander_trajectory((380, 250, 2.5), 15, (270, 40, 460, 460), seed=2)],
                           500, 500, folder=folder)
    logs = tmp_path / "logs"
    assert cli("simulate", folder, "-o", logs, "--quiet").code == 0
    checks = _as_built_checks(cli, folder, logs)
    for name in ("as-built.logs", "as-built.safety.dimples", "as-built.safety.tool-path",
                 "as-built.safety.bodies-on-workpiece", "as-built.robots.separation"):
        assert checks[name]["passed"], checks[name]
    assert checks["as-built.tracking"]["figure"] < 3.0          # p95, logged vs planned centre
    assert checks["as-built.off-plan-dimples"]["figure"] <= 2


def test_verify_as_built_on_a_compiled_shipped_job(cli, tmp_path):
    """The shipped club job, compiled for 8 s, simulated, and its logs read back by verify.

    Only the as-built log and safety checks are asserted: the plan's own coverage and separation
    checks are the planner's business (a short plan cannot meet the job's coverage acceptance)."""
    jobs = Path(__file__).resolve().parent.parent / "jobs"
    folder = tmp_path / "club.plan"
    result = cli("compile", jobs / "club.yaml", "--duration", "8", "-o", folder, "--no-verify", "--quiet")
    assert result.code == 0, result.err
    logs = tmp_path / "logs"
    assert cli("simulate", folder, "-o", logs, "--quiet").code == 0
    checks = _as_built_checks(cli, folder, logs)
    for name in ("as-built.logs", "as-built.safety.dimples", "as-built.safety.tool-path",
                 "as-built.safety.bodies-on-workpiece"):
        assert checks[name]["passed"], checks[name]


def _crossing_pair_metrics(modes_seeds):
    """Ergodic metric of the dimples placed on the forced crossing (crossing_pair), per mode and seed,
    and of the plan's own dimples."""
    from ergoplan.ergodic import FourierBasis, density_coefficients, ergodic_metric, point_coefficients
    from ergoplan.sim.synthetic import box_target, crossing_pair

    trajectories, bands = crossing_pair(400.0)
    target = sum(box_target(400.0, 400.0, b) for b in bands)
    plan = plan_from_trajectories(trajectories, 400.0, 400.0, target=target)
    basis = FourierBasis(12, 400.0, 400.0)
    phi = density_coefficients(target, basis)
    planned = ergodic_metric(point_coefficients(np.concatenate([r.dimples[:, 1:] for r in plan.robots]), basis),
                             phi, basis)
    out = {}
    for mode, seeds in modes_seeds.items():
        values = []
        for seed in seeds:
            run = simulate(plan, Conditions(contact=mode, firmware=PAPER_PROTOCOL), seed=seed)
            placed = np.concatenate([r.placed[:, 1:] for r in run.robots])
            values.append(ergodic_metric(point_coefficients(placed, basis), phi, basis))
        out[mode] = float(np.median(values))
    return planned, out


@pytest.mark.slow
def test_decorrelation_resolves_forced_crossings_that_correlated_responses_do_not():
    """Two robots forced to cross at right angles at the same moment, then each rasters its own band
    of a uniform target. With the protocol (independent random headings and waits) the dimples
    converge to the target like the plan's; with plain elastic bounces the robots stay jammed at the
    crossing, and with the firmware's manoeuvre made deterministic (mirror heading, fixed wait) the
    two stay in step and keep meeting: both measurably worse.

    Measured (8 seeds): planned 0.025 (its crossing diagonals are off the target); protocol median
    0.0145 (max 0.028); elastic 0.50 (no robot finished); mirror 0.51 on 6 of 8 seeds (the two meet
    again after every manoeuvre and skip their plans away)."""
    planned, median = _crossing_pair_metrics({"protocol": range(5), "elastic": range(2), "reflect": range(2)})
    assert median["protocol"] < 1.2 * planned
    assert median["elastic"] > 5 * median["protocol"]
    assert median["reflect"] > 5 * median["protocol"]


def test_the_bounce_coverage_study_runs_the_firmwares_protocol():
    from ergoplan.sim.decorrelation import Study, run_study

    study = Study()
    a = run_study(study, "protocol", 3, 30.0)
    assert a.bumps > 0 and len(a.dimples) > 100
    assert np.array_equal(a.dimples, run_study(study, "protocol", 3, 30.0).dimples)
    lo, hi = study.reach
    assert a.dimples[:, 1:].min() >= lo - 1e-9 and a.dimples[:, 1:].max() <= hi + 1e-9
    ghost = run_study(study, "ghost", 3, 30.0)
    assert ghost.contacts == 0 and ghost.bumps == 0
    assert run_study(study, "elastic", 3, 30.0).bumps == 0     # nothing wired to the switches
    with pytest.raises(ValueError):
        run_study(study, "bounce", 3, 1.0)


def test_a_halted_robot_stops_there_and_the_other_goes_on(apart_plan):
    halt_s = 12.0
    whole = simulate(apart_plan, noiseless(), seed=0)
    run = simulate(apart_plan, noiseless(), seed=0, halt_at_s={1: halt_s})
    halted, other = run.robots
    assert not halted.finished and other.finished and whole.robots[0].finished
    assert len(halted.placed) and halted.placed[:, 0].max() <= halt_s
    planned_by_then = np.sum(apart_plan.robots[0].dimples[:, 0] / 1000.0 <= halt_s)
    assert abs(len(halted.placed) - planned_by_then) <= 1
    # standing still after the halt, at the pose it had then
    after = halted.t_s >= halt_s
    assert not after.any() or np.ptp(halted.pose[after, :2], axis=0).max() < 1e-9
    log = fwlog.decode_log(halted.log_bytes)
    assert [e[1] for e in log.events][-1] == fwlog.EV_STOP and len(log.dimples) == len(halted.placed)
    # the other goes on to its plan's end (it may bump into the one left standing: bodies still collide)
    assert other.placed[:, 0].max() > whole.robots[1].placed[:, 0].max() - 1.0


def test_a_robot_left_standing_is_an_obstacle_the_plans_robot_bumps_into():
    """One robot whose line runs through where a lost robot stands: with the body there, the twin counts the
    contact and the firmware's bump protocol runs; without it, the line is clear. Neither the default
    (back off, wait, rejoin at the schedule) nor the paper's protocol (back off, turn to a random heading)
    drives through the standing body. Before the back-off went on while the switch read closed (and
    before the twin gave the firmware its switches to read), the default's 150 ms back-off ended before
    the wheels had reversed, the contact never opened, and the robot pushed the body along its line to
    x = 450 mm with a single bump."""
    plan = plan_from_trajectories([line((100, 250), 0.0, 30.0, 12)], 500, 500)
    clear = simulate(plan, Conditions(), seed=1)
    assert clear.contacts == 0 and clear.robots[0].bumps == 0 and clear.robots[0].pose[:, 0].max() > 450.0
    for firmware in ({}, PAPER_PROTOCOL):
        blocked = simulate(plan, Conditions(firmware=firmware), seed=1, standing=[(300.0, 250.0, 0.0)])
        assert blocked.contacts >= 2 and blocked.robots[0].bumps >= 2
        # it never drove through the standing body: its centre stayed about a body diameter short of it
        assert blocked.robots[0].pose[:, 0].max() < 300.0 - 75.0 + 15.0, firmware
