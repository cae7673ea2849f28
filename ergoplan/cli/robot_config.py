"""`ergoplan robot-config PLAN`: each robot's /config.json from the plan (the robot model it must run with).

One robot (`--robot-id N -o robot-N.json`) or every robot of the plan (`-o FOLDER`, written as
FOLDER/robot-<id>.json). Copy the file to the robot as /config.json (`mpremote cp robot-1.json :config.json`).
Files are written atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import InputError
from . import common
from . import options as opt
from .common import atomic_write_bytes, output_folder, output_path, print_json
from .main import app

FILE_NAME = "robot-{id}.json"


@app.command("robot-config")
def robot_config(plan: opt.PlanFolder,
                 output: Annotated[Path, opt.output("The JSON file (with --robot-id), else a folder for all robots.")],
                 robot_id: int = typer.Option(None, "--robot-id", help="Only this robot (then -o is a file)."),
                 base: Path = typer.Option(None, "--base",
                                           help="A config.json of site settings (pins, link, Wi-Fi) to start from."),
                 key_file: Annotated[Path, opt.key_file("The fleet key file: written as fleet_key, so the robot "
                                                        "takes state changes only from hosts holding it.")] = None,
                 json_output: opt.Json = False, quiet: opt.Quiet = False) -> None:
    """Write the robot config(s) that match the plan's robot model: the robot refuses the plan otherwise."""
    from ..link import fleet
    from ..plan import read_manifest, robot_model
    from ..robot_config import config_json, load_base, robot_settings

    manifest = read_manifest(plan)
    base_settings = load_base(base)
    if key_file is not None:
        base_settings["fleet_key"] = fleet.load_key_file(key_file).hex()
    ids = sorted(int(e["id"]) for e in manifest["robots"])
    if robot_id is not None:
        if output.is_dir():
            raise InputError(f"{output}: is a folder; with --robot-id, -o names the file")
        targets = {robot_id: output_path(output)}
    else:
        folder = output_folder(output)
        targets = {rid: folder / FILE_NAME.format(id=rid) for rid in ids}
    documents = {rid: robot_settings(manifest, rid, base_settings) for rid in targets}
    for rid, path in targets.items():
        atomic_write_bytes(path, config_json(documents[rid]))
    from ergofw import contract

    model_hash = contract.model_hash(robot_model(manifest))
    if json_output:
        print_json({"command": "robot-config", "plan": str(plan), "plan_id": manifest["plan_id"],
                    "config_hash": f"{model_hash:08x}",
                    "robots": [{"robot": rid, "file": str(path), "settings": _redacted(documents[rid])}
                               for rid, path in targets.items()]})
    elif not quiet:
        for rid, path in targets.items():
            common.err_console.print(f"robot {rid}: {path} (config hash {model_hash:08x})", markup=False)


def _redacted(settings: dict) -> dict:
    """The settings to print: the fleet key is a secret, so only whether one is set."""
    if settings.get("fleet_key"):
        return {**settings, "fleet_key": "(set)"}
    return settings
