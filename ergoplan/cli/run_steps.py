"""The steps of `ergoplan run` (ergoplan/cli/run.py declares the command): check the robots, start them at
one instant, watch them to the end (pausing, aborting or re-planning on a fault), and write the run record.

Imported when a run starts, so `ergoplan --help` loads neither the link code nor the plan reader.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from rich.live import Live
from rich.table import Table

from ergofw import protocol as P

from ..errors import ErgoplanError, InputError, RobotError
from ..link import fleet
from ..link import supervisor as sv
from ..plan import load_plan
from . import common
from . import options as opt
from .common import atomic_write_bytes, print_json, show_progress
from .upload import fleet_for_plan

def _table(state: sv.JobState) -> Table:
    table = Table(title=f"run {state.plan} ({state.plan_id}): {state.phase}", title_justify="left")
    for column, justify in (("robot", "right"), ("state", "left"), ("dimples", "right"), ("plan time s", "right"),
                            ("faults", "right"), ("error", "left")):
        table.add_column(column, justify=justify, overflow="fold")
    for rid in sorted(state.robots):
        v = state.robots[rid]
        table.add_row(str(rid), ("left out" if v.lost else v.state), f"{v.dimples} / {v.planned_dimples}",
                      f"{v.plan_ms / 1000:.1f} / {v.plan_end_ms / 1000:.1f}",
                      f"0x{v.faults:04x}" if v.faults else "-", v.error or "")
    return table


def _check_firmware(results: list[fleet.RobotResult]) -> list[fleet.RobotResult]:
    """A robot whose firmware's major.minor is not this ergoplan's is not ready."""
    want = ".".join(map(str, P.FIRMWARE_VERSION[:2]))
    out = []
    for r in results:
        got = r.detail.get("firmware")
        if r.ok and got and ".".join(got.split(".")[:2]) != want:
            r = fleet.RobotResult(r.robot_id, r.address, "not ready", r.plan_id, 0, r.seconds,
                                  f"firmware {got}, this ergoplan needs {want}.x: update it", r.detail)
        out.append(r)
    return out


def _new_folder(plan: Path) -> sv.RunFolder:
    path = sv.run_folder(plan)
    folder = sv.RunFolder(path)
    if folder.state_path.exists():
        try:
            phase = json.loads(folder.state_path.read_text()).get("phase")
        except (OSError, ValueError, AttributeError):
            phase = None
        if phase not in sv.ENDED:
            raise InputError(f"{path}: a run of this plan is {phase or 'in an unknown state'}: "
                             "`ergoplan run PLAN --resume` picks it up (or remove the folder)")
        n = 1
        while path.with_name(f"{path.name}.{n}").exists():
            n += 1
        path.rename(path.with_name(f"{path.name}.{n}"))  # the ended run is kept beside
    folder.create()
    return folder


def fresh(plan: Path, link: opt.Link, options, on_fault, delay, max_fix_age, quiet,
          min_battery_mv: int = fleet.MIN_BATTERY_MV) -> tuple[sv.RunFolder, sv.JobState]:
    """A new run: every robot checked ready (firmware, model, fix, battery: else none is started), then all
    started at one instant."""
    addresses, plan_id, files = fleet_for_plan(plan, link, quiet)
    entries = {int(e["id"]): e for e in load_plan(plan).manifest["robots"]}
    folder_path = sv.run_folder(plan)
    if folder_path.exists() and not folder_path.is_dir():
        raise InputError(f"{folder_path}: exists and is not a folder")
    checked = _check_firmware(fleet.status_fleet(addresses, options, files, max_fix_age, min_battery_mv))
    failed = [r for r in checked if not r.ok]
    if failed:
        raise RobotError(f"{len(failed)} of {len(checked)} robots not ready: nothing uploaded or started",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in failed])
    folder = _new_folder(plan)
    robots = {rid: sv.RobotView(rid, addresses[rid], int(entries[rid]["dimples"]), int(entries[rid]["duration_ms"]))
              for rid in addresses}
    for r in checked:
        robots[r.robot_id].firmware = r.detail.get("firmware")
        robots[r.robot_id].config_hash = r.detail.get("config_hash")
    state = sv.JobState(str(plan), plan_id, on_fault, robots)
    folder.write_state(state)
    folder.event("checked", plan=str(plan), plan_id=plan_id, robots=sorted(addresses))
    started = fleet.start_fleet(addresses, plan_id, files, options, delay, max_fix_age_ms=max_fix_age,
                                min_battery_mv=min_battery_mv)
    bad = [r for r in started if not r.ok]
    if bad:
        if any(r.action == "started" for r in started):
            fleet.command_fleet({r.robot_id: r.address for r in started if r.action == "started"}, options, "abort")
        state.phase = "aborted"
        state.ended_at = sv.utc_now()
        state.message = "not started: " + "; ".join(f"robot {r.robot_id}: {r.error}" for r in bad)
        folder.write_state(state)
        folder.event("not-started", robots=[r.robot_id for r in bad])
        raise RobotError(f"{len(bad)} of {len(started)} robots not ready: none started",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in bad])
    state.started_at = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(time.time() + delay))
    state.segment()["started_at"] = state.started_at
    state.phase = "running"
    for r in started:
        robots[r.robot_id].state = "waiting"
    folder.write_state(state)
    folder.event("started", start_at=state.started_at, uploaded=[r.robot_id for r in started if r.detail.get("uploaded")])
    return folder, state


def resumed(plan: Path, on_fault: str | None) -> tuple[sv.RunFolder, sv.JobState]:
    """The run in PLAN.run/ as its state.json left it."""
    folder = sv.RunFolder(sv.run_folder(plan))
    state = folder.read_state()
    plan_id = load_plan(plan).plan_id
    if state.plan_id != plan_id:
        raise InputError(f"{folder.state_path}: the run is of plan {state.plan_id}, {plan} is {plan_id}")
    if on_fault is not None:
        state.on_fault = on_fault
    folder.event("supervisor-resumed", phase=state.phase)
    return folder, state


def _as_built(plan: Path, logs: Path) -> dict:
    """The as-built figures of verify's reader and checks, by name (or the error that stopped them)."""
    from ..verify import run_checks

    try:
        report = run_checks(plan, as_built=logs)
    except ErgoplanError as exc:
        return {"error": str(exc)}
    return {c.name: {"figure": c.figure, "passed": c.passed, "unit": c.unit}
            for c in report.checks if c.name.startswith("as-built.")}


