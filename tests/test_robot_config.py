"""One source of truth: `ergoplan robot-config` writes each robot's /config.json from the plan, and the
simulator runs each robot from exactly that config."""

import json
import struct
from pathlib import Path

import pytest

from ergofw import config as fw_config
from ergofw import contract, planfile
from ergofw import protocol as P
from ergofw.executive import Executive
from ergoplan.job import load_job
from ergoplan.pipeline import compile_job
from ergoplan.plan import load_plan
from ergoplan.sim import runner
from ergoplan.sim.conditions import Conditions, noiseless
from ergoplan.sim.robot import Actuators, MemoryStore
from ergoplan.errors import InputError
from ergoplan.sim.synthetic import plan_from_trajectories, wander_trajectory

JOBS = Path(__file__).resolve().parent.parent / "jobs"
SHIPPED = sorted(p.stem for p in JOBS.glob("*.yaml"))


@pytest.fixture(scope="module")
def shipped_plans(tmp_path_factory):
    """Every shipped job compiled short (SMC planner, 2 s): the manifests are the jobs'."""
    root = tmp_path_factory.mktemp("shipped")
    plans = {}
    for name in SHIPPED:
        job = load_job(JOBS / f"{name}.yaml", {"dimpling.duration_s": 2})
        compile_job(job, root / f"{name}.plan", method="smc", checkpoint_every_s=None)
        plans[name] = (job, root / f"{name}.plan")
    return plans


def test_there_are_shipped_jobs():
    assert SHIPPED == ["club", "dog", "gradient", "hull-panel"]


@pytest.mark.parametrize("name", SHIPPED)
def test_generated_config_is_the_jobs_robot_and_what_the_simulator_runs(shipped_plans, name, cli, tmp_path):
    job, folder = shipped_plans[name]
    result = cli("robot-config", folder, "-o", tmp_path / "cfg", "--json")
    assert result.code == 0, result.err
    plan = load_plan(folder)
    r = job.robots
    want_model = (r.diameter_mm, r.wheel_base_mm, r.max_wheel_speed_mm_s, r.max_accel_mm_s2,
                  r.tool_offset_mm[0], r.tool_offset_mm[1], job.dimpling.rate_hz)
    assert [e["robot"] for e in result.json()["robots"]] == [rb.robot_id for rb in plan.robots]
    for robot in plan.robots:
        written = json.loads((tmp_path / "cfg" / f"robot-{robot.robot_id}.json").read_text())
        cfg = fw_config.Config(written)  # what the robot loads from /config.json
        assert cfg.robot_id == robot.robot_id
        assert contract.from_config(cfg) == want_model  # independent of the manifest: from the job
        binary = (folder / f"robot-{robot.robot_id}.bin").read_bytes()
        assert planfile.decode_header(binary).model == struct.unpack("<7f", struct.pack("<7f", *want_model))
        assert contract.mismatch(planfile.decode_header(binary).model, contract.from_config(cfg)) is None
        sim_cfg = runner.robot_config(plan, robot.robot_id, Conditions(), seed=7)
        # the twin's world and the robot's calibration on it (settings, not the model)
        c = Conditions()
        extra = {"seed": 7, "loc_latency_ms": 50, "motor_tau_ms": c.motor_lag_ms,
                 "wheel_gain": [1.0 - c.wheel_slip] * 2, "tool_lead_ms": int(c.tool_latency_ms)}
        for key in fw_config.DEFAULTS:
            assert getattr(sim_cfg, key) == written.get(key, extra.get(key, fw_config.DEFAULTS[key])), key


