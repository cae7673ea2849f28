"""`ergoplan upload | start | stop | pause | resume | abort | fetch-logs`: a plan onto a fleet of robots, the run, and its logs home.

Robots are addressed as `--robot ID=ADDRESS` (repeatable) or `--robots FILE` (YAML or JSON, id ->
address); addresses are pyserial URLs: /dev/ttyACM0, COM3, socket://host:3333, rfc2217://host:port.
All robots are served in parallel; one that fails does not stop the others, and the exit status is 4
if any failed. Every wait on a robot is bounded by --timeout and --retries.

The link code (ergoplan.link.fleet, and through it the plan reader and numpy) is imported when a
command runs, not when the CLI starts: `ergoplan --help` stays fast.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path

from typing import TYPE_CHECKING, Annotated

import typer

from ..errors import InputError, RobotError
from . import common
from . import options as opt
from .common import atomic_write_bytes, output_folder, print_json, show_progress, warn
from .main import app

if TYPE_CHECKING:
    from ..link import fleet


def client_options(link: opt.Link, chunk_size: int = 1024) -> fleet.ClientOptions:
    """The link settings checked (one line, exit 2, for a bad one), with the fleet key they name."""
    from ..link import fleet
    from ..link.client import MAX_CHUNK

    if not link.timeout > 0:
        raise InputError(f"--timeout must be positive, got {link.timeout:g}")
    if link.retries < 0:
        raise InputError(f"--retries must be 0 or more, got {link.retries}")
    if not 0 < chunk_size <= MAX_CHUNK:
        raise InputError(f"--chunk-size must be in 1..{MAX_CHUNK}, got {chunk_size}")
    return fleet.ClientOptions(timeout_s=link.timeout, retries=link.retries, reconnects=link.retries,
                               chunk_size=chunk_size, baudrate=link.baud,
                               fleet_key=fleet.fleet_key(link.key_file, link.robots_file))


def addresses_of(link: opt.Link) -> dict[int, str]:
    """Robot id -> address from --robot and --robots."""
    from ..link import fleet

    return fleet.robot_addresses(link.robot, link.robots_file)


def fleet_for_plan(plan: Path, link: opt.Link, quiet: bool):
    """The addresses, plan id and per-robot files; a plan robot without an address is left out, with a warning."""
    from ..link import fleet

    addresses = addresses_of(link)  # bad addresses: exit 2 before the plan is read
    plan_id, files = fleet.plan_files(plan)
    missing = fleet.match_plan(addresses, files)
    if missing:
        warn(f"plan robot {', '.join(map(str, missing))} has no address and is left out", quiet)
    return addresses, plan_id, files


@contextmanager
def _bars(addresses: dict[int, str], verb: str, quiet: bool):
    """A progress bar per robot on stderr (only on a terminal, not with --quiet); yields progress_for."""
    if not show_progress(quiet):
        yield lambda rid: None
        return
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), DownloadColumn(), TimeElapsedColumn(),
                  console=common.err_console, transient=False) as progress:
        tasks = {rid: progress.add_task(f"{verb} robot {rid}", total=None) for rid in addresses}

        def progress_for(rid):
            return lambda done, total: progress.update(tasks[rid], completed=done, total=total)

        yield progress_for


def _finish(command: str, results: list[fleet.RobotResult], json_output: bool, quiet: bool,
            extra: dict | None = None, title: str = "") -> None:
    """The closing table (or JSON), then exit 4 with one line per failed robot."""
    failed = [r for r in results if not r.ok]
    if json_output:
        print_json({"command": command, **(extra or {}), "ok": not failed, "robots": [r.to_json() for r in results]})
    elif not quiet or failed:
        table = common.table(title=title or None, title_justify="left")
        for column, justify in (("robot", "right"), ("address", "left"), ("plan id", "left"), ("result", "left"),
                                ("bytes", "right"), ("seconds", "right"), ("error", "left")):
            table.add_column(column, justify=justify, overflow="fold")
        for r in results:
            result = r.action if r.ok else f"[red]{r.action}[/]"
            table.add_row(str(r.robot_id), r.address, r.plan_id or "-", result, f"{r.bytes:,}", f"{r.seconds:.2f}",
                          r.error or "")
        common.out_console.print(table)
    if failed:
        raise RobotError(f"{len(failed)} of {len(results)} robots failed",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in failed])


@app.command()
@opt.link_options
def upload(plan: opt.PlanFolder,
           link: opt.Link,
           force: Annotated[bool, typer.Option("--force", help="Upload even to robots that have this plan armed.")]
           = False,
           chunk_size: Annotated[int, typer.Option("--chunk-size", help="Data bytes per chunk.")] = 1024,
           json_output: opt.Json = False,
           quiet: Annotated[bool, opt.quiet("No progress bars, table only on failure.")] = False) -> None:
    """Put each robot's plan file on it, checked and armed; skip robots that have it armed already."""
    from ..link import fleet

    options = client_options(link, chunk_size)
    addresses, plan_id, files = fleet_for_plan(plan, link, quiet)
    with _bars(addresses, "upload", quiet) as progress_for:
        results = fleet.upload_fleet(addresses, plan_id, files, options, force, progress_for)
    _finish("upload", results, json_output, quiet, {"plan": str(plan), "plan_id": plan_id},
            f"upload {plan} ({plan_id})")


