"""upload / start / stop / fetch-logs end to end against virtual robots: the firmware's own link, store and
executive running as separate processes on 127.0.0.1 (python -m ergoplan.link.virtual, or `ergoplan robot`).

Every wait is bounded: robots announce their port within ROBOT_START_S, the CLI's --timeout bounds each
reply, and each robot process is terminated (then killed) by its fixture's finalizer.
"""

import hashlib
import json
import select
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import box

from ergofw import config as fwconfig
from ergofw import contract
from ergofw import log as fwlog
from ergofw import protocol as P
from ergoplan.link.client import LinkError, RobotClient
from ergoplan.plan import RobotPlan, decode_binary
from ergoplan.plan_writer import build_plan_files, make_records, write_plan_folder
from ergoplan.verify.synthetic import manifest_base

ROBOT_START_S = 10.0
KEY_FILE = Path(__file__).with_name("fleet-test.key")  # the test fleet's key (robots and host)
KEY = bytes.fromhex(KEY_FILE.read_text())
FAST = ["--timeout", "1.0", "--retries", "3", "--key-file", str(KEY_FILE)]


# ------------------------------------------------------------------ plans

def synthetic_robot(robot_id, n, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.2
    pose = np.column_stack([150 + np.cumsum(rng.normal(0, 0.5, n)).clip(-100, 100),
                            150 + np.cumsum(rng.normal(0, 0.5, n)).clip(-100, 100), rng.uniform(-3, 3, n)])
    records = make_records(t, pose, rng.uniform(0, 30, n), rng.uniform(-0.5, 0.5, n), rng.random(n) > 0.5)
    dimples = np.column_stack([np.round(t[::5] * 1000), pose[::5, 0], pose[::5, 1]])
    return RobotPlan(robot_id, records, dimples)


def make_plan(folder: Path, ids, n=1000, seed=0) -> tuple[str, dict[int, bytes]]:
    """A plan folder from synthetic records (no planner): its plan id and each robot's binary."""
    region = box(10, 10, 290, 290).difference(box(140, 140, 160, 160))
    base = manifest_base(300, 300, region, K=4, step_ms=200)
    robots = [synthetic_robot(rid, n, seed * 100 + rid) for rid in ids]
    manifest, files = build_plan_files(base, robots, np.ones((10, 10)), 200, region)
    write_plan_folder(folder, files, {}, overwrite=False)
    return manifest["plan_id"], {rid: files[f"robot-{rid}.bin"] for rid in ids}


@pytest.fixture
def plan2(tmp_path):
    folder = tmp_path / "two.plan"
    plan_id, binaries = make_plan(folder, [1, 2])
    return folder, plan_id, binaries


# ------------------------------------------------------------------ virtual robots

class Robot:
    def __init__(self, proc, robot_id, port, store):
        self.proc, self.robot_id, self.port, self.store = proc, robot_id, port, store
        self.address = f"socket://127.0.0.1:{port}"

    def armed(self) -> bytes | None:
        path = self.store / "plan.bin"
        return path.read_bytes() if path.exists() else None

    def armed_id(self) -> str:
        path = self.store / "plan.id"
        return path.read_text().split("\n")[0] if path.exists() else ""


@pytest.fixture
def robots(tmp_path):
    """spawn(robot_id, *options, cli=False, key_file=KEY_FILE) -> Robot; all terminated at the end of the test."""
    procs = []

    def spawn(robot_id, *options, cli=False, store_name=None, key_file=KEY_FILE):
        store = tmp_path / (store_name or f"robot-{robot_id}-store")
        args = ["--listen", "127.0.0.1:0", "--id", str(robot_id), "--store", str(store), *map(str, options)]
        if key_file is not None:
            args += ["--key-file", str(key_file)]
        if cli:
            cmd = [sys.executable, "-c", "from ergoplan.cli.main import run; run()", "robot", *args]
        else:
            cmd = [sys.executable, "-m", "ergoplan.link.virtual", *args]
        err_path = tmp_path / f"robot-{robot_id}-{len(procs)}.stderr"
        with open(err_path, "w") as err_file:  # a file, not a pipe: a chatty robot can never block on it
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err_file, text=True)
        procs.append(proc)
        deadline = time.monotonic() + ROBOT_START_S
        line = ""
        while time.monotonic() < deadline and "listening on" not in line:
            ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
            if not ready or proc.poll() is not None:
                break
            line = proc.stdout.readline()
        if "listening on" not in line:
            proc.kill()
            raise AssertionError(f"virtual robot did not start: {line!r} {err_path.read_text()}")
        port = int(line.split("127.0.0.1:")[1].split(",")[0])
        return Robot(proc, robot_id, port, store)

    yield spawn
    for proc in procs:
        proc.terminate()
    for proc in procs:
        try:
            proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=3)


