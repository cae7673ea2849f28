"""`ergoplan run` end to end: the real CLI against virtual robots on 127.0.0.1 (the firmware's own link, store
and executive, started by the `robots` fixture of test_upload, stopped at the end); every wait bounded."""

import json
import signal
import subprocess
import sys
import threading
import time

from ergofw import log as fwlog
from ergoplan.plan import load_plan
from ergoplan.verify.synthetic import scene_plan

from test_upload import FAST, robots  # noqa: F401  (robots: the fixture)

RUN = ["--delay", "0.3", "--heartbeat", "0.2", "--lost-after", "1.5", "--max-wait", "60", *FAST]


LIFECYCLE = (fwlog.EV_START, fwlog.EV_STOP, fwlog.EV_DONE, fwlog.EV_PAUSE, fwlog.EV_RESUME, fwlog.EV_ABORT)


def lifecycle(log):
    """The run's start, pause, resume, abort, stop and done events in order: a virtual robot on a loaded
    machine may also log a tracking fault and its clearing (EV_FAULT, EV_FAULT_CLEAR) between them."""
    return [e[1] for e in log.events if e[1] in LIFECYCLE]


def scene(tmp_path):
    folder = tmp_path / "scene.plan"
    scene_plan(folder)
    return folder


def fleet(*rs):
    return [a for r in rs for a in ("--robot", f"{r.robot_id}={r.address}")]


def logged_dimples(run_dir, rid):
    return len(fwlog.decode_log((run_dir / "logs" / f"robot-{rid}.log").read_bytes()).dimples)


