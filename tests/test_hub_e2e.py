"""The loop closed through the hub: a virtual robot with no fixes of its own runs a plan fed only by
`ergoplan hub` over its TCP link, and `verify --as-built` passes on the log it brings home.

The hub's synthetic camera draws the robot where its plant truly is (the virtual robot's --pose-out test
hook), so every pose the robot knows has gone through rendering, marker detection, the homography and a
FIX message on 127.0.0.1. Every wait is bounded; every process started here is stopped here.
"""

import json
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from ergofw import log as fwlog
from ergoplan.link.client import LinkError, RobotClient
from ergoplan.verify.synthetic import circle_commands, robot_from_commands, scene_plan

START_S = 15.0
RUN_LIMIT_S = 45.0
FAST = ["--timeout", "1.0", "--retries", "3"]
CLI = [sys.executable, "-c", "from ergoplan.cli.main import run; run()"]


def plan_robot():
    """Robot 1 drives 0.6 of a 40 mm circle at 30 mm/s (about 5 s), tool on."""
    return robot_from_commands(1, (100.0, 45.0, 0.0), circle_commands(40.0, 30.0, 0.6, 0.1), 0.1)


@pytest.fixture
def procs(tmp_path):
    """start(name, args) -> Popen with stdout to a pipe (robot) or a file; all stopped at the end."""
    started = []

    def start(name, args, pipe=False):
        err = open(tmp_path / f"{name}.stderr", "w")
        out = subprocess.PIPE if pipe else open(tmp_path / f"{name}.stdout", "w")
        proc = subprocess.Popen(CLI + [str(a) for a in args], stdout=out, stderr=err, text=True)
        started.append(proc)
        return proc

    yield start
    for proc in started:
        if proc.poll() is None:
            proc.terminate()
    for proc in started:
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def spawn_robot(procs, tmp_path, *options):
    cfg = tmp_path / "robot.json"
    # the plan's robot model; the hub's fix age covers camera to send, loopback adds nothing; fixes may
    # come at a few hertz on this shared machine, so a second without one is not yet "localization lost"
    cfg.write_text(json.dumps({"wheel_base_mm": 29.6, "max_wheel_mm_s": 75.0, "dimple_rate_hz": 3.9,
                               "loc_latency_ms": 1, "loc_timeout_ms": 1500, "auth": "open"}))
    proc = procs("robot", ["robot", "--listen", "127.0.0.1:0", "--id", 1, "--store", tmp_path / "store",
                           "--config", cfg, *options], pipe=True)
    deadline = time.monotonic() + START_S
    line = ""
    while time.monotonic() < deadline and "listening on" not in line:
        ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
        if not ready or proc.poll() is not None:
            break
        line = proc.stdout.readline()
    assert "listening on" in line, (line, (tmp_path / "robot.stderr").read_text())
    return f"socket://127.0.0.1:{int(line.split('127.0.0.1:')[1].split(',')[0])}"


def wait_for_text(path, text, limit_s):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if text in path.read_text():
            return
        time.sleep(0.1)
    raise AssertionError(f"{path.name}: no {text!r} within {limit_s} s: {path.read_text()[-2000:]}")


def wait_state(address, states, limit_s):
    deadline = time.monotonic() + limit_s
    with RobotClient(address, timeout_s=1.0) as client:
        while time.monotonic() < deadline:
            hello = client.hello()
            if hello.state_name in states:
                return hello
            time.sleep(0.25)
    raise AssertionError(f"robot not {states} within {limit_s} s (last: {hello.state_name})")


def wait_fix(address, limit_s, fresh_ms=400):
    deadline = time.monotonic() + limit_s
    with RobotClient(address, timeout_s=1.0) as client:
        while time.monotonic() < deadline:
            hello = client.hello()
            if hello.fix_age_ms is not None and hello.fix_age_ms <= fresh_ms:
                return hello
            time.sleep(0.1)
    raise AssertionError(f"no fresh fix from the hub within {limit_s} s (last age: {hello.fix_age_ms})")


