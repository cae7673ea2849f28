"""`ergoplan upload | start | stop | pause | resume | abort | fetch-logs`: a plan onto a fleet of robots, the run, and its logs home.

Robots are addressed as `--robot ID=ADDRESS` (repeatable) or `--robots FILE` (YAML or JSON, id ->
address); addresses are pyserial URLs: /dev/ttyACM0, COM3, socket://host:3333, rfc2217://host:port.
All robots are served in parallel; one that fails does not stop the others, and the exit status is 4
if any failed. Every wait on a robot is bounded by --timeout and --retries.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from pathlib import Path

import typer
from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ..errors import InputError, RobotError
from ..link import fleet
from ..link.client import DEFAULT_RETRIES, DEFAULT_TIMEOUT_S, MAX_CHUNK
from . import common
from .common import atomic_write_bytes, output_folder, print_json, show_progress, warn
from .main import app

ROBOT_HELP = "ID=ADDRESS, e.g. 1=/dev/ttyACM0 or 2=socket://robot-2.local:3333 (repeatable)."
ROBOTS_FILE_HELP = "YAML or JSON file mapping robot id to address (under `robots:`, beside an optional `key_file:`)."
KEY_FILE_HELP = ("The fleet key file (64 hex digits): authenticates this host to robots that run with a fleet key "
                 "(default: the robots file's key_file).")


def _options(timeout: float, retries: int, baud: int, chunk_size: int = 1024, key_file: Path | None = None,
             robots_file: Path | None = None) -> fleet.ClientOptions:
    if not timeout > 0:
        raise InputError(f"--timeout must be positive, got {timeout:g}")
    if retries < 0:
        raise InputError(f"--retries must be 0 or more, got {retries}")
    if not 0 < chunk_size <= MAX_CHUNK:
        raise InputError(f"--chunk-size must be in 1..{MAX_CHUNK}, got {chunk_size}")
    return fleet.ClientOptions(timeout_s=timeout, retries=retries, reconnects=retries, chunk_size=chunk_size,
                               baudrate=baud, fleet_key=fleet.fleet_key(key_file, robots_file))


def _fleet_for_plan(plan: Path, robot: list[str] | None, robots_file: Path | None, quiet: bool):
    addresses = fleet.robot_addresses(robot, robots_file)  # bad addresses: exit 2 before the plan is read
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
        table = Table(title=title or None, title_justify="left")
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
def upload(plan: Path = typer.Argument(..., help="The plan folder."),
           robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
           robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
           key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
           force: bool = typer.Option(False, "--force", help="Upload even to robots that have this plan armed."),
           timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
           retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                       help="Resends per request, and reconnections per robot."),
           chunk_size: int = typer.Option(1024, "--chunk-size", help="Data bytes per chunk."),
           baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
           json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
           quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars, table only on failure.")) -> None:
    """Put each robot's plan file on it, checked and armed; skip robots that have it armed already."""
    options = _options(timeout, retries, baud, chunk_size, key_file, robots_file)
    addresses, plan_id, files = _fleet_for_plan(plan, robot, robots_file, quiet)
    with _bars(addresses, "upload", quiet) as progress_for:
        results = fleet.upload_fleet(addresses, plan_id, files, options, force, progress_for)
    _finish("upload", results, json_output, quiet, {"plan": str(plan), "plan_id": plan_id},
            f"upload {plan} ({plan_id})")


@app.command()
def start(plan: Path = typer.Argument(..., help="The plan folder."),
          robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
          robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
          key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
          delay: float = typer.Option(3.0, "--delay", help="Seconds from now until all robots begin together."),
          max_fix_age: int = typer.Option(fleet.MAX_FIX_AGE_MS, "--max-fix-age",
                                          help="Refuse to start unless every robot's last localization fix "
                                               "is at most this many ms old."),
          timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
          retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                      help="Resends per request, and reconnections per robot."),
          baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
          json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars, table only on failure.")) -> None:
    """Arm every robot (uploading where needed), then start all at one instant --delay s from now.
    If any robot is not ready (another robot model in its config, no fresh localization fix), none is started."""
    if not 0.1 <= delay <= 3600:
        raise InputError(f"--delay must be between 0.1 and 3600 s, got {delay:g}")
    if not 0 < max_fix_age <= 60000:
        raise InputError(f"--max-fix-age must be between 1 and 60000 ms, got {max_fix_age}")
    options = _options(timeout, retries, baud, key_file=key_file, robots_file=robots_file)
    addresses, plan_id, files = _fleet_for_plan(plan, robot, robots_file, quiet)
    with _bars(addresses, "arm", quiet) as progress_for:
        results = fleet.start_fleet(addresses, plan_id, files, options, delay, progress_for, max_fix_age)
    if any(r.action == "started" for r in results) and not all(r.ok for r in results):
        warn("some robots did start: `ergoplan stop` stops them", quiet)
    _finish("start", results, json_output, quiet, {"plan": str(plan), "plan_id": plan_id, "delay_s": delay},
            f"start {plan} ({plan_id}) in {delay:g} s")


