"""What several commands share: the consoles, JSON output, progress bars and atomic writes."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from ..errors import InputError
from ..files import atomic_write_bytes  # noqa: F401  (re-exported: the commands write through it)

err_console = Console(stderr=True, highlight=False)
out_console = Console(highlight=False)

STATE = {"debug": False}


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
        err_console.print(f"[yellow]warning:[/] {message}", soft_wrap=True)


def show_progress(quiet: bool) -> bool:
    """Bars only on a terminal and never with --quiet."""
    return not quiet and err_console.is_terminal


@contextmanager
def progress_bar(description: str, total: float, quiet: bool):
    """A rich progress bar on stderr (or nothing); yields update(done, text)."""
    if not show_progress(quiet):
        yield lambda done, text="": None
        return
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                  TimeElapsedColumn(), TimeRemainingColumn(), console=err_console,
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
