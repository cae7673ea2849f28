"""The options several commands share, each defined once (as rasterio's rio/options.py does).

A flag whose help is the same everywhere is an `Annotated` alias (`json_output: options.Json = False`);
one whose help says what it does for that command is a function of the help
(`quiet: Annotated[bool, options.quiet("No table.")] = False`). Defaults stay in the signatures (typer
wants them there). The fleet link options come as one group: `@link_options` gives a command --robot,
--robots, --key-file, --timeout, --retries and --baud, handed to it as one `Link`.

This module imports nothing heavy: `ergoplan --help` loads it for every command.
"""

from __future__ import annotations

import functools
import inspect
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated

import typer

# Defaults whose homes are heavier than this module may be (they would load at every `ergoplan --help`);
# tests/test_cli_startup.py holds each equal to its home.
# The oldest localization fix a start accepts by default: the firmware's default loc_timeout_ms, past
# which it would stop on its first step (ergoplan.link.fleet.MAX_FIX_AGE_MS, ergofw.config's default).
MAX_FIX_AGE_MS = 500
DEFAULT_TIMEOUT_S = 2.0   # ergoplan.link.client.DEFAULT_TIMEOUT_S
DEFAULT_RETRIES = 5       # ergoplan.link.client.DEFAULT_RETRIES
MIN_BATTERY_V = 3.7  # ergoplan.link.fleet.MIN_BATTERY_MV / 1000 (a test holds them equal)
CLUSTER_ENV = "ERGOPLAN_CLUSTER"   # ergoplan.planners.pool.CLUSTER_ENV (a test holds them equal)

ROBOT_HELP = "ID=ADDRESS, e.g. 1=/dev/ttyACM0 or 2=socket://robot-2.local:3333 (repeatable)."
ROBOTS_FILE_HELP = "YAML or JSON file mapping robot id to address (under `robots:`, beside an optional `key_file:`)."
KEY_FILE_HELP = ("The fleet key file (64 hex digits): authenticates this host to robots that run with a fleet key "
                 "(default: the robots file's key_file).")


def quiet(help: str = "No messages on stderr."):
    return typer.Option("--quiet", "-q", help=help)


def json_output(help: str = "Print one JSON document."):
    return typer.Option("--json", help=help)


def output(help: str):
    return typer.Option("-o", "--output", help=help)


def plan_folder(help: str = "The plan folder."):
    return typer.Argument(help=help)


def seed(help: str):
    return typer.Option("--seed", help=help)


def cluster(help: str):
    return typer.Option("--cluster", envvar=CLUSTER_ENV, help=help)


def workers(help: str):
    return typer.Option("--workers", min=1, help=help)


def trials(help: str):
    return typer.Option("--trials", min=1, help=help)


def as_built(help: str):
    return typer.Option("--as-built", metavar="LOGDIR", help=help)


def key_file(help: str = KEY_FILE_HELP):
    return typer.Option("--key-file", help=help)


def delay(help: str):
    return typer.Option("--delay", help=help)


def max_fix_age(help: str):
    return typer.Option("--max-fix-age", help=help)


def intrinsics(help: str):
    return typer.Option("--intrinsics", help=help)


Debug = Annotated[bool, typer.Option("--debug", help="Show tracebacks of errors.")]
Quiet = Annotated[bool, quiet()]
Json = Annotated[bool, json_output()]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing plan folder.")]
JobFile = Annotated[Path, typer.Argument(help="The job YAML file.")]
PlanFolder = Annotated[Path, plan_folder()]
Robot = Annotated[list[str], typer.Option("--robot", "-r", help=ROBOT_HELP)]
RobotsFile = Annotated[Path, typer.Option("--robots", metavar="FLEET", help=ROBOTS_FILE_HELP)]
KeyFile = Annotated[Path, key_file()]
Timeout = Annotated[float, typer.Option("--timeout", help="Seconds to wait for each reply.")]
Retries = Annotated[int, typer.Option("--retries", help="Resends per request, and reconnections per robot.")]
Baud = Annotated[int, typer.Option("--baud", help="Baud rate for serial ports.")]
MaxFixAge = Annotated[int, max_fix_age("The oldest localization fix that counts as fresh, ms.")]
MinBattery = Annotated[float, typer.Option("--min-battery-v", help="Refuse to start a robot whose battery "
                                           "(where its board reports one) is under this, V.")]


@dataclass(frozen=True)
class Link:
    """How to reach the fleet: the robots' addresses (--robot, --robots) and the link settings."""
    robot: list[str] | None = None
    robots_file: Path | None = None
    key_file: Path | None = None
    timeout: float = DEFAULT_TIMEOUT_S
    retries: int = DEFAULT_RETRIES
    baud: int = 115200


_LINK_OPTIONS = {"robot": Robot, "robots_file": RobotsFile, "key_file": KeyFile, "timeout": Timeout,
                 "retries": Retries, "baud": Baud}


def link_options(command):
    """Give COMMAND the fleet link options in place of its `link` parameter, handed to it as one `Link`."""
    signature = inspect.signature(command, eval_str=True)
    defaults = Link()
    parameters = []
    for parameter in signature.parameters.values():   # all keyword-only (typer passes them so): any order
        if parameter.name != "link":
            parameters.append(parameter.replace(kind=inspect.Parameter.KEYWORD_ONLY))
            continue
        parameters += [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, annotation=_LINK_OPTIONS[f.name],
                                         default=getattr(defaults, f.name)) for f in fields(Link)]

    @functools.wraps(command)
    def with_link(**given):
        link = Link(**{f.name: given.pop(f.name) for f in fields(Link)})
        return command(link=link, **given)

    with_link.__signature__ = signature.replace(parameters=parameters)
    with_link.__annotations__ = {p.name: p.annotation for p in parameters}
    return with_link
