"""What several commands share: the consoles, tables, JSON output, progress bars and atomic writes.

rich is imported when a console, table or bar is first used, not when the CLI starts, so a plain
`ergoplan --help` (not on a terminal: see main.run) loads none of it.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path

from ..errors import InputError
from ..files import atomic_write_bytes  # noqa: F401  (re-exported: the commands write through it)

CONSOLES = {"err_console": True, "out_console": False}   # name -> on stderr

STATE = {"debug": False}


def __getattr__(name: str):
    """`err_console` (stderr) and `out_console` (stdout): rich consoles, made on first use and kept as
    this module's attributes (a test may replace them)."""
    if name not in CONSOLES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from rich.console import Console

    console = globals()[name] = Console(stderr=CONSOLES[name], highlight=False)
    return console


def _console(name: str):
    return globals()[name] if name in globals() else __getattr__(name)


def table(*args, **kwargs):
    """A rich Table (`rich.table.Table`'s arguments)."""
    from rich.table import Table

    return Table(*args, **kwargs)


def print_json(document) -> None:
    """One JSON document on stdout."""
    sys.stdout.write(json.dumps(document, indent=2, sort_keys=False, default=_jsonable) + "\n")
    sys.stdout.flush()


def _jsonable(value):
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot serialize {type(value).__name__}")


def warn(message: str, quiet: bool = False) -> None:
    if not quiet:
        _console("err_console").print(f"[yellow]warning:[/] {message}", soft_wrap=True)


def show_progress(quiet: bool) -> bool:
    """Bars only on a terminal and never with --quiet."""
    return not quiet and _console("err_console").is_terminal


@contextmanager
def progress_bar(description: str, total: float, quiet: bool):
    """A rich progress bar on stderr (or nothing); yields update(done, text)."""
    if not show_progress(quiet):
        yield lambda done, text="": None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=_console("err_console"),
                  transient=False) as progress:
        task = progress.add_task(description, total=total, info="")
        yield lambda done, text="": progress.update(task, completed=done, info=text)


def output_path(path: Path) -> Path:
    """An output path whose folder exists."""
    path = Path(path)
    if not path.parent.exists():
        raise InputError(f"{path}: the folder {path.parent} does not exist")
    return path


def output_folder(path: Path) -> Path:
    """An output folder: created if missing; its parent must exist and it must not be a file."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: exists and is not a folder")
    if not path.parent.exists():
        raise InputError(f"{path}: the folder {path.parent} does not exist")
    path.mkdir(exist_ok=True)
    return path
