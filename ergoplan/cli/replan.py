"""`ergoplan replan PLAN --as-built LOGDIR [--robots IDS] -o NEW`: the rest of a job (ergoplan.replan)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from . import common
from . import options as opt
from .common import print_json
from .main import app


def _ids(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        ids = sorted({int(part) for part in text.split(",") if part.strip()})
    except ValueError:
        raise InputError(f"--robots {text!r}: expected robot ids separated by commas, e.g. 1,3") from None
    if not ids:
        raise InputError(f"--robots {text!r}: no robot ids")
    return ids


@app.command()
def replan(plan: Annotated[Path, opt.plan_folder("The plan folder the robots ran (the parent).")],
           as_built: Annotated[Path, opt.as_built("Their as-built logs.")],
           output: Annotated[Path, opt.output("The continuation plan folder.")],
           robots: Annotated[str, typer.Option("--robots", help="Robot ids that carry on (default: every robot "
                                                                "with a log); the others' share is re-planned.")]
           = None,
           method: Annotated[str, typer.Option("--method", help="Continuation planner: ergodic (default) or smc "
                                                                "(seconds, but no separation between robots).")]
           = "ergodic",
           lifted: Annotated[bool, typer.Option("--lifted", help="The robots left out were taken off the workpiece: "
                                                                "the others may plan where they stood.")] = False,
           link: Annotated[list[Path], typer.Option("--link", help="A plan or log folder of the chain PLAN "
                                                                 "continues (when not beside it); repeatable.")]
           = None,
           dimple_gate: Annotated[bool, typer.Option("--dimple-gate/--no-dimple-gate",
                                                     help="Lift the tool where that brings the dimples, placed "
                                                          "ones included, nearer the target (default: as the "
                                                          "parent's job says).")] = None,
           overwrite: opt.Overwrite = False, json_output: opt.Json = False,
           quiet: Annotated[bool, opt.quiet("No table.")] = False) -> None:
    """Plan the remaining dimple budget from the robots' current poses, with the placed dimples as history.
    When PLAN is itself a continuation, the dimples placed under every plan before it are history too and
    the robots left out before it stand where their logs end (unless --lifted)."""
    from ..replan import ancestry, write_continuation

    earlier_xy, standing = ancestry(plan, link or ())
    manifest = write_continuation(plan, as_built, output, _ids(robots), overwrite, earlier_xy=earlier_xy,
                                  method=method, lifted=lifted, standing_poses=standing,
                                  dimple_gate=dimple_gate)
    doc = {"command": "replan", "plan": str(output), "plan_id": manifest["plan_id"],
           "parent_plan_id": manifest["parent_plan_id"], "continues_logs": manifest["continues_logs"],
           **manifest["continuation"], "planned_dimples": sum(int(r["dimples"]) for r in manifest["robots"])}
    if json_output:
        print_json(doc)
    elif not quiet:
        common.out_console.print(f"{output}: plan {doc['plan_id']} continues {doc['parent_plan_id']}: "
                                 f"{doc['placed_dimples']} placed, {doc['planned_dimples']} planned of "
                                 f"{doc['remaining_dimples']} remaining, robots {doc['robots']}", markup=False)
