"""pause / resume / abort end to end: the real CLI against virtual robots (the firmware's own link, store
and executive) on 127.0.0.1, started by the `robots` fixture of test_upload and stopped at the end."""

import time

from ergofw import log as fwlog
from ergofw import protocol as P
from ergoplan.link.client import RobotClient
from ergoplan.verify.synthetic import scene_plan

from test_upload import FAST, KEY_FILE, free_port, robots, rows  # noqa: F401  (robots: the fixture)

WAIT_S = 30.0


LIFECYCLE = (fwlog.EV_START, fwlog.EV_STOP, fwlog.EV_DONE, fwlog.EV_PAUSE, fwlog.EV_RESUME, fwlog.EV_ABORT)


def lifecycle(log):
    """The run's start, pause, resume, abort, stop and done events in order: a virtual robot on a loaded
    machine may also log a tracking fault and its clearing (EV_FAULT, EV_FAULT_CLEAR) between them."""
    return [e[1] for e in log.events if e[1] in LIFECYCLE]


def wait_state(address, states, timeout_s=WAIT_S):
    """Poll HELLO until the robot is in one of states (bounded)."""
    deadline = time.monotonic() + timeout_s
    with RobotClient(address, timeout_s=1.0) as client:
        while True:
            name = client.hello().state_name
            if name in states or time.monotonic() > deadline:
                return name
            time.sleep(0.1)


def fetch(address):
    with RobotClient(address, timeout_s=1.0) as client:
        return fwlog.decode_log(client.fetch_log())


def test_pause_holds_the_robots_resume_finishes_abort_ends(cli, robots, tmp_path):
    folder = tmp_path / "scene.plan"
    scene_plan(folder)
    r1, r2 = robots(1), robots(2)
    fleet_args = ["--robot", f"1={r1.address}", "--robot", f"2={r2.address}", *FAST]
    assert cli("start", folder, *fleet_args, "--delay", "0.3", "--json").code == 0
    time.sleep(2.0)
    paused = cli("pause", *fleet_args, "--json")
    assert paused.code == 0, paused.err
    assert {r["state"] for r in rows(paused).values()} == {"paused"}
    assert {r["action"] for r in rows(paused).values()} == {"paused"}
    time.sleep(1.5)
    assert wait_state(r1.address, {"paused"}, 0.5) == "paused"
    aborted = cli("abort", "--robot", f"2={r2.address}", *FAST, "--json")  # robot 2 ends here
    assert aborted.code == 0 and rows(aborted)[2]["state"] == "aborted"
    resumed = cli("resume", "--robot", f"1={r1.address}", *FAST, "--json")
    # running again (or in a tracking fault it clears itself, on a loaded machine)
    assert resumed.code == 0 and rows(resumed)[1]["state"] in ("running", "done", "fault")
    assert wait_state(r1.address, {"done"}) == "done"

    log = fetch(r1.address)
    codes = lifecycle(log)
    assert codes == [fwlog.EV_START, fwlog.EV_PAUSE, fwlog.EV_RESUME, fwlog.EV_DONE], codes
    pause = next(e for e in log.events if e[1] == fwlog.EV_PAUSE)
    resume_ev = next(e for e in log.events if e[1] == fwlog.EV_RESUME)
    assert pause[5] == resume_ev[5]            # the plan clock held over the pause
    assert resume_ev[2] >= 15                  # paused at least 1.5 s (in 100 ms)
    assert pause[0] <= resume_ev[0] <= pause[0] + 100  # the run time skips the pause: nothing logged in it
    before = [p for p in log.poses if p[0] <= pause[0]][-1]
    after = [p for p in log.poses if p[0] >= resume_ev[0]][0]
    assert abs(before[1] - after[1]) < 3 and abs(before[2] - after[2]) < 3  # stayed put
    assert not [d for d in log.dimples if pause[0] < d[0] < resume_ev[0]]
    assert len(log.dimples) > 20               # and the plan was finished after it

    log2 = fetch(r2.address)
    assert lifecycle(log2) == [fwlog.EV_START, fwlog.EV_PAUSE, fwlog.EV_ABORT]


def test_pause_of_an_idle_robot_and_an_unreachable_one_exit_4_naming_them(cli, robots, tmp_path):
    r1 = robots(1)
    gone = free_port()
    result = cli("pause", "--robot", f"1={r1.address}", "--robot", f"3=socket://127.0.0.1:{gone}",
                 "--timeout", "0.3", "--retries", "1", "--key-file", KEY_FILE, "--json")
    assert result.code == 4
    got = rows(result)
    assert got[1]["action"] == "failed" and "not allowed now" in got[1]["error"]
    assert got[3]["action"] == "failed"
    assert "robot 1 (" in result.err and "robot 3 (" in result.err
    bad = cli("resume", "--robot", "1=nowhere:1")
    assert bad.code == 2 and bad.err.count("\n") == 1