def test_one_robot_to_a_file_and_errors_are_one_line_exit_2(shipped_plans, cli, tmp_path):
    _, folder = shipped_plans["club"]
    out = tmp_path / "robot-2.json"
    result = cli("robot-config", folder, "--robot-id", 2, "-o", out)
    assert result.code == 0, result.err
    assert json.loads(out.read_text())["robot_id"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["robot-2.json"]  # no temporary file left
    for args, word in (((folder, "--robot-id", 9, "-o", out), "--robot-id 9"),
                       ((tmp_path / "nope", "-o", out), "nope"),
                       ((folder, "--robot-id", 1, "-o", tmp_path / "missing" / "x.json"), "missing")):
        bad = cli("robot-config", *args)
        assert bad.code == 2 and word in bad.err and "Traceback" not in bad.err
        assert len(bad.err.strip().splitlines()) == 1


def test_a_base_of_site_settings_is_kept_and_one_contradicting_the_plan_is_refused(shipped_plans, cli, tmp_path):
    _, folder = shipped_plans["club"]
    base = tmp_path / "site.json"
    base.write_text(json.dumps({"link": "tcp", "wifi_ssid": "lab", "wheel_base_mm": 29.6}))
    out = tmp_path / "r1.json"
    assert cli("robot-config", folder, "--robot-id", 1, "--base", base, "-o", out).code == 0
    written = json.loads(out.read_text())
    assert (written["link"], written["wifi_ssid"], written["wheel_base_mm"]) == ("tcp", "lab", 29.6)
    base.write_text(json.dumps({"wheel_base_mm": 60.0}))
    bad = cli("robot-config", folder, "--robot-id", 1, "--base", base, "-o", out)
    assert bad.code == 2 and "wheel_base_mm is 60.0" in bad.err and "29.6" in bad.err
    base.write_text(json.dumps({"wheel_bsae_mm": 1}))
    bad = cli("robot-config", folder, "--robot-id", 1, "--base", base, "-o", out)
    assert bad.code == 2 and "wheel_bsae_mm" in bad.err


def test_a_robots_calibration_is_a_setting_carried_through_not_the_plans_model(shipped_plans, cli, tmp_path):
    """motor_tau_ms, wheel_gain, tool_lead_ms describe the robot but no plan depends on them: they stay
    out of the contract (the config hash and the arm check), and robot-config carries a base's values."""
    assert not {"motor_tau_ms", "wheel_gain", "tool_lead_ms", "cam_timeout_ms"} & {f[1] for f in contract.MODEL_FIELDS}
    _, folder = shipped_plans["club"]
    base = tmp_path / "site.json"
    base.write_text(json.dumps({"motor_tau_ms": 45.0, "wheel_gain": [0.97, 0.98], "tool_lead_ms": 60}))
    out = tmp_path / "r1.json"
    assert cli("robot-config", folder, "--robot-id", 1, "--base", base, "-o", out).code == 0
    written = json.loads(out.read_text())
    assert (written["motor_tau_ms"], written["wheel_gain"], written["tool_lead_ms"]) == (45.0, [0.97, 0.98], 60)
    base.write_text(json.dumps({"motor_tau_ms": -5.0}))
    bad = cli("robot-config", folder, "--robot-id", 1, "--base", base, "-o", out)
    assert bad.code == 2 and "motor_tau_ms" in bad.err


def test_an_armed_plan_is_refused_by_a_robot_whose_config_differs_and_armed_by_the_generated_one(shipped_plans, cli,
                                                                                                  tmp_path):
    _, folder = shipped_plans["club"]
    assert cli("robot-config", folder, "--robot-id", 3, "-o", tmp_path / "r3.json").code == 0
    written = json.loads((tmp_path / "r3.json").read_text())
    binary = (folder / "robot-3.bin").read_bytes()
    good = Executive(fw_config.Config(written), MemoryStore(binary, 3), Actuators(75.0))
    assert good.reader is not None and good.plan_error == ""
    bad = Executive(fw_config.Config({**written, "dimple_rate_hz": 2.0, "tool_offset_mm": [5.0, 0.0]}),
                    MemoryStore(binary, 3), Actuators(75.0))
    assert bad.reader is None and bad.state == P.S_IDLE
    assert bad.plan_error == ("armed plan made for another robot: tool_offset_x_mm: plan 0, robot 5; "
                              "dimple_rate_hz: plan 3.9, robot 2")
    assert bad.start(0, 100) == P.E_MODEL and bad.refusal == bad.plan_error


def test_conditions_may_not_override_the_robot_model():
    plan = plan_from_trajectories([wander_trajectory((150, 150, 0.0), 4, (60, 60, 240, 240), seed=1)], 300, 300)
    assert runner.simulate(plan, noiseless(), seed=0).robots[0].finished
    for key, value in (("wheel_base_mm", 60.0), ("max_accel_mm_s2", 100.0), ("body_diameter_mm", 80.0)):
        with pytest.raises(InputError) as err:
            noiseless(firmware={key: value})
        assert f"{key}: set from the plan" in str(err.value)
