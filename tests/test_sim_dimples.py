"""Position-synchronized dimpling against the plan folder: the firmware's planned dimple points are
the planner's (robot-<id>-dimples.csv), and every planned dimple's fate is in the as-built log."""

import io

import numpy as np

from ergofw import dimpler, planfile
from ergofw import log as fwlog
from ergoplan.sim.conditions import Conditions
from ergoplan.sim.runner import simulate
from ergoplan.sim.synthetic import plan_from_trajectories, wander_trajectory


def test_firmware_planned_points_equal_the_plan_folders_csv(tmp_path):
    a = wander_trajectory((120, 250, 0.3), 20, (40, 40, 230, 460), seed=1)
    b = wander_trajectory((380, 250, 2.5), 20, (270, 40, 460, 460), seed=2)
    on = [np.arange(len(a[0])) % 17 > 4, np.ones(len(b[0]), bool)]      # tool off now and then
    plan = plan_from_trajectories([a, b], 500, 500, tool_on=on, rate_hz=3.9, folder=tmp_path / "p.plan")
    model = plan.manifest["robot_model"]
    for entry in plan.manifest["robots"]:
        rid = entry["id"]
        data = (tmp_path / "p.plan" / entry["files"]["binary"]["name"]).read_bytes()
        reader = planfile.PlanReader(io.BytesIO(data), rid)
        dp = dimpler.DimplePlan(reader, 3.9, model["tool_offset_mm"])
        got, n = [], dp.first
        while True:
            nxt = dp.next_from(n)
            if nxt is None:
                break
            got.append((dp.t_ms(nxt[0]), nxt[1], nxt[2]))
            n = nxt[0] + 1
        csv = np.loadtxt(tmp_path / "p.plan" / f"robot-{rid}-dimples.csv", delimiter=",", skiprows=1, ndmin=2)
        got = np.array(got)
        assert len(got) == len(csv) and len(csv) > 50
        assert np.abs(np.round(got[:, 0]) - csv[:, 0]).max() <= 1        # t_ms, rounded as in the file
        assert np.abs(got[:, 1:] - csv[:, 1:]).max() < 1e-3               # float32 records, 3 decimals in the CSV


def test_every_planned_dimple_has_a_logged_fate():
    a = wander_trajectory((120, 250, 0.3), 30, (40, 40, 230, 460), seed=1)
    b = wander_trajectory((380, 250, 2.5), 30, (270, 40, 460, 460), seed=2)
    plan = plan_from_trajectories([a, b], 500, 500)
    run = simulate(plan, Conditions(), seed=1)
    for r, planned in zip(run.robots, plan.robots):
        lg = fwlog.decode_log(r.log_bytes)
        assert lg.version == fwlog.LOG_VERSION
        index = sorted(f[1] for f in lg.fates)
        assert len(index) == len(set(index)) == len(planned.dimples)     # each exactly once
        placed = [f for f in lg.fates if f[2] in (dimpler.FATE_PLACED, dimpler.FATE_MADE_UP)]
        assert len(placed) == len(lg.dimples) == len(r.placed)
        assert len(placed) >= 0.97 * len(planned.dimples)
        assert max(f[3] for f in placed) <= 1.5                            # within the position tolerance
        # the placed points of the fates are the logged dimples, and each is near its planned point
        fx = np.array([(f[4], f[5]) for f in placed])
        assert np.abs(np.sort(fx, 0) - np.sort(r.logged, 0)).max() < 1e-3
        assert np.percentile(np.hypot(*(r.placed[:, 1:] - r.aimed).T), 95) < 1.5


def test_a_tool_that_strikes_late_is_aimed_at_its_predicted_impact():
    """A cam tool strikes 60 ms after the command: the firmware judges the predicted impact point
    p + v x lead (tool_lead_ms, as calibrated), and the dimples land where planned; judged at the
    tool point now, they land a lead's travel (~1-4 mm) along the path."""
    a = wander_trajectory((120, 250, 0.3), 30, (40, 40, 230, 460), seed=1)
    b = wander_trajectory((380, 250, 2.5), 30, (270, 40, 460, 460), seed=2)
    plan = plan_from_trajectories([a, b], 500, 500)

    def aim_p95(firmware):
        run = simulate(plan, Conditions(tool_latency_ms=60.0, firmware=firmware), seed=1)
        placed = sum(len(r.placed) for r in run.robots)
        assert placed >= 0.97 * sum(len(p.dimples) for p in plan.robots)
        return np.percentile(np.concatenate([np.hypot(*(r.placed[:, 1:] - r.aimed).T) for r in run.robots]), 95)

    assert aim_p95({}) < 1.5
    assert aim_p95({"tool_lead_ms": 0}) > 2.0


def test_the_cam_tool_logs_each_impact_at_its_index_edge():
    a = wander_trajectory((120, 250, 0.3), 30, (40, 40, 230, 460), seed=1)
    b = wander_trajectory((380, 250, 2.5), 30, (270, 40, 460, 460), seed=2)
    plan = plan_from_trajectories([a, b], 500, 500)
    run = simulate(plan, Conditions(tool_latency_ms=60.0), seed=1)
    for r in run.robots:
        lg = fwlog.decode_log(r.log_bytes)
        assert r.faults == 0 and len(lg.dimples) == len(r.placed) > 50
        fired = [f[0] for f in lg.fates if f[2] in (dimpler.FATE_PLACED, dimpler.FATE_MADE_UP)]
        impacts = [d[0] for d in lg.dimples]
        assert all(i - f == 60 for f, i in zip(fired, impacts))  # logged at the index edge, 60 ms later
        # the logged impact is the firmware's estimate of where the tool struck
        assert np.percentile(np.hypot(*(r.logged - r.placed[:, 1:]).T), 95) < 1.5


def test_the_as_built_reader_carries_the_fates(tmp_path):
    from ergoplan.sim.runner import write_run
    from ergoplan.verify.asbuilt import read_logs

    a = wander_trajectory((120, 250, 0.3), 20, (40, 40, 230, 460), seed=1)
    plan = plan_from_trajectories([a], 500, 500)
    run = simulate(plan, Conditions(), seed=2)
    write_run(run, tmp_path)
    log = read_logs(tmp_path)[1]
    assert log.fates.shape == (len(plan.robots[0].dimples), 6)
    placed = np.isin(log.fates[:, 2], (dimpler.FATE_PLACED, dimpler.FATE_MADE_UP))
    assert placed.sum() == len(log.dimples)