@app.command()
def status(robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
           robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
           key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
           plan: Path = typer.Option(None, "--plan", help="Also check each robot is ready to start this plan "
                                                          "(its robot model, a fresh fix): exit 4 if one is not."),
           max_fix_age: int = typer.Option(fleet.MAX_FIX_AGE_MS, "--max-fix-age",
                                           help="With --plan: the oldest localization fix that counts as fresh, ms."),
           timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
           retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                       help="Resends per request, and reconnections per robot."),
           baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
           json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
           quiet: bool = typer.Option(False, "--quiet", "-q", help="Table only on failure.")) -> None:
    """What every robot reports in HELLO: state, armed plan, firmware, config hash, fix age, reset cause, battery,
    authentication mode (key, open, locked) and the requests it refused as unauthenticated since boot."""
    options = _options(timeout, retries, baud, key_file=key_file, robots_file=robots_file)
    files = None
    if plan is not None:
        addresses, plan_id, files = _fleet_for_plan(plan, robot, robots_file, quiet)
    else:
        addresses = fleet.robot_addresses(robot, robots_file)
    results = fleet.status_fleet(addresses, options, files, max_fix_age)
    failed = [r for r in results if not r.ok]
    if json_output:
        print_json({"command": "status", "plan": str(plan) if plan else None, "ok": not failed,
                    "robots": [r.to_json() for r in results]})
    elif not quiet or failed:
        table = Table(title="status", title_justify="left")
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
def stop(robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
         robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
         key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
         timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
         retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                     help="Resends per request, and reconnections per robot."),
         baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
         json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
         quiet: bool = typer.Option(False, "--quiet", "-q", help="Table only on failure.")) -> None:
    """Stop every robot now: wheels and tool off, the run ends (the plan stays armed)."""
    options = _options(timeout, retries, baud, key_file=key_file, robots_file=robots_file)
    addresses = fleet.robot_addresses(robot, robots_file)
    results = fleet.stop_fleet(addresses, options)
    _finish("stop", results, json_output, quiet, title="stop")


def _fleet_command(command: str, summary: str) -> None:
    """Register `ergoplan COMMAND --robot ...`: the one request sent to every robot in parallel."""

    def run(robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
            robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
            key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
            timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
            retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                        help="Resends per request, and reconnections per robot."),
            baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
            json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
            quiet: bool = typer.Option(False, "--quiet", "-q", help="Table only on failure.")) -> None:
        options = _options(timeout, retries, baud, key_file=key_file, robots_file=robots_file)
        addresses = fleet.robot_addresses(robot, robots_file)
        results = fleet.command_fleet(addresses, options, command)
        _finish(command, results, json_output, quiet, title=command)

    run.__doc__ = summary
    app.command(command)(run)


_fleet_command("pause", "Pause every robot: wheels and tool off, the plan clock held, each stays where it is "
                        "(`resume` goes on).")
_fleet_command("resume", "Resume every paused robot from the plan time it paused at.")
_fleet_command("abort", "Abort every robot's run (running or paused): it ends for good, state `aborted`.")


@app.command("fetch-logs")
def fetch_logs(plan: Path = typer.Argument(..., help="The plan folder the robots ran."),
               output: Path = typer.Option(..., "-o", "--output", help="Folder for the logs (created if missing)."),
               robot: list[str] = typer.Option(None, "--robot", "-r", help=ROBOT_HELP),
               robots_file: Path = typer.Option(None, "--robots", help=ROBOTS_FILE_HELP),
               key_file: Path = typer.Option(None, "--key-file", help=KEY_FILE_HELP),
               timeout: float = typer.Option(DEFAULT_TIMEOUT_S, "--timeout", help="Seconds to wait for each reply."),
               retries: int = typer.Option(DEFAULT_RETRIES, "--retries",
                                           help="Resends per request, and reconnections per robot."),
               baud: int = typer.Option(115200, "--baud", help="Baud rate for serial ports."),
               json_output: bool = typer.Option(False, "--json", help="Print one JSON document."),
               quiet: bool = typer.Option(False, "--quiet", "-q",
                                          help="No progress bars, table only on failure.")) -> None:
    """Bring each robot's as-built log home as LOGDIR/robot-<id>.log (for `ergoplan verify --as-built`)."""
    options = _options(timeout, retries, baud, key_file=key_file, robots_file=robots_file)
    addresses, plan_id, files = _fleet_for_plan(plan, robot, robots_file, quiet)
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