def _standing_before(state: sv.JobState, earlier_logs: list[dict]) -> list:
    """The last logged pose (in the latest earlier segment that logged it) of every robot left out before
    the current segment, by robot id: the current segment's logs hold those left out now."""
    current = set(state.segment()["robots"])
    poses = {}
    for logs in reversed(earlier_logs):
        for rid, log in logs.items():
            if rid not in current and rid not in poses and len(log.poses):
                poses[rid] = log.poses[-1, 1:4]
    return [poses[rid] for rid in sorted(poses)]


def _replan(folder: sv.RunFolder, state: sv.JobState, options, delay: float, max_fix_age: int,
            min_battery_mv: int = fleet.MIN_BATTERY_MV) -> None:
    """--on-fault replan, after the supervisor paused the fleet: leave out the robots that faulted or were
    lost (the paused ones and those done already carry on), plan the rest of the current segment from the
    others' logs (every earlier segment's dimples as history too, every robot left out standing where its
    log ends), abort their paused runs, and start the continuation on them: a new segment."""
    import numpy as np

    from ..replan import write_continuation
    from ..verify.asbuilt import read_logs

    seg = state.segment()
    faulted = {f["robot"] for f in state.faults}
    for v in state.robots.values():
        if (v.robot_id in faulted or v.state not in ("paused", "done")) and not v.lost:
            v.lost = True
            folder.event("left-out", robot=v.robot_id, state=v.state, error=v.error)
    kept = sorted(v.robot_id for v in state.robots.values() if not v.lost)
    if not kept:
        raise RobotError("no robot left to re-plan the job for")
    earlier_logs = [read_logs(folder.path / s["logs"]) for s in state.segments[:-1]]
    earlier = [log.dimples[:, 1:3] for logs in earlier_logs for log in logs.values()]
    n = len(state.segments)
    new_plan = folder.path / f"continuation-{n}.plan"
    # the robots left out stand where their last fetched log ends: the ergodic planner keeps the others
    # clear of them (and of each other); those left out under an earlier segment stand where that ended
    method = "ergodic"
    manifest = write_continuation(Path(seg["plan"]), folder.path / seg["logs"], new_plan, kept, overwrite=True,
                                  earlier_xy=np.concatenate(earlier) if earlier else None, method=method,
                                  standing_poses=_standing_before(state, earlier_logs))
    folder.event("replanned", plan=str(new_plan), plan_id=manifest["plan_id"], method=method,
                 parent_plan_id=manifest["parent_plan_id"], robots=kept,
                 planned_dimples=sum(int(r["dimples"]) for r in manifest["robots"]))
    addresses = {rid: state.robots[rid].address for rid in kept}
    aborted = fleet.command_fleet(addresses, options, "abort")
    bad = [r for r in aborted if not r.ok]
    if bad:
        raise RobotError("re-planned, but the paused runs did not abort",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in bad])
    plan_id, files = fleet.plan_files(new_plan)
    entries = {int(e["id"]): e for e in manifest["robots"]}
    for v in state.robots.values():
        v.earlier_dimples += v.dimples
        v.dimples, v.plan_ms, v.log_bytes, v.log_sha256 = 0, 0, 0, None
        entry = entries.get(v.robot_id)
        v.planned_dimples = int(entry["dimples"]) if entry else 0
        v.plan_end_ms = int(entry["duration_ms"]) if entry else 0
    started = fleet.start_fleet(addresses, plan_id, files, options, delay, max_fix_age_ms=max_fix_age,
                                min_battery_mv=min_battery_mv)
    bad = [r for r in started if not r.ok]
    if bad:
        raise RobotError("the continuation plan did not start",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in bad])
    now = sv.utc_now()
    for pause in state.pauses:
        if pause.get("resumed_at") is None:
            pause["resumed_at"] = now
    for rid in kept:
        state.robots[rid].state = "waiting"
    state.segments.append({"plan": str(new_plan), "plan_id": plan_id, "parent_plan_id": manifest["parent_plan_id"],
                           "continues_logs": manifest["continues_logs"], "logs": f"logs-{n}", "robots": kept,
                           "started_at": now})
    state.phase = "running"
    state.message = None
    folder.write_state(state)
    folder.event("started", plan_id=plan_id, start_at=now, robots=kept)


