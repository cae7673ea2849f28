"""A robot's /config.json from the plan: the one source of the robot model a robot runs with.

`robot_settings(manifest, robot_id)` is what `ergoplan robot-config` writes and what the simulator
builds each robot's `ergofw.config.Config` from: the robot id and the robot model of
`ergofw.contract.MODEL_FIELDS` (body, wheels, tool offset, dimple rate), the values the plan's binaries
carry and the robot checks before it arms a plan. Site settings (pins, link, Wi-Fi) can come from a
base file; the plan's model wins over it only where they agree, a base that contradicts the plan is an
error.
"""

from __future__ import annotations

import json
from pathlib import Path

from ergofw import config as fw_config
from ergofw import contract

from .errors import InputError
from .manifest import Manifest
from .plan import robot_model


def robot_settings(manifest: Manifest, robot_id: int, base: dict | None = None) -> dict:
    """The /config.json object of robot robot_id: base's settings, then the id and the plan's model."""
    ids = manifest.robot_ids
    if robot_id not in ids:
        raise InputError(f"--robot-id {robot_id}: not in the plan (it has robots {', '.join(map(str, ids))})")
    model = robot_model(manifest)
    plan_part: dict = {"robot_id": int(robot_id)}
    for (_name, key, index), value in zip(contract.MODEL_FIELDS, model):
        if index < 0:
            plan_part[key] = value
        else:
            plan_part.setdefault(key, [0.0, 0.0])[index] = value
    settings = dict(base or {})
    for key, value in plan_part.items():
        if key in settings and key != "robot_id" and _differs(settings[key], value):
            raise InputError(f"base config: {key} is {settings[key]!r}, the plan's robot has {value!r}")
    settings.update(plan_part)
    try:
        fw_config.Config(settings)
    except fw_config.ConfigError as exc:
        raise InputError(f"base config: {exc}") from None
    return settings


def _differs(a, b) -> bool:
    if isinstance(b, list):
        return not isinstance(a, list) or len(a) != len(b) or any(_differs(x, y) for x, y in zip(a, b))
    try:
        return round(float(a) / contract.MODEL_QUANTUM) != round(float(b) / contract.MODEL_QUANTUM)
    except (TypeError, ValueError):
        return True


def load_base(path: Path | None) -> dict:
    """A base config.json (site settings: pins, link, Wi-Fi), or {}."""
    if path is None:
        return {}
    try:
        document = json.loads(Path(path).read_text())
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise InputError(f"{path}: not valid JSON: {exc}") from None
    if not isinstance(document, dict):
        raise InputError(f"{path}: expected a JSON object of firmware settings")
    return document


def config_json(settings: dict) -> bytes:
    """The file's bytes: sorted keys, stable for the same plan."""
    return (json.dumps(settings, indent=2, sort_keys=True) + "\n").encode()