def battery_mv(volts: float) -> int:
    """--min-battery-v in mV, checked (0 turns the check off)."""
    if not 0 <= volts <= 60:
        raise InputError(f"--min-battery-v must be between 0 and 60 V, got {volts:g}")
    return int(round(volts * 1000))


@app.command()
@opt.link_options
def start(plan: opt.PlanFolder,
          link: opt.Link,
          delay: Annotated[float, opt.delay("Seconds from now until all robots begin together.")] = 3.0,
          max_fix_age: Annotated[int, opt.max_fix_age("Refuse to start unless every robot's last localization fix "
                                                      "is at most this many ms old.")] = opt.MAX_FIX_AGE_MS,
          min_battery_v: opt.MinBattery = opt.MIN_BATTERY_V,
          json_output: opt.Json = False,
          quiet: Annotated[bool, opt.quiet("No progress bars, table only on failure.")] = False) -> None:
    """Arm every robot (uploading where needed), then start all at one instant --delay s from now.
    If any robot is not ready (another robot model in its config, no fresh localization fix, a low battery), none is
    started."""
    from ..link import fleet

    if not 0.1 <= delay <= 3600:
        raise InputError(f"--delay must be between 0.1 and 3600 s, got {delay:g}")
    if not 0 < max_fix_age <= 60000:
        raise InputError(f"--max-fix-age must be between 1 and 60000 ms, got {max_fix_age}")
    min_battery_mv = battery_mv(min_battery_v)
    options = client_options(link)
    addresses, plan_id, files = fleet_for_plan(plan, link, quiet)
    with _bars(addresses, "arm", quiet) as progress_for:
        results = fleet.start_fleet(addresses, plan_id, files, options, delay, progress_for, max_fix_age,
                                    min_battery_mv)
    if any(r.action == "started" for r in results) and not all(r.ok for r in results):
        warn("some robots did start: `ergoplan stop` stops them", quiet)
    _finish("start", results, json_output, quiet, {"plan": str(plan), "plan_id": plan_id, "delay_s": delay},
            f"start {plan} ({plan_id}) in {delay:g} s")


