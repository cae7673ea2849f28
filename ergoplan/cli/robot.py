"""`ergoplan robot`: one virtual robot on this machine, the firmware's own code serving the link over TCP."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import options as opt
from .main import app


@app.command()
def robot(listen: str = typer.Option("127.0.0.1:3333", "--listen",
                                     help="HOST:PORT to serve on (port 0: any free port, printed on stdout)."),
          robot_id: int = typer.Option(..., "--id", help="The robot id (the plan file it accepts is robot-<id>.bin)."),
          store: Path = typer.Option(..., "--store", help="Folder of its plan store (plan.bin, plan.id, upload.*)."),
          log_dir: Path = typer.Option(None, "--log-dir", help="Folder of its as-built log (default STORE/logs)."),
          config_file: Path = typer.Option(None, "--config", help="A robot config.json (firmware settings), "
                                                                  "e.g. from `ergoplan robot-config`."),
          key_file: Annotated[Path, opt.key_file("The fleet key file (64 hex digits): the robot takes state changes "
                                                 "only from hosts holding it. Without it (and without `fleet_key` "
                                                 "or `\"auth\": \"open\"` in --config) it refuses them all.")] = None,
          self_fix: bool = typer.Option(True, "--self-fix/--no-self-fix",
                                        help="Feed its own localization fixes (--no-self-fix: only FIX messages "
                                             "on the link, e.g. from a camera hub, locate it)."),
          drop_after_bytes: int = typer.Option(None, "--drop-after-bytes", hidden=True,
                                               help="Test: cut the link once after this many bytes received."),
          corrupt_chunk: list[int] = typer.Option(None, "--corrupt-chunk", hidden=True,
                                                  help="Test: damage this CHUNK sequence number once (CRC NAK)."),
          corrupt_stored: list[int] = typer.Option(None, "--corrupt-stored", hidden=True,
                                                   help="Test: store this CHUNK damaged (caught at COMMIT)."),
          pose_out: Path = typer.Option(None, "--pose-out", hidden=True,
                                        help="Test: write the plant's true pose to this JSON file.")) -> None:
    """Run a virtual robot until Ctrl-C: upload, start, stop and fetch-logs work against it as against a real one."""
    from ..link import virtual

    host, port = virtual.parse_listen(listen)
    hooks = virtual.TestHooks(drop_after_bytes, set(corrupt_chunk or ()), set(corrupt_stored or ()), pose_out)
    virtual.run(host, port, robot_id, store, log_dir, config_file, hooks, self_fix=self_fix, key_file=key_file)
