"""Simulation conditions: how far the digital twin's world is from the plan's ideal.

Defaults are the paper's set-up: an overhead camera tracking the robots at 30 Hz with about 50 ms
from exposure to the robot and half a millimetre of noise, small DC gear motors (60 ms lag), a few
per cent wheel slip on a steel sheet and a tool tip that lands within a few hundredths of a
millimetre of where it was aimed. A `--conditions` file (YAML or JSON) is a mapping of any of these
fields; `firmware` is a mapping of `ergofw.config` settings applied to every robot, on top of the
robot's /config.json as `ergoplan robot-config` writes it from the plan (robot id and robot model: those
it may not set) and of the twin's localization latency and seed.

Contact modes (what happens when two bodies touch):
- `protocol`: the bump switches fire and the firmware's own bump handling reacts (by default: stop,
  a short back-off and a random wait, then rejoin the plan where the common schedule is; the
  paper's random heading in the half plane facing away with `firmware: {escape_from: 1}`).
- `reflect`: the firmware's manoeuvre with the random draws replaced by deterministic ones (the
  mirror reflection of the heading about the contact normal, half the wait window: an
  elastic-like response, robots that meet symmetrically leave symmetrically and in step), to
  isolate the effect of the de-correlation itself.
- `elastic`: plain elastic bounces: the switches are not wired to the firmware; bodies exchange
  the normal component of their velocity (restitution `restitution`), the kick decays with the
  wheels' grip (`kick_decay_ms`), and the firmware keeps tracking as if nothing happened.
- `ghost`: bodies pass through each other (the plan as if robots had no size).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import yaml

from .. import safeyaml
from ..errors import InputError

CONTACT_MODES = ("protocol", "reflect", "elastic", "ghost")


@dataclass(frozen=True)
class Conditions:
    """One simulated world. Units are in the names; every field has the paper's default."""

    camera_rate_hz: float = 30.0          # localization fixes per second
    camera_latency_ms: float = 50.0       # exposure to FIX arriving at the robot
    camera_jitter_ms: float = 5.0         # uniform +- spread of that latency, per frame
    position_noise_mm: float = 0.5        # std of each coordinate of a fix
    heading_noise_deg: float = 0.5        # std of a fix's heading
    motor_lag_ms: float = 60.0            # first-order time constant of each wheel's speed
    wheel_slip: float = 0.02              # mean fraction of wheel speed lost to slip (varies per wheel)
    slip_time_ms: float = 1000.0          # correlation time of the slip's variation
    tool_jitter_mm: float = 0.05          # std of each coordinate of a dimple about the tool point
    tool_latency_ms: float = 0.0          # command to impact of the tool (a cam tool's lead); 0: at once
    placement_error_mm: float = 0.0       # std of each robot's start position about the plan's
    contact: str = "protocol"             # protocol | reflect | elastic | ghost (see the module docstring)
    bump_arc_deg: float = 55.0            # a switch closes for contacts within this angle of its direction
    restitution: float = 1.0              # elastic mode: 1 = perfectly elastic
    kick_decay_ms: float = 300.0          # elastic mode: how fast a bounce's velocity dies out
    physics_ms: int = 5                   # plant and contact step (divides the control period)
    start_delay_ms: int = 500             # camera running before START's common instant
    max_overrun: float = 1.0              # stop a run at (1 + this) x the plan's duration + 10 s
    firmware: dict = field(default_factory=dict)  # ergofw.config overrides for every robot

    @property
    def heading_noise_rad(self) -> float:
        return math.radians(self.heading_noise_deg)

    def to_dict(self) -> dict:
        return asdict(self)

    def replace(self, **changes) -> "Conditions":
        return conditions_from_dict({**self.to_dict(), **changes}, "conditions")


NOISELESS = dict(camera_latency_ms=0.0, camera_jitter_ms=0.0, position_noise_mm=0.0, heading_noise_deg=0.0,
                 motor_lag_ms=0.0, wheel_slip=0.0, tool_jitter_mm=0.0, placement_error_mm=0.0)


def noiseless(**changes) -> Conditions:
    """The ideal world: exact localization, instant motors, no slip, no jitter (bodies still collide)."""
    return conditions_from_dict({**NOISELESS, **changes}, "conditions")


_NON_NEGATIVE = ("camera_latency_ms", "camera_jitter_ms", "position_noise_mm", "heading_noise_deg", "motor_lag_ms",
                 "tool_jitter_mm", "tool_latency_ms", "placement_error_mm", "max_overrun")