def free_port() -> int:
    """A loopback port with nothing listening on it (an unreachable robot)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FlipProxy:
    """A loopback TCP proxy that flips one byte, once, at byte flip_at of the host -> robot stream (or of
    the robot -> host stream, to_robot=False)."""

    def __init__(self, target_port, flip_at, to_robot=True):
        self.target_port, self.flip_at, self.direction = target_port, flip_at, to_robot
        self.sent = 0
        self.flipped = False
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.settimeout(0.2)
        self.port = self.server.getsockname()[1]
        self.stop = False
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while not self.stop:
            try:
                down, _ = self.server.accept()
            except OSError:
                continue
            up = socket.create_connection(("127.0.0.1", self.target_port), timeout=2)
            threading.Thread(target=self._pump, args=(down, up, True), daemon=True).start()
            threading.Thread(target=self._pump, args=(up, down, False), daemon=True).start()

    def _pump(self, src, dst, to_robot):
        to_robot = to_robot == self.direction  # the stream that gets the flip
        src.settimeout(5)
        try:
            while True:
                data = src.recv(4096)
                if not data:
                    break
                if to_robot and not self.flipped and self.sent + len(data) > self.flip_at:
                    i = self.flip_at - self.sent
                    data = data[:i] + bytes([data[i] ^ 0xFF]) + data[i + 1:]
                    self.flipped = True
                if to_robot:
                    self.sent += len(data)
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def close(self):
        self.stop = True
        self.server.close()


def rows(result):
    return {r["robot"]: r for r in result.json()["robots"]}


# ------------------------------------------------------------------ tests

def test_upload_reads_back_and_a_second_upload_is_skipped(cli, robots, plan2):
    folder, plan_id, binaries = plan2
    r1 = robots(1, cli=True)  # the real `ergoplan robot` command
    r2 = robots(2)
    args = ["upload", folder, "--robot", f"1={r1.address}", "--robot", f"2={r2.address}", "--json", *FAST]
    first = cli(*args)
    assert first.code == 0, first.err
    got = rows(first)
    assert [got[i]["action"] for i in (1, 2)] == ["uploaded", "uploaded"]
    firmware = ".".join(map(str, P.FIRMWARE_VERSION))
    assert got[1]["bytes"] == len(binaries[1]) and got[1]["retries"] == 0 and got[1]["firmware"] == firmware
    assert r1.armed() == binaries[1] and r2.armed() == binaries[2]
    assert r1.armed_id() == plan_id
    assert (r1.store / "plan.id").read_text().split("\n")[1] == hashlib.sha256(binaries[1]).hexdigest()
    second = cli(*args)
    assert second.code == 0, second.err
    assert {r["action"] for r in second.json()["robots"]} == {"skipped"}
    assert {r["bytes"] for r in second.json()["robots"]} == {0}
    forced = cli(*args, "--force")
    assert forced.code == 0 and {r["action"] for r in forced.json()["robots"]} == {"uploaded"}
    assert r2.armed() == binaries[2]


def test_human_table_lists_each_robot(cli, robots, plan2):
    folder, plan_id, _ = plan2
    r1 = robots(1)
    result = cli("upload", folder, "--robot", f"1={r1.address}", *FAST)
    assert result.code == 0, result.err
    assert "uploaded" in result.out and plan_id in result.out and "robot 2 has no address" in result.err


def test_a_connection_cut_mid_transfer_resumes(cli, robots, plan2):
    folder, _, binaries = plan2
    r1 = robots(1, "--drop-after-bytes", 10_000)
    result = cli("upload", folder, "--robot", f"1={r1.address}", "--json", *FAST)
    assert result.code == 0, result.err
    row = rows(result)[1]
    assert row["action"] == "uploaded" and row["resumes"] == 1
    # resumed from the robot's offset, not from the start: at most one chunk sent twice
    assert len(binaries[1]) <= row["bytes"] <= len(binaries[1]) + 1024
    assert r1.armed() == binaries[1]


def test_chunks_with_a_bad_crc_are_sent_again(cli, robots, plan2):
    folder, _, binaries = plan2
    r1 = robots(1, "--corrupt-chunk", 3, "--corrupt-chunk", 7)
    result = cli("upload", folder, "--robot", f"1={r1.address}", "--json", *FAST)
    assert result.code == 0, result.err
    row = rows(result)[1]
    assert row["retries"] == 2 and row["bytes"] == len(binaries[1]) + 2 * 1024
    assert r1.armed() == binaries[1]


@pytest.mark.parametrize("to_robot, flip_at", [(True, 5_000), (False, 300)], ids=["chunk", "ack"])
def test_a_garbled_frame_is_sent_again_after_its_timeout(cli, robots, plan2, to_robot, flip_at):
    """A frame that fails its frame CRC is dropped by the receiver: the host's wait times out and it sends
    the chunk again (for a lost ACK the robot acknowledges the repeat without writing it twice)."""
    folder, _, binaries = plan2
    r1 = robots(1)
    proxy = FlipProxy(r1.port, flip_at=flip_at, to_robot=to_robot)
    try:
        result = cli("upload", folder, "--robot", f"1=socket://127.0.0.1:{proxy.port}", "--json",
                     "--timeout", "0.3", "--retries", "3", "--key-file", KEY_FILE)
    finally:
        proxy.close()
    assert result.code == 0, result.err
    assert proxy.flipped and rows(result)[1]["retries"] >= 1
    assert r1.armed() == binaries[1]


def test_a_plan_whose_hash_fails_is_refused_and_the_old_plan_stays(cli, robots, tmp_path, plan2):
    folder, plan_id, binaries = plan2
    other_folder = tmp_path / "other.plan"
    other_id, other = make_plan(other_folder, [1, 2], seed=5)
    r1 = robots(1, "--corrupt-stored", 40)  # chunk 40 is stored damaged: its CRC passed, the SHA-256 will not
    assert cli("upload", folder, "--robot", f"1={r1.address}", *FAST).code == 0  # 28 chunks: untouched
    result = cli("upload", other_folder, "--robot", f"1={r1.address}", "--chunk-size", 512, "--json", *FAST)
    assert result.code == 4
    row = rows(result)[1]
    assert row["action"] == "failed" and "sha256" in row["error"] and "previous plan stays armed" in row["error"]
    assert "ergoplan: robot 1" in result.err
    assert r1.armed() == binaries[1] and r1.armed_id() == plan_id
    assert not (r1.store / "upload.tmp").exists()
    # and a host that claims the wrong hash outright is refused the same way
    with RobotClient(r1.address, fleet_key=KEY, timeout_s=1.0) as client:
        with pytest.raises(LinkError) as info:
            client.upload(other[1], other_id, 1, sha256=hashlib.sha256(b"not the plan").digest())
        assert info.value.code == P.E_SHA256
        assert client.hello().plan_id == plan_id
    assert r1.armed() == binaries[1]


def test_a_robot_with_another_id_is_refused_before_anything_is_sent(cli, robots, plan2):
    folder, _, _ = plan2
    r2 = robots(2, store_name="imposter")
    result = cli("upload", folder, "--robot", f"1={r2.address}", "--json", *FAST)
    assert result.code == 4
    assert "is robot 2, not robot 1: nothing sent" in rows(result)[1]["error"]
    assert sorted(p.name for p in r2.store.iterdir()) == ["logs"]  # no upload.tmp, no upload.meta, no plan


def test_one_of_four_robots_unreachable_the_others_still_done(cli, robots, tmp_path):
    folder = tmp_path / "four.plan"
    plan_id, binaries = make_plan(folder, [1, 2, 3, 4], n=400)
    up = [robots(i) for i in (1, 2, 3)]
    robots_file = tmp_path / "robots.yaml"
    lines = [f"{r.robot_id}: {r.address}" for r in up] + [f"4: socket://127.0.0.1:{free_port()}"]
    robots_file.write_text("\n".join(lines) + "\n")
    t0 = time.monotonic()
    result = cli("upload", folder, "--robots", robots_file, "--json", *FAST)
    assert time.monotonic() - t0 < 10
    assert result.code == 4
    got = rows(result)
    assert [got[i]["action"] for i in (1, 2, 3, 4)] == ["uploaded"] * 3 + ["failed"]
    assert "cannot open" in got[4]["error"]
    assert result.json()["ok"] is False
    for r in up:
        assert r.armed() == binaries[r.robot_id]
    assert "robot 4 (socket://127.0.0.1:" in result.err


def test_start_stop_and_fetch_logs(cli, robots, tmp_path, plan2):
    folder, plan_id, binaries = plan2
    r1, r2 = robots(1), robots(2)
    fleet_args = ["--robot", f"1={r1.address}", "--robot", f"2={r2.address}", *FAST]
    started = cli("start", folder, *fleet_args, "--delay", "0.4", "--json")
    assert started.code == 0, started.err
    got = rows(started)
    assert {got[i]["action"] for i in (1, 2)} == {"started"}
    assert all(0 < got[i]["delay_ms"] <= 400 for i in (1, 2)) and all(got[i]["uploaded"] for i in (1, 2))
    assert r1.armed() == binaries[1]
    time.sleep(0.7)
    with RobotClient(r1.address, fleet_key=KEY, timeout_s=1.0) as client:
        assert client.hello().state_name in ("running", "fault")
    again = cli("start", folder, *fleet_args, "--delay", "0.4", "--json")  # already running: refused
    assert again.code == 4 and "ergoplan stop" in again.err
    stopped = cli("stop", *fleet_args, "--json")
    assert stopped.code == 0, stopped.err
    assert {r["state"] for r in stopped.json()["robots"]} == {"armed"}
    logdir = tmp_path / "logs"
    fetched = cli("fetch-logs", folder, "-o", logdir, *fleet_args, "--json")
    assert fetched.code == 0, fetched.err
    for rid in (1, 2):
        data = (logdir / f"robot-{rid}.log").read_bytes()
        log = fwlog.decode_log(data)
        assert log.robot_id == rid and log.plan_sha256 == hashlib.sha256(binaries[rid]).digest()
        codes = [e[1] for e in log.events]
        assert codes[0] == fwlog.EV_START and codes[-1] == fwlog.EV_STOP and log.poses
        assert rows(fetched)[rid]["bytes"] == len(data) and rows(fetched)[rid]["partial"] is False
    index = json.loads((logdir / "logs.json").read_text())
    assert index["plan_id"] == plan_id and [e["file"] for e in index["robots"]] == ["robot-1.log", "robot-2.log"]
    assert not [p for p in logdir.iterdir() if p.name.startswith(".")]  # no temporary files left


def test_start_sends_no_start_unless_every_robot_is_ready(cli, robots, plan2):
    folder, _, _ = plan2
    r1 = robots(1)
    result = cli("start", folder, "--robot", f"1={r1.address}", "--robot", f"2=socket://127.0.0.1:{free_port()}",
                 "--json", *FAST)
    assert result.code == 4
    got = rows(result)
    assert got[1]["action"] == "not started" and got[2]["action"] == "failed"
    with RobotClient(r1.address, fleet_key=KEY, timeout_s=1.0) as client:
        assert client.hello().state_name == "armed"  # armed by the upload, never started


def test_fetch_logs_refuses_a_log_of_another_plan(cli, robots, tmp_path, plan2):
    folder, _, _ = plan2
    r1 = robots(1)
    nolog = cli("fetch-logs", folder, "-o", tmp_path / "l", "--robot", f"1={r1.address}", *FAST)
    assert nolog.code == 4 and "no as-built log" in nolog.err
    assert cli("start", folder, "--robot", f"1={r1.address}", "--delay", "0.2", *FAST).code == 0
    time.sleep(0.3)
    other = tmp_path / "other.plan"
    make_plan(other, [1], seed=9)
    result = cli("fetch-logs", other, "-o", tmp_path / "l", "--robot", f"1={r1.address}", *FAST)
    assert result.code == 4 and "another plan" in result.err
    assert not (tmp_path / "l" / "robot-1.log").exists()
    cli("stop", "--robot", f"1={r1.address}", *FAST)


@pytest.mark.parametrize("robot_option, message", [
    ("1=bogus://x", "unknown scheme 'bogus'"),
    ("1=socket://127.0.0.1", "expected socket://HOST:PORT"),
    ("1=socket://127.0.0.1:99999", "expected socket://HOST:PORT"),
    ("x=/dev/ttyACM0", "robot id 'x' is not an integer"),
    ("/dev/ttyACM0", "expected ID=ADDRESS"),
    ("1=robot.local:3333", "not a device path or a URL"),
    ("7=/dev/ttyACM0", "robot 7 not in the plan"),
    ("1=ble://C0:FF:EE:00:00:01", "the ble transport is not installed"),
])
def test_bad_addresses_are_one_line_errors_exit_2(cli, plan2, robot_option, message):
    folder, _, _ = plan2
    result = cli("upload", folder, "--robot", robot_option)
    assert result.code == 2, result.err
    lines = result.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ergoplan: ") and message in lines[0]


def test_robots_file_errors_exit_2(cli, tmp_path, plan2):
    folder, _, _ = plan2
    bad = tmp_path / "r.yaml"
    for text, message in [("- a\n- b\n", "expected a mapping"), ("1: [x]\n", "address must be a string"),
                          ('{"1": "socket://h:1", "2": "socket://h:1"}', "same address")]:
        bad.write_text(text)
        result = cli("upload", folder, "--robots", bad)
        assert result.code == 2 and message in result.err, result.err
    assert "no robots" in cli("stop").err


def test_virtual_robot_rejects_a_bad_listen_address(cli):
    result = cli("robot", "--listen", "nowhere", "--id", "1", "--store", "x")
    assert result.code == 2 and "expected HOST:PORT" in result.err


# ------------------------------------------------------------------ the robot contract before START

def feed_fixes(port, pose, stop, period_s=0.05):
    """A stand-in for the camera hub: FIX frames of `pose` to the robot's TCP link until stop is set."""
    with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
        while not stop.is_set():
            s.sendall(P.encode_frame(P.FIX, P.encode_fix(*pose, age_ms=0)))
            stop.wait(period_s)


