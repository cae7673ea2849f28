"""The `ergoplan` command: one module per subcommand; typed errors are caught once, here."""

from __future__ import annotations

import importlib
import sys

import typer

from ..errors import EXIT_INTERRUPTED, EXIT_INVALID_INPUT, ErgoplanError
from . import common

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Plan, check and deliver multi-robot ergodic surface micro-patterning jobs.")


@app.callback()
def _options(debug: bool = typer.Option(False, "--debug", help="Show tracebacks of errors.")) -> None:
    common.STATE["debug"] = debug


COMMAND_MODULES = (
    "check",
    "density",
    "compile",
    "verify",
    "upload",
    "robot",
    "simulate",
    "hub",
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


def run(argv: list[str] | None = None) -> int:
    """Console entry point: exit codes as documented in the README."""
    _register()
    argv = list(sys.argv[1:] if argv is None else argv)
    common.STATE["debug"] = "--debug" in argv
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
