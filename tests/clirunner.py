"""Runs the real `ergoplan` entry point in-process and captures its exit code and output."""

import io
import json
from contextlib import redirect_stderr, redirect_stdout


class CliResult:
    def __init__(self, code, out, err):
        self.code, self.out, self.err = code, out, err

    def json(self):
        return json.loads(self.out)


def run_cli(*args) -> CliResult:
    """Run `ergoplan ARGS` in-process through its real entry point; returns code, stdout, stderr."""
    from ergoplan.cli import common
    from ergoplan.cli.main import run
    from rich.console import Console

    out, err = io.StringIO(), io.StringIO()
    saved = common.err_console, common.out_console
    common.err_console = Console(file=err, width=200, highlight=False)
    common.out_console = Console(file=out, width=200, highlight=False)
    code = 0
    try:
        with redirect_stdout(out), redirect_stderr(err):
            try:
                run([str(a) for a in args])
            except SystemExit as done:
                code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
    finally:
        common.err_console, common.out_console = saved
    return CliResult(code, out.getvalue(), err.getvalue())