@app.command()
@opt.link_options
def status(link: opt.Link,
           plan: Annotated[Path, typer.Option("--plan", help="Also check each robot is ready to start this plan "
                                                             "(its robot model, a fresh fix): exit 4 if one is not.")]
           = None,
           max_fix_age: Annotated[int, opt.max_fix_age("With --plan: the oldest localization fix that counts as "
                                                       "fresh, ms.")] = opt.MAX_FIX_AGE_MS,
           min_battery_v: opt.MinBattery = opt.MIN_BATTERY_V,
           json_output: opt.Json = False,
           quiet: Annotated[bool, opt.quiet("Table only on failure.")] = False) -> None:
    """What every robot reports in HELLO: state, armed plan, firmware, config hash, fix age, reset cause, battery,
    authentication mode (key, open, locked) and the requests it refused as unauthenticated since boot."""
    from ..link import fleet

    options = client_options(link)
    files = None
    if plan is not None:
        addresses, plan_id, files = fleet_for_plan(plan, link, quiet)
    else:
        addresses = addresses_of(link)
    results = fleet.status_fleet(addresses, options, files, max_fix_age, battery_mv(min_battery_v))
    failed = [r for r in results if not r.ok]
    if json_output:
        print_json({"command": "status", "plan": str(plan) if plan else None, "ok": not failed,
                    "robots": [r.to_json() for r in results]})
    elif not quiet or failed:
        table = common.table(title="status", title_justify="left")
        for column in ("robot", "state", "plan id", "firmware", "config hash", "fix age ms", "reset", "battery V",
                       "auth", "refused", "result", "error"):
            table.add_column(column, overflow="fold")
        for r in results:
            d = r.detail
            table.add_row(str(r.robot_id), d.get("state", "-"), r.plan_id or "-", d.get("firmware", "-"),
                          d.get("config_hash", "-"), _text(d.get("fix_age_ms")), _text(d.get("reset_cause")),
                          _text(d.get("battery_v")), _text(d.get("auth")), _text(d.get("auth_refusals")), r.action,
                          r.error or "")
        common.out_console.print(table)
    if failed:
        raise RobotError(f"{len(failed)} of {len(results)} robots not ready or not answering",
                         [f"robot {r.robot_id} ({r.address}): {r.error}" for r in failed])


def _text(value) -> str:
    return "-" if value is None else str(value)


@app.command()
@opt.link_options
def stop(link: opt.Link, json_output: opt.Json = False,
         quiet: Annotated[bool, opt.quiet("Table only on failure.")] = False) -> None:
    """Stop every robot now: wheels and tool off, the run ends (the plan stays armed)."""
    from ..link import fleet

    options = client_options(link)
    results = fleet.stop_fleet(addresses_of(link), options)
    _finish("stop", results, json_output, quiet, title="stop")


def _fleet_command(command: str, summary: str) -> None:
    """Register `ergoplan COMMAND --robot ...`: the one request sent to every robot in parallel."""

    def run(link: opt.Link, json_output: opt.Json = False,
            quiet: Annotated[bool, opt.quiet("Table only on failure.")] = False) -> None:
        from ..link import fleet

        options = client_options(link)
        results = fleet.command_fleet(addresses_of(link), options, command)
        _finish(command, results, json_output, quiet, title=command)

    run.__doc__ = summary
    app.command(command)(opt.link_options(run))


_fleet_command("pause", "Pause every robot: wheels and tool off, the plan clock held, each stays where it is "
                        "(`resume` goes on).")
_fleet_command("resume", "Resume every paused robot from the plan time it paused at.")
_fleet_command("abort", "Abort every robot's run (running or paused): it ends for good, state `aborted`.")


@app.command("fetch-logs")
@opt.link_options
def fetch_logs(plan: Annotated[Path, opt.plan_folder("The plan folder the robots ran.")],
               output: Annotated[Path, opt.output("Folder for the logs (created if missing).")],
               link: opt.Link,
               json_output: opt.Json = False,
               quiet: Annotated[bool, opt.quiet("No progress bars, table only on failure.")] = False) -> None:
    """Bring each robot's as-built log home as LOGDIR/robot-<id>.log (for `ergoplan verify --as-built`)."""
    from ..link import fleet

    options = client_options(link)
    addresses, plan_id, files = fleet_for_plan(plan, link, quiet)
    output = output_folder(output)
    with _bars(addresses, "fetch", quiet) as progress_for:
        results = fleet.fetch_fleet(addresses, files, options, output, plan_id, atomic_write_bytes, progress_for)
    if any(r.ok for r in results):
        index = output / fleet.LOG_INDEX
        previous = None
        try:
            previous = json.loads(index.read_text()) if index.exists() else None
        except (OSError, ValueError):
            previous = None
        atomic_write_bytes(index, fleet.log_index(plan_id, results, previous if isinstance(previous, dict) else None))
    for r in results:
        if r.ok and r.detail.get("partial"):
            warn(f"robot {r.robot_id} is {r.detail.get('state')}: its log is partial", quiet)
    _finish("fetch-logs", results, json_output, quiet, {"plan": str(plan), "plan_id": plan_id, "output": str(output)},
            f"fetch-logs {plan} ({plan_id}) -> {output}")