def test_hello_reports_the_config_hash_and_a_fix_age(robots, plan2):
    folder, plan_id, binaries = plan2
    r1, r2 = robots(1), robots(2, "--no-self-fix")
    with RobotClient(r1.address, fleet_key=KEY, timeout_s=1.0) as client:
        client.upload(binaries[1], plan_id, 1)
        hello = client.hello()
    assert hello.config_hash == contract.config_hash(fwconfig.Config()) == contract.model_hash(
        (75, 29.6, 75, 200, 0, 0, 3.9))
    assert hello.fix_age_ms is not None and 0 <= hello.fix_age_ms <= 300  # its own feed, every 100 ms
    assert hello.reset_cause is None and hello.battery_mv is None  # a host process has neither
    doc = hello.to_json()
    assert doc["config_hash"] == f"{hello.config_hash:08x}" and doc["reset_cause"] is None
    with RobotClient(r2.address, fleet_key=KEY, timeout_s=1.0) as client:
        assert client.hello().fix_age_ms is None


def test_start_is_refused_for_the_whole_fleet_while_a_robot_has_no_fix(cli, robots, plan2):
    folder, _, _ = plan2
    r1, r2 = robots(1), robots(2, "--no-self-fix")
    result = cli("start", folder, "--robot", f"1={r1.address}", "--robot", f"2={r2.address}", "--json", *FAST)
    assert result.code == 4
    got = rows(result)
    assert got[1]["action"] == "not started" and got[2]["action"] == "failed"
    assert got[2]["error"] == "no localization fix (is the camera hub feeding it?)"
    assert "ergoplan: robot 2 (socket://127.0.0.1:" in result.err and "no localization fix" in result.err
    for r in (r1, r2):
        with RobotClient(r.address, fleet_key=KEY, timeout_s=1.0) as client:
            assert client.hello().state_name == "armed"  # armed by the upload, never started


