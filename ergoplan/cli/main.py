"""The `ergoplan` command: one module per subcommand; typed errors are caught once, here.

Starting the CLI imports every command module, so they import only typer and light modules at their
top; a command imports the heavy ones (OpenCV, Shapely, SciPy, CasADi, the planners, verify, sim, hub,
link) in its body, so `ergoplan --help` and `ergoplan COMMAND --help` load none of them
(bench/cli_startup.py measures it, tests/test_cli_startup.py holds it). Help is typer's rich page on a
terminal and click's plain text otherwise (piped, captured): rich's help machinery alone takes longer
to import than the rest of the CLI, and a pipe gets no colours or boxes from it.
"""

from __future__ import annotations

import importlib
import math
import sys
from typing import Annotated

import typer

from ..errors import EXIT_INTERRUPTED, EXIT_INVALID_INPUT, ErgoplanError
from . import common
from . import options as opt

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Plan, check and deliver multi-robot ergodic surface micro-patterning jobs.")


def _nonfinite_flag(argv: list[str]) -> str | None:
    """The first flag given NaN or infinity (`--duration nan`, `--timeout=inf`): no flag takes one."""
    for i, token in enumerate(argv):
        name, value = token.split("=", 1) if token.startswith("--") and "=" in token else \
            (token, argv[i + 1] if token.startswith("-") and i + 1 < len(argv) else None)
        if value is None:
            continue
        try:
            number = float(value)
        except ValueError:
            continue
        if not math.isfinite(number):
            return f"{name}: expected a finite number, found {value!r}"
    return None


def version_line() -> str:
    """ergoplan's version, CasADi's (from its package metadata: CasADi itself is not imported), the firmware's,
    the link protocol's and the plan format's (the ones this ergoplan speaks and writes)."""
    from importlib.metadata import PackageNotFoundError, version as package_version

    from ergofw import protocol

    from .. import __version__

    try:
        casadi = f"CasADi {package_version('casadi')}"
    except PackageNotFoundError:
        casadi = "CasADi not installed"
    firmware = ".".join(map(str, protocol.FIRMWARE_VERSION))
    return (f"ergoplan {__version__} ({casadi}, firmware {firmware}, protocol {protocol.PROTOCOL_VERSION}, "
            f"plan format {protocol.PLAN_FORMAT_VERSION})")


def _print_version(value: bool) -> None:
    if value:
        common.out_console.print(version_line(), markup=False)
        raise typer.Exit(0)


Version = Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                       help="Print the versions of ergoplan, CasADi, the firmware, the link "
                                            "protocol and the plan format.")]


@app.callback()
def _options(debug: opt.Debug = False, version: Version = False) -> None:
    common.STATE["debug"] = debug


COMMAND_MODULES = (
    "check",
    "density",
    "compile",
    "verify",
    "upload",
    "robot",
    "robot_config",
    "simulate",
    "hub",
    "run",
    "replan",
)


def _register() -> None:
    """Import every command module; each registers its commands on `app`."""
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.{name}")


def _usage_error(exc: Exception) -> tuple[str, int] | None:
    """Bad flags and friends, from click or from typer's own copy of it: (message, exit code)."""
    for module_name in ("typer._click.exceptions", "click.exceptions"):
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            continue
        if isinstance(exc, getattr(module, "Abort", ())):
            return "interrupted", EXIT_INTERRUPTED
        if isinstance(exc, getattr(module, "ClickException", ())):
            return exc.format_message(), EXIT_INVALID_INPUT
    return None


def help_markup(stdout) -> str | None:
    """typer's markup mode for the help pages: "rich" (boxes, colours) on a terminal, None (click's plain
    text, without importing rich) elsewhere."""
    isatty = getattr(stdout, "isatty", None)
    return "rich" if isatty is not None and isatty() else None


def run(argv: list[str] | None = None) -> int:
    """Console entry point: exit codes as documented in the README."""
    _register()
    app.rich_markup_mode = help_markup(sys.stdout)
    argv = list(sys.argv[1:] if argv is None else argv)
    common.STATE["debug"] = "--debug" in argv
    if (problem := _nonfinite_flag(argv)) is not None:
        common.err_console.print(f"ergoplan: {problem}", markup=False, soft_wrap=True)
        sys.exit(EXIT_INVALID_INPUT)
    try:
        code = app(args=argv, prog_name="ergoplan", standalone_mode=False)
        sys.exit(code if isinstance(code, int) else 0)
    except ErgoplanError as error:
        if common.STATE["debug"]:
            raise
        for line in error.problems:
            common.err_console.print(f"ergoplan: {line}", markup=False, soft_wrap=True)
        sys.exit(error.exit_code)
    except KeyboardInterrupt:
        common.err_console.print("ergoplan: interrupted", markup=False)
        sys.exit(EXIT_INTERRUPTED)
    except typer.Exit as done:
        sys.exit(done.exit_code)
    except Exception as exc:
        usage = _usage_error(exc)
        if usage is None or common.STATE["debug"]:
            raise
        message, code = usage
        common.err_console.print(f"ergoplan: {message}", markup=False, soft_wrap=True)
        sys.exit(code)
    return 0


if __name__ == "__main__":  # python -m ergoplan.cli.main: run the registered app, not this __main__ copy
    from ergoplan.cli.main import run as _run

    _run()
