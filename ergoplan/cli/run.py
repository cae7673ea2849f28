"""`ergoplan run PLAN --robots FLEET`: check, upload, start at one instant, watch, record (ergoplan.link.supervisor).

Exit 0 when every robot finished its plan; 4 when a robot failed the checks, faulted or was lost (with
--on-fault pause the others are paused: `ergoplan run PLAN --resume` goes on), or the job was aborted;
2 for bad input (a run in progress without --resume, no run to resume).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from . import options as opt
from .main import app
from .upload import battery_mv, client_options


@app.command("run")
@opt.link_options
def run_job(plan: opt.PlanFolder,
            link: opt.Link,
            on_fault: Annotated[str, typer.Option("--on-fault",
                                                  help="When a robot faults or stops answering: pause (the others; "
                                                       "default), abort (all), or replan (the rest without it).")]
            = None,
            resume: Annotated[bool, typer.Option("--resume", help="Pick up the job in PLAN.run/ where it is.")] = False,
            delay: Annotated[float, opt.delay("Seconds from the start command until all begin.")] = 3.0,
            max_fix_age: opt.MaxFixAge = opt.MAX_FIX_AGE_MS,
            min_battery_v: opt.MinBattery = opt.MIN_BATTERY_V,
            heartbeat: Annotated[float, typer.Option("--heartbeat", help="Seconds between heartbeats.")] = 1.0,
            lost_after: Annotated[float, typer.Option("--lost-after", help="A robot that has not answered for this "
                                                                           "many s is lost.")] = 5.0,
            fault_grace: Annotated[float, typer.Option("--fault-grace",
                                                       help="A stopping fault the robot has not cleared itself after "
                                                            "this many s (a latched one at once) is a fault of the "
                                                            "job.")] = 3.0,
            max_wait: Annotated[float, typer.Option("--max-wait", help="Give up watching after this many s (the "
                                                                       "robots run on).")] = None,
            json_output: Annotated[bool, opt.json_output("Print one JSON document at the end.")] = False,
            quiet: Annotated[bool, opt.quiet("No live display.")] = False) -> None:
    """Run a job: check every robot, upload where needed, start all at one instant, watch to the end,
    and write the run record PLAN.run/run.json."""
    from ..link.supervisor import ENDED, ON_FAULT
    from . import run_steps as steps

    if on_fault is not None and on_fault not in ON_FAULT:
        raise InputError(f"--on-fault: expected one of {', '.join(ON_FAULT)}, found {on_fault!r}")
    for name, value, low, high in (("--delay", delay, 0.1, 3600), ("--heartbeat", heartbeat, 0.05, 60),
                                   ("--lost-after", lost_after, 0.1, 3600), ("--fault-grace", fault_grace, 0, 3600)):
        if not low <= value <= high:
            raise InputError(f"{name} must be between {low:g} and {high:g}, got {value:g}")
    if max_wait is not None and not max_wait > 0:
        raise InputError(f"--max-wait must be positive, got {max_wait:g}")
    min_battery_mv = battery_mv(min_battery_v)
    options = client_options(link)
    if resume:
        if link.robot or link.robots_file:
            raise InputError("--resume takes the robots from the run's state.json: no --robot/--robots")
        folder, state = steps.resumed(plan, on_fault)
    else:
        folder, state = steps.fresh(plan, link, options, on_fault or "pause", delay, max_fix_age, quiet,
                                    min_battery_mv)
    if state.phase not in ENDED:
        steps.supervise(plan, folder, state, options, heartbeat, lost_after, fault_grace, max_wait, resume, quiet,
                       json_output, delay, max_fix_age, min_battery_mv)
    record = json.loads((folder.path / "run.json").read_text()) if (folder.path / "run.json").exists() else None
    if record is None and state.phase in ENDED:
        record = steps.record(plan, folder, state)
    steps.report(plan, folder, state, record, json_output, quiet)