def test_a_robot_without_self_fix_starts_on_fixes_from_its_link_and_refuses_start_without(robots, plan2):
    """The firmware's own refusal (no host check in between), then FIX messages over TCP as a hub sends."""
    folder, plan_id, binaries = plan2
    r2 = robots(2, "--no-self-fix")
    with RobotClient(r2.address, fleet_key=KEY, timeout_s=1.0, retries=1) as client:
        client.upload(binaries[2], plan_id, 2)
        with pytest.raises(LinkError) as err:
            client.start_at(time.monotonic() + 0.3)
        assert err.value.code == P.E_NO_FIX and "no localization fix yet" in str(err.value)
        stop = threading.Event()
        rec0 = decode_binary(binaries[2])[3][0]
        hub = threading.Thread(target=feed_fixes, args=(r2.port, (float(rec0["x_mm"]), float(rec0["y_mm"]),
                                                                   float(rec0["heading_rad"])), stop), daemon=True)
        hub.start()
        try:
            deadline = time.monotonic() + 3.0
            while client.hello().fix_age_ms is None and time.monotonic() < deadline:
                time.sleep(0.05)
            assert client.hello().fix_age_ms is not None and client.hello().fix_age_ms < 300
            client.start_at(time.monotonic() + 0.2)
            time.sleep(0.5)
            assert client.hello().state_name in ("running", "fault")
            client.stop()
        finally:
            stop.set()
            hub.join(timeout=3)


