"""The battery check before START: a robot whose HELLO reports a low battery is not started, and neither is any
other (start needs every robot); a charged robot, or a board without a battery input, is started. Virtual robots
on 127.0.0.1 report the voltage they are given (--battery-mv)."""

from ergoplan.link import fleet

from test_upload import FAST, plan2, robots, rows  # noqa: F401  (fixtures)

LOW_MV = fleet.MIN_BATTERY_MV - 200
CHARGED_MV = fleet.MIN_BATTERY_MV + 400


def test_a_low_battery_is_named_and_no_robot_is_started(cli, robots, plan2):
    folder, _, _ = plan2
    low, charged = robots(1, "--battery-mv", LOW_MV), robots(2, "--battery-mv", CHARGED_MV)
    result = cli("start", folder, "--robot", f"1={low.address}", "--robot", f"2={charged.address}", "--json", *FAST)
    assert result.code == 4
    got = rows(result)
    assert got[1]["action"] == "failed" and got[2]["action"] == "not started"
    assert f"{LOW_MV / 1000:.2f} V" in got[1]["error"] and "robot 1" in result.err


def test_charged_and_batteryless_robots_start(cli, robots, plan2):
    folder, _, _ = plan2
    charged, unmeasured = robots(1, "--battery-mv", CHARGED_MV), robots(2)
    result = cli("start", folder, "--robot", f"1={charged.address}", "--robot", f"2={unmeasured.address}",
                 "--delay", "0.2", "--json", *FAST)
    assert result.code == 0, result.err
    got = rows(result)
    assert got[1]["battery_v"] == CHARGED_MV / 1000 and got[2]["battery_v"] is None



def test_min_battery_v_sets_the_threshold_and_bad_values_are_refused(cli, robots, plan2):
    folder, _, _ = plan2
    low = robots(1, "--battery-mv", LOW_MV)
    lowered = cli("start", folder, "--robot", f"1={low.address}", "--min-battery-v", f"{(LOW_MV - 100) / 1000}",
                  "--delay", "0.2", "--json", *FAST)
    assert lowered.code == 0, lowered.err
    bad = cli("start", folder, "--robot", f"1={low.address}", "--min-battery-v", "-1", *FAST)
    assert bad.code == 2 and "--min-battery-v" in bad.err and "Traceback" not in bad.err


def test_run_checks_the_battery_against_min_battery_v(cli, robots, tmp_path):
    """`run` refuses a fleet with a low battery (none started, the run folder says why) unless --min-battery-v
    is lowered under it; a bad value is one line, exit 2."""
    from ergoplan.verify.synthetic import scene_plan
    from test_run import RUN, fleet as fleet_args

    folder = tmp_path / "scene.plan"
    scene_plan(folder)
    low, charged = robots(1, "--battery-mv", LOW_MV), robots(2, "--battery-mv", CHARGED_MV)
    refused = cli("run", folder, *fleet_args(low, charged), *RUN, "--json")
    assert refused.code == 4 and f"robot 1 ({low.address}): battery at {LOW_MV / 1000:.2f} V" in refused.err
    assert not (tmp_path / "scene.plan.run" / "state.json").exists()
    bad = cli("run", folder, *fleet_args(low, charged), *RUN, "--min-battery-v", "70")
    assert bad.code == 2 and "--min-battery-v" in bad.err and bad.err.count("\n") == 1
    lowered = cli("run", folder, *fleet_args(low, charged), *RUN, "--min-battery-v", f"{(LOW_MV - 100) / 1000}",
                  "--json")
    assert lowered.code == 0, lowered.err
    assert lowered.json()["phase"] == "done"