_POSITIVE = ("camera_rate_hz", "slip_time_ms", "kick_decay_ms")


def conditions_from_dict(data, source: str = "conditions") -> Conditions:
    """Validated Conditions from a mapping; InputError listing every problem (`source: field: what`)."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping of condition fields, found {type(data).__name__}")
    known = {f.name: f for f in fields(Conditions)}
    defaults = Conditions()
    problems, values = [], {}
    for key, value in data.items():
        if key not in known:
            problems.append(f"{source}: unknown field {key!r} (allowed: {', '.join(known)})")
            continue
        default = getattr(defaults, key)
        if isinstance(default, dict):
            if not isinstance(value, dict):
                problems.append(f"{source}: {key}: expected a mapping of firmware settings, found {value!r}")
                continue
        elif isinstance(default, str):
            if value not in CONTACT_MODES:
                problems.append(f"{source}: {key}: expected one of {', '.join(CONTACT_MODES)}, found {value!r}")
                continue
        elif isinstance(default, int) and not isinstance(default, bool):
            if not isinstance(value, int) or isinstance(value, bool):
                problems.append(f"{source}: {key}: expected an integer, found {value!r}")
                continue
        elif not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            problems.append(f"{source}: {key}: expected a number, found {value!r}")
            continue
        values[key] = float(value) if isinstance(default, float) else value
    merged = {**asdict(defaults), **values}
    for key in _NON_NEGATIVE:
        if key in values and merged[key] < 0:
            problems.append(f"{source}: {key}: must be >= 0, found {merged[key]!r}")
    for key in _POSITIVE:
        if key in values and merged[key] <= 0:
            problems.append(f"{source}: {key}: must be > 0, found {merged[key]!r}")
    if "wheel_slip" in values and not 0 <= merged["wheel_slip"] < 0.5:
        problems.append(f"{source}: wheel_slip: must be in [0, 0.5), found {merged['wheel_slip']!r}")
    if "restitution" in values and not 0 <= merged["restitution"] <= 1:
        problems.append(f"{source}: restitution: must be in [0, 1], found {merged['restitution']!r}")
    if "bump_arc_deg" in values and not 0 < merged["bump_arc_deg"] <= 180:
        problems.append(f"{source}: bump_arc_deg: must be in (0, 180], found {merged['bump_arc_deg']!r}")
    if "physics_ms" in values and not 1 <= merged["physics_ms"] <= 20:
        problems.append(f"{source}: physics_ms: must be 1..20, found {merged['physics_ms']!r}")
    if "start_delay_ms" in values and merged["start_delay_ms"] < 0:
        problems.append(f"{source}: start_delay_ms: must be >= 0, found {merged['start_delay_ms']!r}")
    if "firmware" in values:
        problems += _firmware_problems(values["firmware"], source)
    if problems:
        raise InputError(problems[0], problems)
    return Conditions(**merged)


# settings the simulator derives from the plan; a conditions file may not contradict the plan's body
_DERIVED = ("robot_id", "body_diameter_mm", "wheel_base_mm", "max_wheel_mm_s", "max_accel_mm_s2", "tool_offset_mm",
            "dimple_rate_hz")


def _firmware_problems(settings: dict, source: str) -> list[str]:
    from ergofw import config

    problems = [f"{source}: firmware: {key}: set from the plan, not by the conditions"
                for key in settings if key in _DERIVED]
    try:
        config.Config({k: v for k, v in settings.items() if k not in _DERIVED})
    except config.ConfigError as exc:
        problems += [f"{source}: firmware: {part}" for part in str(exc).split("; ")]
    return problems


def load_conditions(path: Path | None) -> Conditions:
    """Conditions from a YAML or JSON file (defaults when path is None)."""
    if path is None:
        return Conditions()
    path = Path(path)
    try:
        raw = path.read_bytes()
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the conditions file: {exc}") from None
    if (large := safeyaml.too_large(len(raw))) is not None:
        raise InputError(f"{path}: {large}")
    try:
        data = json.loads(text) if path.suffix.lower() == ".json" else safeyaml.load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{path}: not valid {'JSON' if path.suffix.lower() == '.json' else 'YAML'}: {first}") from None
    if data is None:
        data = {}
    bad = safeyaml.nonfinite_paths(data)
    if bad:
        problems = [f"{path}: {safeyaml.dotted(p)}: expected a finite number" for p in bad]
        raise InputError(problems[0], problems)
    return conditions_from_dict(data, str(path))