def test_start_is_refused_for_a_robot_whose_config_is_another_robot_model(cli, robots, plan2, tmp_path):
    folder, _, binaries = plan2
    assert cli("robot-config", folder, "-o", tmp_path / "configs").code == 0
    wrong = json.loads((tmp_path / "configs" / "robot-2.json").read_text())
    wrong["wheel_base_mm"] = 60.0
    (tmp_path / "wrong-2.json").write_text(json.dumps(wrong))
    r1 = robots(1, "--config", tmp_path / "configs" / "robot-1.json")
    r2 = robots(2, "--config", tmp_path / "wrong-2.json")
    result = cli("start", folder, "--robot", f"1={r1.address}", "--robot", f"2={r2.address}", "--json", *FAST)
    assert result.code == 4
    got = rows(result)
    assert got[1]["action"] == "not started" and got[2]["action"] == "failed"
    assert "robot model mismatch" in got[2]["error"] and "wheel_base_mm: plan 29.6, robot 60" in got[2]["error"]
    assert r2.armed() is None and r1.armed() == binaries[1]  # the mismatched plan was never armed


def test_start_is_refused_when_a_robot_rebooted_with_another_config_under_an_armed_plan(cli, robots, plan2, tmp_path):
    """The plan is armed (upload skipped), but the robot's config changed: its hash tells the host."""
    folder, plan_id, binaries = plan2
    r1 = robots(1)
    with RobotClient(r1.address, fleet_key=KEY, timeout_s=1.0) as client:
        client.upload(binaries[1], plan_id, 1)
    r1.proc.terminate()
    r1.proc.wait(timeout=5)
    (tmp_path / "wrong-1.json").write_text(json.dumps({"robot_id": 1, "dimple_rate_hz": 2.0}))
    again = robots(1, "--config", tmp_path / "wrong-1.json")
    result = cli("start", folder, "--robot", f"1={again.address}", "--json", *FAST)
    assert result.code == 4
    error = rows(result)[1]["error"]
    want = contract.model_hash((75, 29.6, 75, 200, 0, 0, 3.9))
    have = contract.config_hash(fwconfig.Config({"dimple_rate_hz": 2.0}))
    assert error == (f"its config does not match the plan's robot model (config hash {have:08x}, the plan's "
                     f"{want:08x}): write its /config.json with `ergoplan robot-config`")
    with RobotClient(again.address, fleet_key=KEY, timeout_s=1.0) as client:
        hello = client.hello()
        assert hello.plan_id == plan_id and hello.state_name == "idle"  # on file, but not armed
        with pytest.raises(LinkError) as err:
            client.start_at(time.monotonic() + 0.3)
        assert err.value.code == P.E_MODEL and "dimple_rate_hz: plan 3.9, robot 2" in str(err.value)


