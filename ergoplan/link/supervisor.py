"""`ergoplan run`: one job on a fleet, checked, started at one instant, watched, and recorded.

The job's state lives in a run folder beside the plan (`<plan>.run/`):

    state.json    the supervisor's view, rewritten atomically after every heartbeat (schemas/README.md)
    events.jsonl  append-only: one JSON object a line (started, state changes, faults, pauses, ...)
    logs/         each robot's as-built log as fetched (robot-<id>.log, logs.json), for `verify --as-built`
    run.json      the run record, written once the job has ended (done or aborted)

The robots keep running while no supervisor watches them: a supervisor killed mid-run is picked up
by `ergoplan run PLAN --resume`, which reads state.json, asks every robot where it is, and watches on.
Progress comes from each robot's own log (fetched incrementally over the link each heartbeat: the
dimples placed and the plan clock), so a resumed supervisor counts exactly what the robots did.

A robot that faults (HELLO state `fault` with a latched fault, or any stopping fault that lasts over
`fault_grace_s`: the firmware clears a tracking or localization fault itself and rejoins) or has not
answered for `lost_after_s` is a fault; with
on_fault "pause" every robot still answering is paused and the supervisor ends (exit 4) until an
operator runs `--resume` (robots it paused are resumed; a robot still lost is left out of the job);
with "abort" every robot is aborted and the job ends; with "replan" the others are paused too, and the
command (cli/run.py) re-plans the rest without the robot, aborts the paused runs, and starts the
continuation plan on the others: a new segment of the job (its plan and its logs in the run folder).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from ergofw import faults as fwfaults
from ergofw import log as fwlog
from ergofw import protocol as P

from ..errors import InputError, RobotError
from ..files import atomic_write_bytes
from . import fleet
from .client import LinkError, RobotClient
from .transport import TransportError

STATE_FORMAT = "ergoplan-run-state"
RECORD_FORMAT = "ergoplan-run-record"
FORMAT_VERSION = 1
ON_FAULT = ("pause", "abort", "replan")
ENDED = ("done", "aborted")                  # robot states that end its part of the job
PHASES = ("starting", "running", "paused", "done", "aborted")
LATCHED = fwfaults.F_LATCHED | fwfaults.F_JAMMED | fwfaults.F_INTERNAL  # faults only a new START clears


def run_folder(plan: Path) -> Path:
    plan = Path(plan)
    return plan.with_name(plan.name.rstrip("/") + ".run")


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()) 


@dataclass
class RobotView:
    """What the supervisor knows of one robot (a row of state.json)."""

    robot_id: int
    address: str
    planned_dimples: int
    plan_end_ms: int
    state: str = "unknown"
    faults: int = 0
    dimples: int = 0
    plan_ms: int = 0
    firmware: str | None = None
    config_hash: str | None = None
    last_seen: str | None = None
    error: str | None = None
    lost: bool = False            # left out of the job (lost and not regained)
    paused_by_supervisor: bool = False
    log_bytes: int = 0
    log_sha256: str | None = None
    earlier_dimples: int = 0      # placed in the job's earlier segments (plans before a re-plan)

    def to_json(self) -> dict:
        return {"robot": self.robot_id, "address": self.address, "state": self.state, "faults": self.faults,
                "dimples": self.dimples, "planned_dimples": self.planned_dimples, "plan_ms": self.plan_ms,
                "plan_end_ms": self.plan_end_ms, "firmware": self.firmware, "config_hash": self.config_hash,
                "last_seen": self.last_seen, "error": self.error, "lost": self.lost,
                "paused_by_supervisor": self.paused_by_supervisor, "log_bytes": self.log_bytes,
                "log_sha256": self.log_sha256, "earlier_dimples": self.earlier_dimples}

    @classmethod
    def from_json(cls, d: dict) -> "RobotView":
        return cls(int(d["robot"]), d["address"], int(d["planned_dimples"]), int(d["plan_end_ms"]), d["state"],
                   int(d["faults"]), int(d["dimples"]), int(d["plan_ms"]), d.get("firmware"), d.get("config_hash"),
                   d.get("last_seen"), d.get("error"), bool(d.get("lost")), bool(d.get("paused_by_supervisor")),
                   int(d.get("log_bytes", 0)), d.get("log_sha256"), int(d.get("earlier_dimples", 0)))


@dataclass
class JobState:
    plan: str
    plan_id: str
    on_fault: str
    robots: dict[int, RobotView]
    phase: str = "starting"
    started_at: str | None = None
    ended_at: str | None = None
    pauses: list = field(default_factory=list)   # {"at", "reason", "resumed_at"}
    faults: list = field(default_factory=list)   # {"at", "robot", "what", "faults"}
    message: str | None = None
    segments: list = field(default_factory=list)  # {"plan", "plan_id", "parent_plan_id", "logs", "robots", "started_at"}

    def segment(self) -> dict:
        """The plan being run now (the job's own plan until a re-plan)."""
        if not self.segments:
            self.segments.append({"plan": self.plan, "plan_id": self.plan_id, "parent_plan_id": None,
                                  "logs": "logs", "robots": sorted(self.robots), "started_at": self.started_at})
        return self.segments[-1]

    def to_json(self) -> dict:
        return {"format": STATE_FORMAT, "format_version": FORMAT_VERSION, "plan": self.plan, "plan_id": self.plan_id,
                "on_fault": self.on_fault, "phase": self.phase, "started_at": self.started_at,
                "ended_at": self.ended_at, "updated_at": utc_now(), "message": self.message,
                "pauses": self.pauses, "faults": self.faults, "segments": self.segments,
                "robots": [self.robots[k].to_json() for k in sorted(self.robots)]}

    @classmethod
    def from_json(cls, d: dict) -> "JobState":
        robots = {int(r["robot"]): RobotView.from_json(r) for r in d["robots"]}
        return cls(d["plan"], d["plan_id"], d["on_fault"], robots, d["phase"], d.get("started_at"),
                   d.get("ended_at"), list(d.get("pauses", [])), list(d.get("faults", [])), d.get("message"),
                   list(d.get("segments", [])))


class RunFolder:
    """state.json (atomic), events.jsonl (append-only), logs/."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.logs = self.path / "logs"

    @property
    def state_path(self) -> Path:
        return self.path / "state.json"

    def create(self) -> None:
        self.path.mkdir(exist_ok=True)
        self.logs.mkdir(exist_ok=True)

    def read_state(self) -> JobState:
        try:
            return JobState.from_json(json.loads(self.state_path.read_text()))
        except FileNotFoundError:
            raise InputError(f"{self.state_path}: no run to resume (start one without --resume)") from None
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{self.state_path}: not a run state file: {exc}") from None

    def write_state(self, state: JobState) -> None:
        atomic_write_bytes(self.state_path, (json.dumps(state.to_json(), indent=2) + "\n").encode())

    def event(self, kind: str, **fields) -> None:
        line = json.dumps({"at": utc_now(), "event": kind, **fields}) + "\n"
        with open(self.path / "events.jsonl", "a") as handle:
            handle.write(line)
            handle.flush()
            os.fsync(handle.fileno())

    def events(self) -> list[dict]:
        path = self.path / "events.jsonl"
        if not path.exists():
            return []
        return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


# ------------------------------------------------------------------ one heartbeat of one robot

@dataclass(frozen=True)
class Beat:
    robot_id: int
    ok: bool
    state: str = "unknown"
    faults: int = 0
    dimples: int = 0
    plan_ms: int = 0
    log: bytes = b""
    error: str | None = None
    hello: object = None


class RobotLink:
    """A kept-open client to one robot and the bytes of its log fetched so far."""

    def __init__(self, robot_id: int, address: str, options: fleet.ClientOptions):
        self.robot_id = robot_id
        self.client: RobotClient = options.client(address)
        self.log = bytearray()

    def close(self) -> None:
        self.client.close()

    def beat(self) -> Beat:
        try:
            hello = self.client.expect_robot(self.robot_id)
            self._fetch()
        except (LinkError, TransportError, OSError) as exc:
            self.client.close()
            return Beat(self.robot_id, False, error=str(exc))
        dimples, plan_ms = _progress(bytes(self.log))
        return Beat(self.robot_id, True, hello.state_name, hello.faults, dimples, plan_ms, bytes(self.log), None, hello)

    def _fetch(self) -> None:
        """The log's new bytes (LOG_REQ from what is held); a log that shrank is a new run: all again."""
        try:
            self.log = bytearray(self.client.fetch_log(start=bytes(self.log)))
        except LinkError as exc:
            if "shrank" not in str(exc):
                raise
            self.log = bytearray(self.client.fetch_log())

    def command(self, name: str) -> None:
        getattr(self.client, name)()


def _progress(data: bytes) -> tuple[int, int]:
    """(dimples placed, last plan clock ms) from a robot's log bytes (0, 0 while it has none)."""
    if len(data) < fwlog.LOG_HEADER_SIZE:
        return 0, 0
    try:
        log = fwlog.decode_log(data)
    except fwlog.LogFormatError:
        return 0, 0
    last = 0
    for entries in (log.poses, log.dimples, log.events):
        if entries and entries[-1][-1] is not None:
            last = max(last, int(entries[-1][-1]))
    return len(log.dimples), last


# ------------------------------------------------------------------ the supervisor

Display = Callable[[JobState], None]


class Supervisor:
    """Watch a started (or resumed) job until it ends or a fault stops it."""

    def __init__(self, folder: RunFolder, state: JobState, options: fleet.ClientOptions, heartbeat_s: float,
                 lost_after_s: float, display: Display = lambda s: None, fault_grace_s: float = 3.0):
        self.folder = folder
        self.state = state
        self.options = options
        self.heartbeat_s = heartbeat_s
        self.lost_after_s = lost_after_s
        self.fault_grace_s = fault_grace_s
        self.fault_since: dict[int, float] = {}
        self.reported: set[int] = set()  # robots whose current fault was acted on
        self.display = display
        self.log_dir = folder.path / state.segment()["logs"]
        self.log_dir.mkdir(exist_ok=True)
        watched = {rid: v for rid, v in state.robots.items() if not v.lost}
        self.links = {rid: RobotLink(rid, v.address, options) for rid, v in watched.items()}
        self.seen = {rid: time.monotonic() for rid in watched}
        self.pool = ThreadPoolExecutor(max_workers=max(1, len(self.links)), thread_name_prefix="robot")

    def close(self) -> None:
        self.pool.shutdown(wait=True)
        for link in self.links.values():
            link.close()

    def _parallel(self, work: Callable[[RobotLink], object], ids=None) -> dict[int, object]:
        ids = list(self.links) if ids is None else list(ids)
        futures = {rid: self.pool.submit(work, self.links[rid]) for rid in ids}
        out = {}
        for rid, future in futures.items():
            try:
                out[rid] = future.result()
            except Exception as exc:  # one robot's failure is recorded, never raised across the fleet
                out[rid] = exc
        return out

    def beat(self) -> list[tuple[int, str]]:
        """One heartbeat: every watched robot's state and progress; returns the new faults (robot, what)."""
        now = time.monotonic()
        faults = []
        for rid, beat in self._parallel(lambda link: link.beat()).items():
            view = self.state.robots[rid]
            if isinstance(beat, Exception) or not beat.ok:
                view.error = str(beat) if isinstance(beat, Exception) else beat.error
                if now - self.seen[rid] > self.lost_after_s and view.state not in ENDED and view.state != "lost":
                    self.folder.event("lost", robot=rid, error=view.error)
                    view.state = "lost"
                    faults.append((rid, f"not answering for {self.lost_after_s:g} s: {view.error}"))
                continue
            self.seen[rid] = now
            old = view.state
            view.state, view.faults, view.dimples, view.plan_ms = beat.state, beat.faults, beat.dimples, beat.plan_ms
            view.error = None
            view.last_seen = utc_now()
            view.firmware = beat.hello.to_json()["firmware"]
            view.config_hash = f"{beat.hello.config_hash:08x}"
            view.log_bytes = len(beat.log)
            view.log_sha256 = hashlib.sha256(beat.log).hexdigest() if beat.log else None
            if beat.log:
                atomic_write_bytes(self.log_dir / fleet.LOG_NAME.format(id=rid), beat.log)
            if old != view.state:
                self.folder.event("state", robot=rid, state=view.state, was=old, dimples=view.dimples,
                                  plan_ms=view.plan_ms, faults=view.faults)
            if view.state != "fault":
                self.fault_since.pop(rid, None)
                self.reported.discard(rid)
                continue
            since = self.fault_since.setdefault(rid, now)
            if rid not in self.reported and (view.faults & LATCHED or now - since > self.fault_grace_s):
                self.reported.add(rid)
                faults.append((rid, f"faulted ({fwfaults.describe(view.faults)}, fault bits 0x{view.faults:04x})"))
        return faults

    def watched(self) -> list[RobotView]:
        return [v for rid, v in self.state.robots.items() if rid in self.links and not v.lost]

    def finished(self) -> bool:
        return all(v.state in ENDED for v in self.watched())

    def pause_all(self, reason: str) -> None:
        ids = [v.robot_id for v in self.watched() if v.state in ("running", "waiting", "fault", "paused")]
        results = self._parallel(lambda link: link.command("pause"), ids)
        for rid, result in results.items():
            view = self.state.robots[rid]
            if isinstance(result, Exception):
                view.error = f"pause failed: {result}"
            else:
                view.paused_by_supervisor = True
                view.state = "paused"
        self.state.phase = "paused"
        self.state.pauses.append({"at": utc_now(), "reason": reason, "robots": sorted(ids), "resumed_at": None})
        self.folder.event("paused", reason=reason, robots=sorted(ids))

    def abort_all(self, reason: str) -> None:
        ids = [v.robot_id for v in self.watched() if v.state not in ENDED and v.state != "lost"]
        results = self._parallel(lambda link: link.command("abort"), ids)
        for rid, result in results.items():
            if not isinstance(result, Exception):
                self.state.robots[rid].state = "aborted"
        self.state.phase = "aborted"
        self.folder.event("aborted", reason=reason, robots=sorted(ids))

    def resume_paused(self) -> list[int]:
        """RESUME the robots the supervisor paused that still report paused."""
        ids = [v.robot_id for v in self.watched() if v.state == "paused"]
        results = self._parallel(lambda link: link.command("resume"), ids)
        resumed = []
        for rid, result in results.items():
            view = self.state.robots[rid]
            if isinstance(result, Exception):
                view.error = f"resume failed: {result}"
            else:
                view.paused_by_supervisor = False
                view.state = "running"
                resumed.append(rid)
        for pause in self.state.pauses:
            if pause.get("resumed_at") is None:
                pause["resumed_at"] = utc_now()
        self.folder.event("resumed", robots=resumed)
        return resumed

    def watch(self, deadline_s: float | None = None) -> str:
        """Heartbeats until the job ends ("done"), a fault stops it ("paused" / "aborted"), or deadline_s."""
        t_end = None if deadline_s is None else time.monotonic() + deadline_s
        self.state.phase = "running"
        while True:
            t0 = time.monotonic()
            faults = self.beat()
            for rid, what in faults:
                entry = {"at": utc_now(), "robot": rid, "what": what, "faults": self.state.robots[rid].faults}
                self.state.faults.append(entry)
                self.folder.event("fault", robot=rid, what=what)
            if faults:
                reason = "; ".join(f"robot {rid} {what}" for rid, what in faults)
                if self.state.on_fault in ("pause", "replan"):
                    self.pause_all(reason)
                else:
                    self.abort_all(reason)
                self.state.message = reason
                self._save()
                return self.state.phase
            if self.finished():
                self.state.phase = "done" if any(v.state == "done" for v in self.watched()) or not self.watched() \
                    else "aborted"
                self._save()
                return self.state.phase
            self._save()
            if t_end is not None and time.monotonic() > t_end:
                raise RobotError(f"the job did not end within {deadline_s:g} s (still running: "
                                 f"`ergoplan run --resume` watches it again)")
            time.sleep(max(0.0, self.heartbeat_s - (time.monotonic() - t0)))

    def _save(self) -> None:
        self.folder.write_state(self.state)
        self.display(self.state)