def wait_for(predicate, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def kill_when_robot_1_has_dimpled(run_dir, victim, dimples=5):
    """A started thread that kills `victim`'s process once the run's state.json shows robot 1 with
    `dimples` placed; -> (thread, killed: a dict that holds "yes" once it has)."""
    killed = {}

    def dimpling():
        try:
            return json.loads((run_dir / "state.json").read_text())["robots"][0]["dimples"] >= dimples
        except (OSError, ValueError, IndexError, KeyError):
            return False

    def kill():
        if wait_for(dimpling):
            victim.proc.kill()
            killed["yes"] = True

    thread = threading.Thread(target=kill, daemon=True)
    thread.start()
    return thread, killed


def test_run_to_the_end_writes_state_events_logs_and_the_record(cli, robots, tmp_path):
    folder = scene(tmp_path)
    r1, r2 = robots(1), robots(2)
    done = cli("run", folder, *fleet(r1, r2), *RUN, "--json")
    assert done.code == 0, done.err
    doc = done.json()
    assert doc["phase"] == "done" and doc["ok"]
    run_dir = tmp_path / "scene.plan.run"
    state = json.loads((run_dir / "state.json").read_text())
    assert state["phase"] == "done" and {r["state"] for r in state["robots"]} == {"done"}
    record = json.loads((run_dir / "run.json").read_text())
    assert record["format"] == "ergoplan-run-record" and record["outcome"] == "done"
    assert record["plan_chain"][0]["plan_id"] == doc["plan_id"] and record["started_at"] and record["ended_at"]
    for r in record["robots"]:
        assert r["firmware"] and r["config_hash"] and r["dimples"] == logged_dimples(run_dir, r["robot"])
        assert r["dimples"] >= 0.7 * r["planned_dimples"]
    placed_fraction = record["as_built"]["as-built.placed-fraction"]["figure"]
    assert 0 < placed_fraction <= 1
    events = [json.loads(ln)["event"] for ln in (run_dir / "events.jsonl").read_text().splitlines()]
    assert events[:2] == ["checked", "started"] and events[-1] == "recorded"
    # the fetched logs are what verify reads
    verified = cli("verify", folder, "--as-built", run_dir / "logs", "--json")
    figures = {c["name"]: c["figure"] for c in verified.json()["checks"]}
    assert figures["as-built.placed-fraction"] == placed_fraction  # the record's figures are verify's
    again = cli("run", folder, *fleet(r1, r2), *RUN)  # an ended run is kept beside, a new one starts
    assert again.code == 0, again.err and (tmp_path / "scene.plan.run.1" / "run.json").exists()


def test_a_killed_supervisor_is_picked_up_by_resume_losing_no_dimple(cli, robots, tmp_path):
    folder = scene(tmp_path)
    r1, r2 = robots(1), robots(2)
    run_dir = tmp_path / "scene.plan.run"
    cmd = [sys.executable, "-c", "from ergoplan.cli.main import run; run()", "run", str(folder),
           *fleet(r1, r2), *RUN, "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        def dimpling():
            try:
                state = json.loads((run_dir / "state.json").read_text())
            except (OSError, ValueError):
                return False
            return state["phase"] == "running" and all(r["dimples"] >= 5 for r in state["robots"])
        assert wait_for(dimpling), "the supervisor did not get the robots dimpling"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5)
    refused = cli("run", folder, *fleet(r1, r2), *RUN)  # a run in progress: --resume or nothing
    assert refused.code == 2 and "--resume" in refused.err
    resumed = cli("run", folder, "--resume", *RUN, "--json")
    assert resumed.code == 0, resumed.err
    record = resumed.json()["record"]
    for r in record["robots"]:
        log = fwlog.decode_log((run_dir / "logs" / f"robot-{r['robot']}.log").read_bytes())
        assert lifecycle(log) == [fwlog.EV_START, fwlog.EV_DONE]  # one run, never restarted
        assert r["dimples"] == len(log.dimples) >= 0.7 * r["planned_dimples"]
    events = [json.loads(ln)["event"] for ln in (run_dir / "events.jsonl").read_text().splitlines()]
    assert "supervisor-resumed" in events and events.count("started") == 1


def test_on_fault_pause_pauses_the_others_and_resume_finishes_without_the_lost_robot(cli, robots, tmp_path):
    folder = scene(tmp_path)
    r1, r2 = robots(1), robots(2)
    run_dir = tmp_path / "scene.plan.run"
    thread, killed = kill_when_robot_1_has_dimpled(run_dir, r2)
    paused = cli("run", folder, *fleet(r1, r2), *RUN, "--on-fault", "pause", "--json")
    thread.join(timeout=35)
    assert killed
    assert paused.code == 4 and "--resume" in paused.err
    doc = paused.json()
    assert doc["phase"] == "paused"
    robots_ = {r["robot"]: r for r in doc["robots"]}
    assert robots_[1]["state"] == "paused" and robots_[2]["state"] == "lost"
    state = json.loads((run_dir / "state.json").read_text())
    assert state["faults"][0]["robot"] == 2 and state["pauses"][0]["resumed_at"] is None
    time.sleep(1.0)
    finished = cli("run", folder, "--resume", *RUN, "--json")
    assert finished.code == 4  # done, but with the fault on record
    record = json.loads((run_dir / "run.json").read_text())
    rows = {r["robot"]: r for r in record["robots"]}
    assert rows[1]["state"] == "done" and rows[2]["left_out"] and record["outcome"] == "done"
    assert record["pauses"][0]["resumed_at"] and record["faults"][0]["robot"] == 2
    log = fwlog.decode_log((run_dir / "logs" / "robot-1.log").read_bytes())
    assert lifecycle(log) == [fwlog.EV_START, fwlog.EV_PAUSE, fwlog.EV_RESUME, fwlog.EV_DONE]


def test_bad_input_is_one_line_exit_2(cli, tmp_path):
    folder = scene(tmp_path)
    bad = cli("run", folder, "--robot", "1=socket://127.0.0.1:1", "--on-fault", "retry")
    assert bad.code == 2 and "pause, abort" in bad.err and "'retry'" in bad.err and bad.err.count("\n") == 1
    none = cli("run", folder, "--resume")
    assert none.code == 2 and "no run to resume" in none.err and none.err.count("\n") == 1


def test_on_fault_replan_finishes_the_job_on_the_robot_left(cli, robots, tmp_path):
    folder = scene(tmp_path)
    r1, r2 = robots(1), robots(2)
    run_dir = tmp_path / "scene.plan.run"
    thread, killed = kill_when_robot_1_has_dimpled(run_dir, r2)
    done = cli("run", folder, *fleet(r1, r2), *RUN, "--on-fault", "replan", "--json")
    thread.join(timeout=35)
    assert killed and done.code == 0, done.err
    record = json.loads((run_dir / "run.json").read_text())
    chain = record["plan_chain"]
    assert len(chain) == 2 and chain[1]["parent_plan_id"] == chain[0]["plan_id"] and record["outcome"] == "done"
    continued = {e["robot"]: e["sha256"] for e in chain[1]["continues_logs"]}
    assert set(continued) == {1, 2}  # robot 2's last log counts as history
    rows = {r["robot"]: r for r in record["robots"]}
    assert rows[2]["left_out"] and rows[1]["state"] == "done"
    first = fwlog.decode_log((run_dir / "logs" / "robot-1.log").read_bytes())
    second = fwlog.decode_log((run_dir / "logs-1" / "robot-1.log").read_bytes())
    # fetched before the abort (or robot 1 was done already, and took the rest on after it)
    assert lifecycle(first) in ([fwlog.EV_START, fwlog.EV_PAUSE], [fwlog.EV_START, fwlog.EV_DONE])
    assert lifecycle(second) == [fwlog.EV_START, fwlog.EV_DONE]
    assert rows[1]["dimples"] == len(first.dimples) + len(second.dimples)
    lost_log = fwlog.decode_log((run_dir / "logs" / "robot-2.log").read_bytes())
    lost_share = len(lost_log.dimples)
    # robot 2 stands where its last fetched log ends: robot 1's continuation is planned around it
    continuation = load_plan(run_dir / "continuation-1.plan").manifest
    standing = continuation["continuation"]["standing_robots"]
    assert continuation.method == "ergodic" and len(standing) == 1
    assert abs(standing[0]["x_mm"] - lost_log.poses[-1][1]) < 1e-3 and abs(standing[0]["y_mm"] - lost_log.poses[-1][2]) < 1e-3
    assert record["dimples"] >= 0.7 * record["planned_dimples"] - lost_share  # robot 1 made up robot 2's part
    assert "replanned" in [json.loads(ln)["event"] for ln in (run_dir / "events.jsonl").read_text().splitlines()]
    # the chain as a whole: its root found beside the run folder, the logs it continues from inside it
    chained = cli("verify", run_dir / "continuation-1.plan", "--as-built", run_dir / "logs-1", "--chain", "--json")
    assert chained.code in (0, 1), chained.err
    checks = {c["name"]: c for c in chained.json()["checks"]}
    assert [link["plan_id"] for link in chained.json()["chain"]] == [link["plan_id"] for link in chain]
    assert checks["chain.links"]["passed"] and checks["chain.safety.dimples"]["passed"]
    root_planned = sum(len(r.dimples) for r in load_plan(folder).robots)
    assert round(checks["chain.dimples"]["figure"] * root_planned) == record["dimples"]


def test_a_robot_left_out_under_an_earlier_segment_stands_where_its_last_log_ends():
    """The third segment's continuation is planned around robot 3, left out after the first (its last pose
    there), not around robot 2, left out now (its pose is in the current logs, which replan reads itself)."""
    import numpy as np
    from types import SimpleNamespace

    from ergoplan.cli.run_steps import _standing_before
    from ergoplan.link.supervisor import JobState

    def log(*poses):
        return SimpleNamespace(poses=np.array([[1000.0 * i, *p] for i, p in enumerate(poses)]))

    state = JobState("job.plan", "0" * 16, "replan", {}, segments=[
        {"logs": "logs", "robots": [1, 2, 3]}, {"logs": "logs-1", "robots": [1, 2]}, {"logs": "logs-2", "robots": [1, 2]}])
    earlier = [{1: log((10, 10, 0)), 2: log((20, 20, 0)), 3: log((30, 30, 0), (31, 32, 0.5))},
               {1: log((11, 11, 0)), 2: log((21, 21, 0))}]
    standing = _standing_before(state, earlier)
    assert len(standing) == 1 and list(standing[0]) == [31.0, 32.0, 0.5]
