"""Many robots at once: their addresses, the plan's per-robot files, and one thread per robot.

A robot that fails never stops the others: each returns a `RobotResult`, failed or not, and the caller
decides the exit status. `start_fleet` is the exception that needs every robot: it prepares all of them
(plan armed, identity checked, the robot's config hash equal to the hash of the plan's robot model, a
localization fix at most max_fix_age_ms old, a battery, where the board reports one, of at least
min_battery_mv) and sends START to none unless all are ready, then sends
START to all with delays that aim at one common instant.
"""

from __future__ import annotations

import hashlib
import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import yaml

from ergofw import auth, contract, planfile
from ergofw import log as fwlog

from .. import safeyaml
from ..errors import ErgoplanError, InputError, RobotError
from ..plan import load_plan
from .client import RobotClient
from .transport import check_address

ProgressFor = Callable[[int], Callable[[int, int], None] | None]  # robot id -> (done, total) callback

LOG_NAME = "robot-{id}.log"
LOG_INDEX = "logs.json"
MAX_FIX_AGE_MS = 500  # the firmware's default loc_timeout_ms: an older fix would stop it on its first step
MIN_BATTERY_MV = 3700  # a 1S LiPo at rest near half charge: about an hour of driving and dimpling left


@dataclass(frozen=True)
class RobotResult:
    """What happened to one robot; `action` is what was done, or "failed" with `error` saying why."""

    robot_id: int
    address: str
    action: str
    plan_id: str | None = None
    bytes: int = 0
    seconds: float = 0.0
    error: str | None = None
    detail: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_json(self) -> dict:
        return {"robot": self.robot_id, "address": self.address, "action": self.action, "plan_id": self.plan_id,
                "bytes": self.bytes, "seconds": round(self.seconds, 3), "error": self.error, **self.detail}


@dataclass(frozen=True)
class PlanFile:
    robot_id: int
    name: str
    data: bytes
    sha256: str


@dataclass(frozen=True)
class ClientOptions:
    timeout_s: float = 2.0
    retries: int = 5
    reconnects: int = 5
    chunk_size: int = 1024
    baudrate: int = 115200
    fleet_key: bytes | None = None

    def client(self, address: str) -> RobotClient:
        from .transport import make_transport

        return RobotClient(address, timeout_s=self.timeout_s, retries=self.retries, reconnects=self.reconnects,
                           chunk_size=self.chunk_size,
                           transport_factory=lambda a: make_transport(a, baudrate=self.baudrate),
                           fleet_key=self.fleet_key)


MAX_KEY_FILE_BYTES = 4096


def load_key_file(path: Path) -> bytes:
    """The fleet key from a key file: 64 hex digits (32 bytes), whitespace around them ignored."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_KEY_FILE_BYTES + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read the fleet key: {exc.strerror or exc}") from None
    if len(raw) > MAX_KEY_FILE_BYTES:
        raise InputError(f"{path}: not a fleet key file (over {MAX_KEY_FILE_BYTES} bytes)")
    try:
        return auth.parse_key(raw.decode("ascii"))
    except (UnicodeDecodeError, auth.KeyFormatError) as exc:
        reason = exc if isinstance(exc, auth.KeyFormatError) else "not ASCII text"
        raise InputError(f"{path}: not a fleet key ({reason}); make one with "
                         "`python3 -c \"import secrets; print(secrets.token_hex(32))\" > fleet.key`") from None


def robots_file_key(path: Path) -> Path | None:
    """The key file a robots file names (`key_file:` beside `robots:`), relative to the robots file."""
    document = _robots_document(Path(path))
    if isinstance(document, dict) and "robots" in document and "key_file" in document:
        value = document["key_file"]
        if not isinstance(value, str) or not value.strip():
            raise InputError(f"{path}: key_file must be a file name, found {value!r}")
        return Path(path).parent / value.strip()
    return None


def fleet_key(key_file: Path | None, robots_file: Path | None) -> bytes | None:
    """The fleet key from --key-file, else from the robots file's key_file; None if neither names one."""
    if key_file is None and robots_file is not None:
        key_file = robots_file_key(robots_file)
    return load_key_file(key_file) if key_file is not None else None


# ------------------------------------------------------------------ addresses

def _robot_id(text: str, where: str) -> int:
    try:
        value = int(str(text).strip())
    except ValueError:
        raise InputError(f"{where}: robot id {text!r} is not an integer") from None
    if not 0 <= value <= 0xFFFF:
        raise InputError(f"{where}: robot id {value} is outside 0..65535")
    return value


