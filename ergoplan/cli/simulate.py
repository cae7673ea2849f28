"""`ergoplan simulate PLAN -o LOGDIR` (the digital twin) and `ergoplan experiment paper`."""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from . import common
from . import options as opt
from .common import atomic_write_bytes, output_folder, print_json, progress_bar
from .main import app

experiment_app = typer.Typer(no_args_is_help=True, help="Reproduce the paper's studies in simulation.")
app.add_typer(experiment_app, name="experiment")


@contextmanager
def _cluster_errors():
    """A Dask cluster that cannot be used (unreachable, no workers, lost workers): one line, exit 2 (a
    bad --cluster / ERGOPLAN_CLUSTER, like any bad flag)."""
    from ..sim.trials import ClusterError

    try:
        yield
    except ClusterError as error:
        raise InputError(f"--cluster: {error}") from None


def _fmt(v, spec=".4g"):
    return "-" if v is None else format(v, spec)


@app.command("simulate")
def simulate_command(
        plan_folder: Annotated[Path, opt.plan_folder("The plan folder (from `ergoplan compile`).")],
        output: Annotated[Path, opt.output("Folder for the as-built logs (robot-<id>.log).")],
        conditions_file: Path = typer.Option(None, "--conditions", help="YAML/JSON conditions (default: the paper's set-up)."),
        seed: Annotated[int, opt.seed("Seed of the run (trial i uses seed + i).")] = 0,
        trials: Annotated[int, opt.trials("Seeded trials, run in parallel; writes a summary.")] = 1,
        workers: Annotated[int, opt.workers("Worker processes for --trials (default: all cores).")] = None,
        cluster: Annotated[str, opt.cluster("Dask scheduler address (tcp://HOST:8786) to run --trials on; its "
                                            "workers must see the plan and output folders.")] = None,
        contact: str = typer.Option(None, "--contact", help="Contact mode: protocol, reflect, elastic or ghost (overrides the file)."),
        quiet: Annotated[bool, opt.quiet("No progress bar or table.")] = False,
        json_output: opt.Json = False,
) -> None:
    """Run every robot's firmware in closed loop against simulated bodies, camera and contacts; write the logs
    the robots would write, so `ergoplan verify PLAN --as-built LOGDIR` reads them unchanged."""
    from ..plan import load_plan
    from ..sim.conditions import load_conditions
    from ..sim.metrics import run_metrics
    from ..sim.runner import simulate, write_run
    from ..sim.trials import run_trials

    conditions = load_conditions(conditions_file)      # validated before any work
    if contact is not None:
        conditions = conditions.replace(contact=contact)
    plan = load_plan(plan_folder)
    output = output_folder(output)
    if trials == 1:
        total = max(int(r.records["t_ms"][-1]) for r in plan.robots) / 1000.0
        with progress_bar(f"simulate {plan.plan_id}", total, quiet) as update:
            run = simulate(plan, conditions, seed, progress=lambda done, tot: update(done, f"{done:.0f} s"))
        write_run(run, output)
        m = run_metrics(plan, run)
        doc = {"plan": str(plan_folder), "plan_id": plan.plan_id, "logs": str(output), "seed": seed,
               "conditions": conditions.to_dict(), "metrics": m.to_dict(),
               "robots": [{"id": r.robot_id, "log": f"robot-{r.robot_id}.log", "dimples": int(len(r.placed)),
                           "bumps": r.bumps, "faults": r.faults, "finished": r.finished,
                           "finish_s": None if r.finish_s != r.finish_s else r.finish_s} for r in run.robots]}
        atomic_write_bytes(output / "simulation.json", (json.dumps(doc, indent=2) + "\n").encode())
        if json_output:
            print_json(doc)
        elif not quiet:
            _print_run(doc)
        return
    seeds = range(seed, seed + trials)
    with progress_bar(f"simulate {trials} trials", trials, quiet) as update:
        with _cluster_errors():
            summary = run_trials(plan_folder, conditions, seeds, output, workers,
                                 progress=lambda done, tot: update(done, f"{done}/{tot}"), cluster=cluster)
    doc = {"plan": str(plan_folder), "plan_id": summary.plan_id, "logs": str(output),
           "conditions": conditions.to_dict(), **summary.to_dict()}
    atomic_write_bytes(output / "summary.json", (json.dumps(doc, indent=2) + "\n").encode())
    if json_output:
        print_json(doc)
    elif not quiet:
        _print_trials(doc)


