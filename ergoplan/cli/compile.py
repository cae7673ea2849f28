"""`ergoplan compile JOB`: plan a job and write its plan folder."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError, SolverError
from . import common
from . import options as opt
from .common import print_json, progress_bar, warn
from .main import app


@app.command("compile")
def compile_command(
        job_file: opt.JobFile,
        output: Annotated[Path, opt.output("Plan folder (default: <job name>.plan).")] = None,
        comm: str = typer.Option(None, "--comm", help="Communication: full or none (overrides the job)."),
        seed: Annotated[int, opt.seed("Random seed (overrides the job).")] = None,
        robots: int = typer.Option(None, "--robots", help="Number of robots (overrides the job; default starts)."),
        duration: float = typer.Option(None, "--duration", help="Robot time in s (overrides the job)."),
        method: str = typer.Option(None, "--method", help="Planner: ergodic, smc, raster or stipple (overrides the job)."),
        fourier_terms: int = typer.Option(None, "--fourier-terms", "-K", help="K per axis (overrides the job)."),
        dimple_gate: bool = typer.Option(None, "--dimple-gate/--no-dimple-gate",
                                         help="Lift the tool where that brings the dimples nearer the target "
                                              "(ergodic, smc, raster; overrides the job's plan.dimple_gate)."),
        refine: int = typer.Option(None, "--refine", min=0, max=10,
                                   help="Ergodic, runs over 100 s: re-plan the whole run on the final metric this "
                                        "many times over (0: off; overrides the job's plan.refine_sweeps)."),
        cluster: Annotated[str, opt.cluster("Dask scheduler address (tcp://HOST:8786) to solve on.")] = None,
        overwrite: opt.Overwrite = False,
        resume: bool = typer.Option(False, "--resume", help="Continue an interrupted compile from its checkpoint "
                                    "(in <plan folder>.partial): the same files as a whole run."),
        checkpoint_every: float = typer.Option(60.0, "--checkpoint-every", min=0.0,
                                               help="Seconds of wall time between checkpoints."),
        no_verify: bool = typer.Option(False, "--no-verify", help="Skip the verification checks at the end."),
        quiet: Annotated[bool, opt.quiet("No progress bar or messages on stderr.")] = False,
        json_output: opt.Json = False,
) -> None:
    """Plan decentralized ergodic trajectories and write one timed waypoint file per robot plus a manifest."""
    from ..job import load_job
    from ..pipeline import checkpoint_path, compile_job
    from ..plan_writer import check_plan_destination
    from ..planners.base import PlanningError
    from ..planners.pool import ClusterError
    from ..verify import verify_compiled, write_report

    overrides = {"plan.communication": comm, "plan.seed": seed, "plan.method": method,
                 "plan.fourier_terms": fourier_terms, "plan.dimple_gate": dimple_gate, "plan.refine_sweeps": refine, "dimpling.duration_s": duration}
    if robots is not None:
        overrides["robots.count"] = robots
    job = load_job(job_file, overrides=overrides, drop_start=robots is not None)
    folder = Path(output) if output else Path(f"{job.name}.plan")
    check_plan_destination(folder, overwrite)
    for message in job.warnings:
        warn(message, quiet)
    checkpoint = checkpoint_path(folder)
    if not resume and checkpoint.is_file():
        warn(f"{checkpoint.parent}: an interrupted compile's partial plan is replaced (--resume continues it)", quiet)
    total = job.dimpling.duration_s
    with progress_bar(f"compile {job.name}", total, quiet) as update:
        def progress(done_s, total_s, metric):
            update(done_s, f"E = {metric:.4g}" if metric == metric else "")
        try:
            compiled = compile_job(job, folder, method=method, progress=progress, cluster=cluster, resume=resume,
                                   checkpoint_every_s=checkpoint_every, overwrite=overwrite)
        except PlanningError as error:
            raise InputError(f"{job.source.name}: {error}") from error
        except ClusterError as error:
            raise InputError(f"--cluster: {error}") from error
        except RuntimeError as error:
            raise SolverError(f"the planner failed: {error}") from error
        except KeyboardInterrupt:
            if checkpoint.is_file() and not quiet:
                common.err_console.print(f"ergoplan: {checkpoint.parent} kept: `ergoplan compile {job_file} -o {folder} "
                                  "--resume` continues it", markup=False, soft_wrap=True)
            raise
    for note in compiled.result.stats.notes:
        warn(note, quiet)
    summary = _summary(compiled, folder)
    verdict = None
    if not no_verify:
        verdict = verify_compiled(folder, job)
        write_report(verdict, folder / "report")
        summary["verify"] = verdict.to_json()
    if json_output:
        print_json(summary)
    elif not quiet:
        _print_table(summary)
        if verdict is not None:
            status = "[green]all checks pass[/]" if verdict.passed else "[red]some checks fail[/]"
            common.err_console.print(f"verify: {status} (ergoplan verify {folder} for the table; report in "
                              f"{folder / 'report'})")
    if verdict is not None and not verdict.passed:
        raise typer.Exit(1)


def _summary(compiled, folder: Path) -> dict:
    m = compiled.manifest
    metrics = m.metrics
    result = compiled.result            # what the planner could not reach or place, whichever planner
    return {"plan": str(folder), "plan_id": m.plan_id, "job": m.job.name, "method": m.method,
            "communication": m.communication,
            "robots": [{"id": r.id, "records": r.records, "dimples": r.dimples, "duration_ms": r.duration_ms}
                       for r in m.robots],
            "dimples": metrics["dimples"], "area_coverage": metrics["area_coverage"],
            "ergodic_metric_dimples": metrics["ergodic_metric_dimples"],
            "ergodic_metric_trajectory": metrics["ergodic_metric_trajectory"],
            "heterogeneity": metrics["heterogeneity"], "solves": m.solver["solves"],
            "solver_failures": m.solver["failures"],
            "unreached_rows": result.unreached_rows, "unreached_mm": round(result.unreached_mm, 3),
            "unreached_dimples": result.unreached_dimples, "wall_s": compiled.build_info["wall_s"]}


def _print_table(s: dict) -> None:
    table = common.table(title=f"plan {s['plan']} ({s['plan_id']}): {s['method']}, communication {s['communication']}",
                  title_justify="left")
    for column in ("robot", "records", "dimples", "duration"):
        table.add_column(column, justify="right")
    for r in s["robots"]:
        table.add_row(str(r["id"]), f"{r['records']:,}", f"{r['dimples']:,}", f"{r['duration_ms'] / 1000:g} s")
    common.out_console.print(table)
    fmt = lambda v: "-" if v is None else f"{v:.4g}"  # noqa: E731
    common.out_console.print(f"dimples {s['dimples']:,}  area coverage {s['area_coverage']:.3%}  "
                      f"ergodic metric: dimples {fmt(s['ergodic_metric_dimples'])}, trajectory "
                      f"{fmt(s['ergodic_metric_trajectory'])}  heterogeneity {fmt(s['heterogeneity'])}  "
                      f"solves {s['solves']:,} ({s['solver_failures']} failed)  wall {s['wall_s']:.1f} s")