def test_status_reports_hello_and_with_a_plan_names_the_robot_that_is_not_ready(cli, robots, plan2):
    folder, plan_id, _ = plan2
    r1, r2 = robots(1), robots(2, "--no-self-fix")
    fleet_args = ["--robot", f"1={r1.address}", "--robot", f"2={r2.address}", *FAST]
    plain = cli("status", *fleet_args, "--json")
    assert plain.code == 0, plain.err
    got = rows(plain)
    assert got[1]["state"] == "idle" and got[1]["config_hash"] == f"{contract.config_hash(fwconfig.Config()):08x}"
    assert got[1]["fix_age_ms"] is not None and got[2]["fix_age_ms"] is None  # r1 feeds itself from boot
    assert got[1]["reset_cause"] is None and got[1]["battery_v"] is None
    checked = cli("status", "--plan", folder, *fleet_args, "--json")
    assert checked.code == 4
    got = rows(checked)
    assert got[1]["action"] == "ready" and got[1]["error"] is None
    assert got[2]["action"] == "not ready"
    assert got[2]["error"] == "no localization fix (is the camera hub feeding it?)"
    table = cli("status", *fleet_args)
    assert table.code == 0 and "config hash" in table.out and "idle" in table.out


# ------------------------------------------------------------------ fleet authentication