def _print_run(doc: dict) -> None:
    m = doc["metrics"]
    table = common.table(title=f"simulated {doc['plan_id']} (seed {doc['seed']}, contact {doc['conditions']['contact']})",
                  title_justify="left")
    for column in ("robot", "dimples", "bumps", "faults", "finished"):
        table.add_column(column, justify="right")
    for r in doc["robots"]:
        table.add_row(str(r["id"]), f"{r['dimples']:,}", str(r["bumps"]), str(r["faults"]),
                      f"{r['finish_s']:.1f} s" if r["finished"] else "no")
    common.out_console.print(table)
    common.out_console.print(f"dimples {m['dimples_placed']:,} of {m['dimples_planned']:,} planned  ergodic metric placed "
                      f"{_fmt(m['ergodic_metric_placed'])} (planned {_fmt(m['ergodic_metric_planned'])})  performance "
                      f"{_fmt(m['performance'])}  heterogeneity {_fmt(m['heterogeneity'])}  tracking error p95 "
                      f"{_fmt(m['tracking_error_p95_mm'], '.2f')} mm  contacts {m['contacts']}")
    common.err_console.print(f"logs in {doc['logs']} (ergoplan verify PLAN --as-built {doc['logs']})")


def _print_trials(doc: dict) -> None:
    table = common.table(title=f"{len(doc['seeds'])} trials of {doc['plan_id']} (contact {doc['conditions']['contact']})",
                  title_justify="left")
    for column in ("figure", "median", "q1", "q3", "min", "max"):
        table.add_column(column, justify="right" if column != "figure" else "left")
    for name, s in doc["statistics"].items():
        if s is None:
            table.add_row(name, "-", "-", "-", "-", "-")
        else:
            table.add_row(name, *(_fmt(s[k]) for k in ("median", "q1", "q3", "min", "max")))
    common.out_console.print(table)


@experiment_app.command("paper")
def experiment_paper(
        output: Annotated[Path, opt.output("Folder for plans, logs, results.")] = Path("experiment-paper"),
        trials: Annotated[int, opt.trials("Trials per case (objective x communication).")] = 25,
        duration: float = typer.Option(None, "--duration", help="Robot time per trial in s (default 20: about 4 min for 25 trials on 2 cores; the paper ran 900)."),
        workers: Annotated[int, opt.workers("Worker processes (default: all cores).")] = None,
        cluster: Annotated[str, opt.cluster("Dask scheduler address (tcp://HOST:8786) to run the cases on; its "
                                            "workers must see the output folder.")] = None,
        no_logs: bool = typer.Option(False, "--no-logs", help="Do not keep the as-built logs of every trial."),
        quiet: Annotated[bool, opt.quiet("No progress bar or table.")] = False,
        json_output: Annotated[bool, opt.json_output("Print the per-case summary as JSON.")] = False,
) -> None:
    """The paper's simulation study: club and dog x no/full communication x N trials, 4 robots; median and
    IQR of trajectory heterogeneity and of performance, a table and box plots (figure.png)."""
    from ..sim import experiment as ex

    duration = ex.DEFAULT_DURATION_S if duration is None else duration
    if duration <= 0:
        raise InputError(f"--duration must be positive, got {duration:g}")
    output = Path(output)
    if not output.parent.exists():
        raise InputError(f"{output}: the folder {output.parent} does not exist")
    n = len(ex.cases(trials))
    with progress_bar(f"experiment paper ({n} runs)", n, quiet) as update:
        with _cluster_errors():
            result = ex.run_paper(output, trials, duration, workers, keep_logs=not no_logs,
                                  progress=lambda done, tot: update(done, f"{done}/{tot}"), cluster=cluster)
    paths = ex.write_results(result, output)
    if json_output:
        print_json({"cases": result["cases"], **{k: str(v) for k, v in paths.items()}})
        return
    if quiet:
        return
    table = common.table(title=f"paper experiment: {trials} trials x {duration:g} s, 4 robots (median [IQR])",
                  title_justify="left")
    for column in ("objective", "communication", "heterogeneity", "performance", "placed-dimple metric", "bumps",
                   "finished"):
        table.add_column(column, justify="left" if column in ("objective", "communication") else "right")
    for c in result["cases"]:
        cell = lambda s: f"{_fmt(s['median'])} [{_fmt(s['iqr'])}]"  # noqa: E731
        table.add_row(c["objective"], c["communication"], cell(c["heterogeneity"]), cell(c["performance"]),
                      cell(c["ergodic_metric_placed"]), _fmt(c["bumps"]["median"], "g"), c["finished"])
    common.out_console.print(table)
    common.err_console.print(f"results in {paths['json']}, {paths['csv']}; box plots in {paths['figure']}")