def record(plan: Path, folder: sv.RunFolder, state: sv.JobState) -> dict:
    """run.json, and logs.json beside the current segment's fetched logs."""
    robots = [v for v in state.robots.values() if v.log_sha256]

    index = {"format": "ergoplan-as-built", "plan_id": state.plan_id, "fetched_at": sv.utc_now(),
             "robots": [{"robot": v.robot_id, "file": fleet.LOG_NAME.format(id=v.robot_id), "bytes": v.log_bytes,
                         "sha256": v.log_sha256, "partial": v.state not in sv.ENDED} for v in sorted(robots, key=lambda v: v.robot_id)]}
    seg = state.segment()
    index["plan_id"] = seg["plan_id"]
    atomic_write_bytes(folder.path / seg["logs"] / fleet.LOG_INDEX, (json.dumps(index, indent=2) + "\n").encode())
    manifest = load_plan(plan).manifest
    chain = [{"plan_id": state.plan_id, "parent_plan_id": manifest.get("parent_plan_id"),
              "continues_logs": manifest.get("continues_logs", []), "plan": str(plan), "logs": "logs"}]
    chain += [{"plan_id": s["plan_id"], "parent_plan_id": s["parent_plan_id"],
               "continues_logs": s.get("continues_logs", []), "plan": s["plan"], "logs": s["logs"]}
              for s in state.segments[1:]]
    record = {"format": sv.RECORD_FORMAT, "format_version": sv.FORMAT_VERSION, "plan": str(plan),
              "plan_id": state.plan_id,
              "plan_chain": chain,
              "job": manifest.get("job", {}).get("name"), "outcome": state.phase, "on_fault": state.on_fault,
              "started_at": state.started_at, "ended_at": state.ended_at, "pauses": state.pauses,
              "faults": state.faults, "message": state.message,
              "dimples": sum(v.dimples + v.earlier_dimples for v in state.robots.values()),
              "planned_dimples": sum(v.planned_dimples for v in state.robots.values()),
              "robots": [{"robot": v.robot_id, "address": v.address, "firmware": v.firmware,
                          "config_hash": v.config_hash, "state": v.state, "left_out": v.lost,
                          "dimples": v.dimples + v.earlier_dimples,
                          "planned_dimples": v.planned_dimples, "plan_ms": v.plan_ms, "log_sha256": v.log_sha256}
                         for v in sorted(state.robots.values(), key=lambda v: v.robot_id)],
              "as_built": _as_built(Path(seg["plan"]), folder.path / seg["logs"]) if robots else {},
              "as_built_segments": [_as_built(Path(link["plan"]), folder.path / link["logs"]) for link in chain[:-1]]}
    atomic_write_bytes(folder.path / "run.json", (json.dumps(record, indent=2) + "\n").encode())
    folder.event("recorded", outcome=state.phase, dimples=record["dimples"])
    return record




