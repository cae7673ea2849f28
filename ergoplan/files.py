"""Writing files so that an interrupt never leaves half of one."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside the target, then rename: never a half-written file."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def schema_text(name: str) -> str:
    """A JSON Schema shipped with the package. From a source checkout (pyproject.toml beside the
    package) its own schemas/ folder: an editable install maps `ergoplan.schemas` to the checkout it
    was installed from, which need not be the one imported."""
    checkout = Path(__file__).resolve().parent.parent
    if (checkout / "pyproject.toml").is_file() and (checkout / "schemas" / name).is_file():
        return (checkout / "schemas" / name).read_text()
    from importlib import resources

    return resources.files("ergoplan.schemas").joinpath(name).read_text()