def parse_robot_option(text: str) -> tuple[int, str]:
    """`ID=ADDRESS` -> (id, address)."""
    if "=" not in text:
        raise InputError(f"--robot {text!r}: expected ID=ADDRESS, e.g. 1=/dev/ttyACM0 or 2=socket://host:3333")
    rid, address = text.split("=", 1)
    return _robot_id(rid, f"--robot {text!r}"), check_address(address)


def load_robots_file(path: Path) -> dict[int, str]:
    """A YAML or JSON mapping robot id -> address (optionally under a top-level `robots` key, then
    beside an optional `key_file`)."""
    path = Path(path)
    document = _robots_document(path)
    if isinstance(document, dict) and "robots" in document and set(document) <= {"robots", "key_file"}:
        document = document["robots"]
    if not isinstance(document, dict) or not document:
        raise InputError(f"{path}: expected a mapping of robot id to address, e.g. `1: /dev/ttyACM0`")
    out: dict[int, str] = {}
    for key, value in document.items():
        rid = _robot_id(key, f"{path}")
        if not isinstance(value, str):
            raise InputError(f"{path}: robot {rid}: address must be a string, found {value!r}")
        out[rid] = check_address(value)
    return out


def _robots_document(path: Path):
    try:
        raw = path.read_bytes()
        if (large := safeyaml.too_large(len(raw))) is not None:
            raise InputError(f"{path}: {large}")
        document = safeyaml.load(raw.decode("utf-8", errors="replace"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"{path}: not valid YAML or JSON: {str(exc).splitlines()[0]}") from None
    return document


def robot_addresses(robot_options: list[str] | None, robots_file: Path | None) -> dict[int, str]:
    """The fleet's addresses from --robot options and a --robots file (each id once)."""
    out: dict[int, str] = dict(load_robots_file(robots_file)) if robots_file else {}
    for text in robot_options or []:
        rid, address = parse_robot_option(text)
        if rid in out:
            raise InputError(f"robot {rid} is given twice ({out[rid]} and {address})")
        out[rid] = address
    if not out:
        raise InputError("no robots: give --robot ID=ADDRESS (repeatable) or --robots FILE")
    seen: dict[str, int] = {}
    for rid, address in out.items():
        if address in seen and not address.startswith("loop://"):
            raise InputError(f"robots {seen[address]} and {rid} have the same address {address}")
        seen[address] = rid
    return dict(sorted(out.items()))


def plan_files(folder: Path) -> tuple[str, dict[int, PlanFile]]:
    """The plan id and each robot's binary, checked against the manifest (load_plan's checks)."""
    plan = load_plan(folder)
    files = {}
    for entry in plan.manifest.robots:
        binary = entry.files["binary"]
        data = (Path(folder) / binary.name).read_bytes()
        files[int(entry.id)] = PlanFile(int(entry.id), binary.name, data, binary.sha256)
    return plan.plan_id, files


def match_plan(addresses: dict[int, str], files: dict[int, PlanFile]) -> list[int]:
    """Every addressed robot must be in the plan; returns the plan's robots without an address."""
    unknown = sorted(set(addresses) - set(files))
    if unknown:
        raise InputError(f"robot {', '.join(map(str, unknown))} not in the plan (it has robots "
                         f"{', '.join(map(str, sorted(files)))})")
    return sorted(set(files) - set(addresses))


# ------------------------------------------------------------------ running

def _failed(rid: int, address: str, action: str, t0: float, exc: BaseException, plan_id=None) -> RobotResult:
    message = str(exc) if isinstance(exc, ErgoplanError) else f"{type(exc).__name__}: {exc}"
    return RobotResult(rid, address, "failed", plan_id, 0, time.monotonic() - t0, message, {"step": action})


def run_parallel(addresses: dict[int, str], work: Callable[[int, str], RobotResult], action: str,
                 plan_id: str | None = None) -> list[RobotResult]:
    """work(robot_id, address) for every robot in its own thread; exceptions become failed results."""
    def guarded(item):
        rid, address = item
        t0 = time.monotonic()
        try:
            return work(rid, address)
        except Exception as exc:  # one robot's failure is reported, never raised across the fleet
            return _failed(rid, address, action, t0, exc, plan_id)

    if not addresses:
        return []
    with ThreadPoolExecutor(max_workers=len(addresses), thread_name_prefix="robot") as pool:
        return list(pool.map(guarded, addresses.items()))


def upload_fleet(addresses: dict[int, str], plan_id: str, files: dict[int, PlanFile], options: ClientOptions,
                 force: bool = False, progress_for: ProgressFor = lambda rid: None) -> list[RobotResult]:
    def work(rid, address):
        t0 = time.monotonic()
        with options.client(address) as client:
            r = client.upload(files[rid].data, plan_id, rid, force=force, progress=progress_for(rid))
            firmware = client.last_hello.to_json()["firmware"] if client.last_hello else None
        return RobotResult(rid, address, "skipped" if r.skipped else "uploaded", plan_id, r.bytes_sent,
                           time.monotonic() - t0, None,
                           {"size": r.size, "retries": r.retries, "resumes": r.resumes, "firmware": firmware})

    return run_parallel(addresses, work, "upload", plan_id)


def stop_fleet(addresses: dict[int, str], options: ClientOptions) -> list[RobotResult]:
    def work(rid, address):
        t0 = time.monotonic()
        with options.client(address) as client:
            client.stop()  # first, whoever it is: stopping is always safe
            hello = client.hello()
        detail = {"state": hello.state_name}
        if hello.robot_id != rid:
            return RobotResult(rid, address, "failed", hello.plan_id or None, 0, time.monotonic() - t0,
                               f"the robot there is robot {hello.robot_id}, not robot {rid} (it was stopped)", detail)
        return RobotResult(rid, address, "stopped", hello.plan_id or None, 0, time.monotonic() - t0, None, detail)

    return run_parallel(addresses, work, "stop")


RUN_COMMANDS = {"pause": ("pause", "paused"), "resume": ("resume", "resumed"), "abort": ("abort", "aborted")}


def command_fleet(addresses: dict[int, str], options: ClientOptions, command: str) -> list[RobotResult]:
    """PAUSE, RESUME or ABORT (`command` a key of RUN_COMMANDS) every robot, identity checked first."""
    method, done = RUN_COMMANDS[command]

    def work(rid, address):
        t0 = time.monotonic()
        with options.client(address) as client:
            client.expect_robot(rid)
            getattr(client, method)()
            hello = client.hello()
        return RobotResult(rid, address, done, hello.plan_id or None, 0, time.monotonic() - t0, None,
                           {"state": hello.state_name})

    return run_parallel(addresses, work, command)


def readiness_problem(hello, plan_data: bytes, max_fix_age_ms: int,
                      min_battery_mv: int = MIN_BATTERY_MV) -> str | None:
    """Why the robot that sent hello must not be started (its config is not the plan's robot model, it has no fresh
    localization fix, or the battery it reports is under min_battery_mv), or None. A robot whose board has no
    battery input is not judged on it."""
    want = contract.model_hash(planfile.decode_header(plan_data[:planfile.HEADER_SIZE]).model)
    if hello.config_hash != want:
        return (f"its config does not match the plan's robot model (config hash "
                f"{hello.config_hash:08x}, the plan's {want:08x}): write its /config.json with "
                "`ergoplan robot-config`")
    if hello.fix_age_ms is None:
        return "no localization fix (is the camera hub feeding it?)"
    if hello.fix_age_ms > max_fix_age_ms:
        return f"last localization fix {hello.fix_age_ms} ms old, over {max_fix_age_ms} ms"
    if hello.battery_mv is not None and hello.battery_mv < min_battery_mv:
        return (f"battery at {hello.battery_mv / 1000:.2f} V, under {min_battery_mv / 1000:.2f} V: charge or swap it "
                "(or lower --min-battery-v)")
    return None


def status_fleet(addresses: dict[int, str], options: ClientOptions, files: dict[int, PlanFile] | None = None,
                 max_fix_age_ms: int = MAX_FIX_AGE_MS, min_battery_mv: int = MIN_BATTERY_MV) -> list[RobotResult]:
    """HELLO every robot; with the plan's files, a robot that start would refuse is a failed result."""
    def work(rid, address):
        t0 = time.monotonic()
        with options.client(address) as client:
            hello = client.expect_robot(rid)
        detail = hello.to_json()
        problem = None
        if files is not None and rid in files:
            problem = readiness_problem(hello, files[rid].data, max_fix_age_ms, min_battery_mv)
        action = "answered" if files is None else ("ready" if problem is None else "not ready")
        return RobotResult(rid, address, action, hello.plan_id or None, 0, time.monotonic() - t0, problem, detail)

    return run_parallel(addresses, work, "status")


def start_fleet(addresses: dict[int, str], plan_id: str, files: dict[int, PlanFile], options: ClientOptions,
                delay_s: float, progress_for: ProgressFor = lambda rid: None,
                max_fix_age_ms: int = MAX_FIX_AGE_MS, min_battery_mv: int = MIN_BATTERY_MV) -> list[RobotResult]:
    """Arm (upload where needed) every robot, check each is the plan's robot model with a fresh fix and
    charge enough, then START all so that they begin at one instant.

    If any robot is not ready, none is started.
    """
    clients: dict[int, RobotClient] = {}
    t0 = time.monotonic()

    def prepare(rid, address):
        client = options.client(address).connect()
        clients[rid] = client
        r = client.upload(files[rid].data, plan_id, rid, progress=progress_for(rid))
        hello = client.hello()
        if hello.plan_id != plan_id:
            raise RobotError(f"robot {rid} has {hello.plan_id or 'no plan'} armed after the upload, not {plan_id}")
        if hello.busy:
            raise RobotError(f"robot {rid} is {hello.state_name}: run `ergoplan stop` first")
        problem = readiness_problem(hello, files[rid].data, max_fix_age_ms, min_battery_mv)
        if problem is not None:
            raise RobotError(problem)
        return RobotResult(rid, address, "ready", plan_id, r.bytes_sent, time.monotonic() - t0, None,
                           {"uploaded": not r.skipped, "rtt_ms": round(hello.rtt_s * 1000, 2),
                            "fix_age_ms": hello.fix_age_ms, "config_hash": f"{hello.config_hash:08x}",
                            "reset_cause": hello.reset_name,
                            "battery_v": None if hello.battery_mv is None else hello.battery_mv / 1000})

    try:
        ready = run_parallel(addresses, prepare, "prepare", plan_id)
        if not all(r.ok for r in ready):
            return [r if not r.ok else RobotResult(r.robot_id, r.address, "not started", plan_id, r.bytes,
                                                   r.seconds, None, r.detail) for r in ready]
        start_at = time.monotonic() + delay_s
        by_id = {r.robot_id: r for r in ready}

        def start(rid, address):
            client = clients[rid]
            one_way = client.last_hello.rtt_s / 2 if client.last_hello else 0.0
            delay_ms = client.start_at(start_at, one_way)
            prev = by_id[rid]
            return RobotResult(rid, address, "started", plan_id, prev.bytes, time.monotonic() - t0, None,
                               {**prev.detail, "delay_ms": delay_ms})

        return run_parallel(addresses, start, "start", plan_id)
    finally:
        for client in clients.values():
            client.close()


def fetch_fleet(addresses: dict[int, str], files: dict[int, PlanFile], options: ClientOptions, out_dir: Path,
                plan_id: str, write: Callable[[Path, bytes], None],
                progress_for: ProgressFor = lambda rid: None) -> list[RobotResult]:
    """Each robot's as-built log into out_dir/robot-<id>.log, written atomically by `write`."""
    def work(rid, address):
        t0 = time.monotonic()
        with options.client(address) as client:
            hello = client.expect_robot(rid)
            data = client.fetch_log(progress_for(rid))
        if not data:
            raise RobotError(f"robot {rid} has no as-built log (it has not run a plan yet)")
        try:
            log = fwlog.decode_log(data)
        except fwlog.LogFormatError as exc:
            raise RobotError(f"robot {rid}: its log does not decode: {exc}") from None
        if log.robot_id != rid:
            raise RobotError(f"robot {rid}: its log says robot {log.robot_id}")
        if log.plan_sha256.hex() != files[rid].sha256:
            raise RobotError(f"robot {rid}: its log is of another plan (sha256 {log.plan_sha256.hex()[:12]}..., "
                             f"this plan's {files[rid].name} is {files[rid].sha256[:12]}...): not written")
        name = LOG_NAME.format(id=rid)
        write(out_dir / name, data)
        detail = {"file": name, "state": hello.state_name, "poses": len(log.poses), "dimples": len(log.dimples),
                  "events": len(log.events), "sha256": hashlib.sha256(data).hexdigest(),
                  "partial": hello.busy or log.trailing_bytes > 0}
        return RobotResult(rid, address, "fetched", plan_id, len(data), time.monotonic() - t0, None, detail)

    return run_parallel(addresses, work, "fetch-logs", plan_id)


def log_index(plan_id: str, results: list[RobotResult], previous: dict | None = None) -> bytes:
    """LOGDIR/logs.json: which file holds which robot's log of which plan (entries of an earlier fetch
    of the same plan are kept for the robots not fetched now)."""
    robots = {r.robot_id: {"robot": r.robot_id, "file": r.detail["file"], "bytes": r.bytes,
                           "sha256": r.detail["sha256"], "partial": r.detail["partial"]} for r in results if r.ok}
    if previous and previous.get("plan_id") == plan_id:
        for entry in previous.get("robots", []):
            if isinstance(entry, dict) and isinstance(entry.get("robot"), int) and entry["robot"] not in robots:
                robots[entry["robot"]] = entry
    doc = {"format": "ergoplan-as-built", "plan_id": plan_id, "fetched_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "robots": [robots[k] for k in sorted(robots)]}
    return (json.dumps(doc, indent=2) + "\n").encode()