def supervise(plan, folder, state, options, heartbeat, lost_after, fault_grace, max_wait, resume, quiet,
               json_output, delay=3.0, max_fix_age=fleet.MAX_FIX_AGE_MS,
               min_battery_mv=fleet.MIN_BATTERY_MV) -> None:
    live = None
    if show_progress(quiet) and not json_output:
        live = Live(_table(state), console=common.err_console, refresh_per_second=4, transient=False)
        live.start()
    display = (lambda s: live.update(_table(s))) if live else (lambda s: None)
    sup = sv.Supervisor(folder, state, options, heartbeat, lost_after, display, fault_grace)
    try:
        if resume:
            sup.beat()
            for v in sup.watched():
                if v.state in ("lost", "unknown", "idle", "armed"):
                    v.lost = True  # gone, or restarted without its run: left out of the job
                    folder.event("left-out", robot=v.robot_id, state=v.state, error=v.error)
            if state.phase == "paused":
                sup.resume_paused()
        phase = sup.watch(max_wait)
        while phase == "paused" and state.on_fault == "replan":
            sup.beat()  # the paused robots' logs as they stand: every dimple placed before the pause
            sup.close()
            _replan(folder, state, options, delay, max_fix_age, min_battery_mv)
            sup = sv.Supervisor(folder, state, options, heartbeat, lost_after, display, fault_grace)
            phase = sup.watch(max_wait)
        if phase in sv.ENDED:
            state.ended_at = sv.utc_now()
            folder.write_state(state)
    finally:
        sup.close()
        if live:
            live.stop()


def report(plan, folder, state, record, json_output, quiet) -> None:
    if json_output:
        print_json({"command": "run", "plan": str(plan), "plan_id": state.plan_id, "run_folder": str(folder.path),
                    "phase": state.phase, "ok": state.phase == "done" and not state.faults, "message": state.message,
                    "robots": [state.robots[k].to_json() for k in sorted(state.robots)], "record": record})
    elif not quiet:
        common.out_console.print(_table(state))
    if state.phase == "paused":
        raise RobotError(f"{state.message}: the other robots are paused; when ready, "
                         f"`ergoplan run {plan} --resume` goes on")
    if state.phase == "aborted":
        raise RobotError(f"the job was aborted: {state.message or 'by a robot'}")
    if state.faults and state.on_fault == "replan":
        common.warn(f"{len(state.faults)} fault(s): the job was re-planned without "
                    + ", ".join(f"robot {f['robot']}" for f in state.faults), quiet)
    elif state.faults:
        raise RobotError(f"the job finished with {len(state.faults)} fault(s)",
                         [f"robot {f['robot']}: {f['what']}" for f in state.faults])
