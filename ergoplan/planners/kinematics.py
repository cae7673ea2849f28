"""The robot model and its motion: a differential drive holding wheel speeds for a step moves on an
exact circular arc, and its tool point rides along at a fixed offset. Every planner (and the horizon
NLP, symbolically) integrates with these functions, so they all agree to the bit on where a robot is.

The arc of a unicycle at speed v and turn rate w held for tau (exact for any w):

    heading' = heading + w tau
    (x', y') = (x, y) + v tau sinc(w tau / 2) (cos, sin)(heading + w tau / 2),   sinc(a) = sin(a) / a

The arc functions take the arithmetic as arguments (`cos`, `sin`, `sinc`), so the same lines serve
numpy arrays, Python floats (the safety checker's short loops) and CasADi symbols (planners/_nlp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# the series of sin(a)/a to a^6 is used for |a| up to this; its error is below the next term, a^8 / 9!:
# 2.8e-6 at 1 rad, 1.2e-8 at the shipped robots' largest half-turn (0.51 rad)
SINC_SERIES_MAX_RAD = 1.0


@dataclass(frozen=True)
class RobotModel:
    """A differential-drive robot: a disc of `diameter_mm` with its tool at `tool_offset_mm`
    (x forward, y left, in the robot frame, from the wheel-axle centre)."""

    wheel_base_mm: float
    max_wheel_speed_mm_s: float
    max_accel_mm_s2: float
    diameter_mm: float
    tool_offset_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        problems = [f"{name} must be positive, got {getattr(self, name)!r}"
                    for name in ("wheel_base_mm", "max_wheel_speed_mm_s", "max_accel_mm_s2",
                                 "diameter_mm") if not getattr(self, name) > 0]
        if len(tuple(self.tool_offset_mm)) != 2:
            problems.append(f"tool_offset_mm must be (x, y), got {self.tool_offset_mm!r}")
        if problems:
            raise ValueError("RobotModel: " + "; ".join(problems))
        object.__setattr__(self, "tool_offset_mm", tuple(float(v) for v in self.tool_offset_mm))

    @property
    def radius_mm(self) -> float:
        return self.diameter_mm / 2.0

    def max_half_turn_rad(self, dt_s: float) -> float:
        """The largest |w dt / 2| of a step at the wheel-speed limit (wheels at +-vmax)."""
        return self.max_wheel_speed_mm_s * dt_s / self.wheel_base_mm


# ----------------------------------------------------------------------------------------------- sinc

def sinc_series(a):
    """sin(a)/a by its Taylor series to a^6: plain arithmetic, so it takes numpy arrays, floats and
    CasADi symbols alike (the NLP's symbolic dynamics use it directly: smooth at a = 0, where sin(a)/a
    is 0/0). Accurate for |a| <= SINC_SERIES_MAX_RAD only."""
    a2 = a * a
    return 1.0 - a2 / 6.0 + a2 * a2 / 120.0 - a2 * a2 * a2 / 5040.0


def sinc(a):
    """sin(a)/a (the unnormalized sinc; 1 at 0) of a float or a numpy array: `sinc_series` where
    |a| <= SINC_SERIES_MAX_RAD (the same numbers as the NLP's dynamics), sin(a)/a beyond."""
    series = sinc_series(a)
    if np.ndim(a) == 0:
        return series if abs(a) <= SINC_SERIES_MAX_RAD else math.sin(a) / a
    far = np.abs(a) > SINC_SERIES_MAX_RAD
    if not far.any():
        return series
    a, series = np.asarray(a, float), np.array(series, dtype=float)
    series[far] = np.sin(a[far]) / a[far]
    return series


# ----------------------------------------------------------------------------------------------- arcs

def unicycle_speeds(left, right, wheel_base_mm: float):
    """Forward speed v (mm/s) and turn rate w (rad/s) of wheel speeds (left, right): any arithmetic."""
    return 0.5 * (left + right), (right - left) / wheel_base_mm


def arc_displacement(heading, v, w, dt_s: float, cos=np.cos, sin=np.sin, sinc=sinc):
    """(dx, dy, dheading) of the exact arc at speed v and turn rate w held for dt_s from `heading`
    (the module docstring's equation), with the given arithmetic."""
    half = 0.5 * w * dt_s
    chord = v * dt_s * sinc(half)
    # heading + half is formed for each of cos and sin: one shared node would change the order in which
    # CasADi's derivatives sum, and so the NLP's last bits
    return chord * cos(heading + half), chord * sin(heading + half), w * dt_s


def tool_xy(x, y, heading, tool_offset_mm: tuple[float, float], cos=np.cos, sin=np.sin):
    """The tool point of a robot at (x, y, heading), with the given arithmetic; the centre itself when
    the tool is at the axle centre."""
    ox, oy = tool_offset_mm
    if ox == 0.0 and oy == 0.0:
        return x, y
    c, s = cos(heading), sin(heading)
    return x + c * ox - s * oy, y + s * ox + c * oy


def step_pose(pose: np.ndarray, wheels: np.ndarray, dt_s: float, wheel_base_mm: float) -> np.ndarray:
    """Exact arc of a differential drive holding wheel speeds (vL, vR) for dt_s.
    pose (..., 3), wheels (..., 2) -> (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    wheels = np.asarray(wheels, dtype=float)
    v, w = unicycle_speeds(wheels[..., 0], wheels[..., 1], wheel_base_mm)
    dx, dy, dth = arc_displacement(pose[..., 2], v, w, dt_s)
    return np.stack([pose[..., 0] + dx, pose[..., 1] + dy, pose[..., 2] + dth], axis=-1)


def step_pose_scalar(x: float, y: float, heading: float, left: float, right: float, dt_s: float,
                     wheel_base_mm: float) -> tuple[float, float, float]:
    """`step_pose` of one pose in Python floats (the same numbers; for a horizon's few steps much
    faster than numpy's small-array calls)."""
    v, w = unicycle_speeds(left, right, wheel_base_mm)
    dx, dy, dth = arc_displacement(heading, v, w, dt_s, math.cos, math.sin)
    return x + dx, y + dy, heading + dth


def tool_point(pose: np.ndarray, tool_offset_mm: tuple[float, float]) -> np.ndarray:
    """Tool points (..., 2) of poses (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    return np.stack(tool_xy(pose[..., 0], pose[..., 1], pose[..., 2], tool_offset_mm), axis=-1)


def body_speeds(wheels: np.ndarray, wheel_base_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward speed and turn rate (...,) of wheel speeds (..., 2)."""
    wheels = np.asarray(wheels, dtype=float)
    return unicycle_speeds(wheels[..., 0], wheels[..., 1], wheel_base_mm)


def tool_arc_length_mm(v, w, dt_s: float, tool_offset_mm: tuple[float, float]):
    """Arc length the tool point travels in one step at speed v and turn rate w: it moves on a circle
    about the instantaneous centre of rotation at speed |(v - w oy, w ox)|."""
    ox, oy = tool_offset_mm
    return dt_s * np.hypot(v - w * oy, w * ox)


def tool_step_length_mm(wheels: np.ndarray, dt_s: float, robot: RobotModel) -> np.ndarray:
    """Arc length the tool point travels in one step under wheel speeds (..., 2)."""
    v, w = body_speeds(wheels, robot.wheel_base_mm)
    return tool_arc_length_mm(v, w, dt_s, robot.tool_offset_mm)


def max_sagitta_mm(robot: RobotModel, dt_s: float, samples: int = 81) -> float:
    """Largest bulge of a one-step arc of the robot centre beyond its chord, over all wheel speeds."""
    vmax = robot.max_wheel_speed_mm_s
    g = np.linspace(-vmax, vmax, samples)
    wl, wr = np.meshgrid(g, g)
    v, w = body_speeds(np.stack([wl, wr], -1), robot.wheel_base_mm)
    theta = np.abs(w) * dt_s
    with np.errstate(divide="ignore", invalid="ignore"):
        radius = np.where(theta > 1e-12, np.abs(v) * dt_s / np.maximum(theta, 1e-12), np.inf)
        sag = np.where(theta > 1e-12, radius * (1 - np.cos(np.minimum(theta, np.pi) / 2)), 0.0)
    return float(np.nanmax(sag))