@pytest.mark.slow
def test_a_robot_fed_only_by_the_hub_runs_its_plan_and_verifies(cli, procs, tmp_path):
    folder = tmp_path / "plan"
    robot = plan_robot()
    scene_plan(folder, robots=[robot])
    poses = tmp_path / "poses"
    poses.mkdir()
    address = spawn_robot(procs, tmp_path, "--no-self-fix", "--pose-out", poses / "robot-1.json")
    hub = procs("hub", ["hub", "--camera", f"synthetic:width=300,height=300,poses={poses}", "--robot",
                        f"1={address}", "--rate-hz", 20, "--duration", RUN_LIMIT_S + 20, "--json"])
    wait_for_text(tmp_path / "hub.stderr", "streaming to 1 robots", START_S)
    uploaded = cli("upload", folder, "--robot", f"1={address}", *FAST, "--json")
    assert uploaded.code == 0, uploaded.err
    wait_fix(address, START_S)  # armed, the robot sits at its plan's start: the hub sees it and fixes it
    started = cli("start", folder, "--robot", f"1={address}", "--delay", 1.5, *FAST, "--json")
    assert started.code == 0, started.err
    wait_state(address, ("done", "fault"), RUN_LIMIT_S)
    hello = wait_state(address, ("done",), 1.0)
    assert hello.faults == 0
    hub.send_signal(signal.SIGTERM)
    hub.wait(timeout=10)
    assert hub.returncode == 0, (tmp_path / "hub.stderr").read_text()
    summary = json.loads((tmp_path / "hub.stdout").read_text())
    run_s = float(robot.records["t_ms"][-1]) / 1000.0
    assert summary["fixes_sent"]["1"] > 3 * run_s       # at least 3 Hz over the run, on a shared machine
    assert summary["link_failures"]["1"] == 0 and summary["age_ms"]["median"] < 500
    assert summary["truth_error_mm"]["max"] < 0.5     # every pose the hub sent, against the drawn one
    truth_mm = summary["truth_error_mm"]
    print(f"\nhub: {summary['rate_hz']} Hz, {summary['fixes_sent']['1']} fixes, detect median "
          f"{summary['detect_ms']['median']} ms, fix age median {summary['age_ms']['median']} ms, pose error "
          f"against the drawn truth median {truth_mm['median']} max {truth_mm['max']} mm")

    logdir = tmp_path / "logs"
    fetched = cli("fetch-logs", folder, "-o", logdir, "--robot", f"1={address}", *FAST)
    assert fetched.code == 0, fetched.err
    # every gate at its default: the virtual robot's clock freezes while its process is starved of the CPU
    # (StallFreeClock), so a loaded machine slows the run down instead of making it miss dimples
    verified = cli("verify", folder, "--as-built", logdir, "--json")
    checks = {c["name"]: c for c in verified.json()["checks"]}
    assert verified.code == 0, [(c["name"], c["detail"]) for c in checks.values() if not c["passed"]]
    assert checks["as-built.tracking"]["passed"]

    # independent of the robot's own belief: where the plant truly ended against where the plan ends
    truth = json.loads((poses / "robot-1.json").read_text())
    end = robot.records[-1]
    end_error_mm = np.hypot(truth["x_mm"] - end["x_mm"], truth["y_mm"] - end["y_mm"])
    log = fwlog.decode_log((logdir / "robot-1.log").read_bytes())
    last = log.poses[-1]
    belief_error_mm = np.hypot(last[1] - truth["x_mm"], last[2] - truth["y_mm"])
    print(f"true end pose {end_error_mm:.2f} mm from the plan's; last logged pose {belief_error_mm:.2f} mm "
          f"from the truth; as-built tracking: {checks['as-built.tracking']['detail']}")
    assert end_error_mm < 3.0 and belief_error_mm < 1.5
    assert len(log.dimples) > 0


def test_without_the_hub_start_is_refused_by_the_host_and_by_the_robot(cli, procs, tmp_path):
    """No fix, no start: the host names the robot (exit 4) and, asked directly, the robot answers E_NO_FIX."""
    from ergofw import protocol as P

    folder = tmp_path / "plan"
    scene_plan(folder, robots=[plan_robot()])
    address = spawn_robot(procs, tmp_path, "--no-self-fix")
    started = cli("start", folder, "--robot", f"1={address}", "--delay", 0.2, *FAST)
    assert started.code == 4 and "robot 1" in started.err and "no localization fix" in started.err
    with RobotClient(address, timeout_s=1.0) as client:
        hello = client.hello()
        assert hello.state_name == "armed" and hello.fix_age_ms is None
        with pytest.raises(LinkError) as refused:
            client.start_at(time.monotonic() + 0.2)
        assert refused.value.code == P.E_NO_FIX and "no localization fix" in str(refused.value)
        assert client.hello().state_name == "armed"