def test_a_keyed_robot_refuses_hosts_without_its_key_and_a_robots_file_can_name_the_key(cli, robots, plan2, tmp_path):
    folder, plan_id, binaries = plan2
    r1 = robots(1)
    locked = robots(2, key_file=None)
    plain = ["--timeout", "1.0", "--retries", "1"]
    result = cli("upload", folder, "--robot", f"1={r1.address}", *plain)
    assert result.code == 4
    assert f"robot 1 ({r1.address}): robot 1 requires fleet authentication: give --key-file" in result.err
    wrong = tmp_path / "wrong.key"
    wrong.write_text("ab" * 32 + "\n")
    result = cli("upload", folder, "--robot", f"1={r1.address}", "--key-file", wrong, *plain)
    assert result.code == 4 and "robot 1 did not prove the fleet key" in result.err
    result = cli("upload", folder, "--robot", f"2={locked.address}", *FAST)
    assert result.code == 4 and "robot 2 has no fleet key and refuses every change" in result.err
    assert r1.armed() is None and locked.armed() is None
    bad = tmp_path / "bad.key"
    bad.write_text("not a key")
    result = cli("upload", folder, "--robot", f"1={r1.address}", "--key-file", bad, *plain)
    assert result.code == 2 and "not a fleet key" in result.err
    # a bare BEGIN from anyone on the network: ERR E_AUTH, counted in HELLO and logged on the robot
    with socket.create_connection(("127.0.0.1", r1.port), timeout=2) as s:
        s.sendall(P.encode_frame(P.BEGIN, P.encode_begin("x", 1000, bytes(32))))
        dec, frames = P.FrameDecoder(), []
        while not frames:
            frames = dec.feed(s.recv(4096))
    assert frames[0][0] == P.ERR and P.decode_err(frames[0][1])[0] == P.E_AUTH
    # the robots file names the key (relative to itself)
    (tmp_path / "fleet").mkdir()
    (tmp_path / "fleet" / "fleet.key").write_text(KEY_FILE.read_text())
    robots_file = tmp_path / "fleet" / "robots.yaml"
    robots_file.write_text(f"key_file: fleet.key\nrobots:\n  1: {r1.address}\n")
    result = cli("upload", folder, "--robots", robots_file, "--json", "--timeout", "1.0")
    assert result.code == 0, result.err
    assert r1.armed() == binaries[1]
    status = cli("status", "--robots", robots_file, "--json")
    robot = json.loads(status.out)["robots"][0]
    assert robot["auth"] == "key" and robot["auth_refusals"] == 1
    stderr = (tmp_path / "robot-1-0.stderr").read_text()
    assert "auth refused message 0x02" in stderr and "(1 refusals)" in stderr


def test_robot_config_provisions_the_fleet_key_and_never_prints_it(cli, robots, plan2, tmp_path):
    folder, plan_id, binaries = plan2
    result = cli("robot-config", folder, "--robot-id", 1, "-o", tmp_path / "robot-1.json", "--key-file", KEY_FILE,
                 "--json")
    assert result.code == 0, result.err
    assert KEY.hex() not in result.out and json.loads(result.out)["robots"][0]["settings"]["fleet_key"] == "(set)"
    written = json.loads((tmp_path / "robot-1.json").read_text())
    assert written["fleet_key"] == KEY.hex() and "auth" not in written  # the firmware's default: "key"
    r1 = robots(1, "--config", tmp_path / "robot-1.json", key_file=None)
    refused = cli("upload", folder, "--robot", f"1={r1.address}", "--timeout", "1.0")
    assert refused.code == 4 and "requires fleet authentication" in refused.err
    assert cli("upload", folder, "--robot", f"1={r1.address}", *FAST).code == 0
    assert r1.armed() == binaries[1]
