"""The simulated robot: the body the firmware drives, its motors and wheels, its tool and switches.

The firmware (`ergofw.executive.Executive`) talks to it through the same actuator interface the
hardware module offers (`set_wheels`, `stop_wheels`, `fire_tool`, `tool_off`); the simulator reads
the commanded wheel speeds and moves the body:

    wheel speed   w_i' = (u_i - w_i) / tau          first-order motor lag, u_i clipped to the wheel limit
    ground speed  g_i = w_i (1 - s_i(t))             slip s_i: mean `wheel_slip`, an Ornstein-Uhlenbeck
                                                     variation per wheel (std half the mean)
    body          exact unicycle arc of (v, w) = ((g_l + g_r)/2, (g_r - g_l)/L), plus any contact kick

A dimple lands at the true tool point plus Gaussian jitter.
"""

from __future__ import annotations

import hashlib
import io
import math

import numpy as np

from ergofw import bump, planfile, tool, tracking


class Actuators:
    """What the executive commands; the body reads it. Records every tool firing (ms)."""

    def __init__(self, max_wheel_mm_s: float):
        self.max_wheel_mm_s = max_wheel_mm_s
        self.left = 0.0
        self.right = 0.0
        self.fired: list[int] = []

    def set_wheels(self, left: float, right: float) -> None:
        m = self.max_wheel_mm_s
        self.left = min(m, max(-m, left))
        self.right = min(m, max(-m, right))

    def stop_wheels(self) -> None:
        self.left = 0.0
        self.right = 0.0

    def fire_tool(self, now_ms: int) -> None:
        self.fired.append(now_ms)

    def tool_off(self) -> None:
        pass


class CamActuators(Actuators):
    """A cam tool behind the actuators: the firmware's `tool.CamTool` on a fake cam motor and index
    pin. The index edge (the impact) comes latency_ms after the motor starts, or never once the cam
    jams (after `jam_after` dimples, if given): the driver's timeout then reports the jam."""

    def __init__(self, max_wheel_mm_s: float, latency_ms: float, timeout_ms: int, jam_after: int | None = None):
        super().__init__(max_wheel_mm_s)
        self.latency_ms = latency_ms
        self.jam_after = jam_after
        self.cam = tool.CamTool(self._motor_on, self._motor_off, timeout_ms)
        self._now = 0
        self._on_since: int | None = None

    def _motor_on(self) -> None:
        self._on_since = self._now

    def _motor_off(self) -> None:
        self._on_since = None

    def fire_tool(self, now_ms: int) -> None:
        self._now = now_ms
        if self.cam.fire(now_ms):
            self.fired.append(now_ms)

    def physics(self, now_ms: int) -> None:
        """The index pin, sampled on the physics grid."""
        if self._on_since is None:
            return
        if self.jam_after is not None and self.cam.impacts >= self.jam_after:
            return
        if now_ms >= self._on_since + self.latency_ms:
            self.cam.index_edge(now_ms)


class MemoryStore:
    """The part of `ergofw.store.PlanStore` the executive uses, over one armed plan in memory."""

    def __init__(self, data: bytes, robot_id: int):
        self.data = bytes(data)
        self.robot_id = robot_id

    def has_plan(self) -> bool:
        return True

    def open_armed(self):
        return planfile.PlanReader(io.BytesIO(self.data), self.robot_id)

    def armed_sha256(self) -> bytes:
        return hashlib.sha256(self.data).digest()

    def armed_plan_id(self) -> str:
        return hashlib.sha256(self.data).hexdigest()[:16]


class Body:
    """The true state of one robot: pose of the wheel-axle centre, wheel speeds, slip, contact kick."""

    def __init__(self, x: float, y: float, th: float, wheel_base_mm: float, radius_mm: float,
                 tool_offset_mm, motor_lag_ms: float, wheel_slip: float, slip_time_ms: float,
                 rng: np.random.Generator):
        self.x, self.y, self.th = float(x), float(y), float(th)
        self.wheel_base_mm = wheel_base_mm
        self.radius_mm = radius_mm
        self.tool_offset_mm = (float(tool_offset_mm[0]), float(tool_offset_mm[1]))
        self.motor_lag_ms = motor_lag_ms
        self.wheel_slip = wheel_slip
        self.slip_time_ms = slip_time_ms
        self.rng = rng
        self.wl = 0.0
        self.wr = 0.0
        self.slip = [wheel_slip, wheel_slip]
        self.kick = [0.0, 0.0]        # world-frame velocity from contacts (mm/s)
        self.pressed = 0              # bump switches closed now (bit mask)
        self.v = 0.0                  # ground speeds of the last step
        self.w = 0.0

    def tool_point(self) -> tuple[float, float]:
        return tracking.tool_point(self.x, self.y, self.th, *self.tool_offset_mm)

    def velocity(self) -> tuple[float, float]:
        """World-frame velocity of the centre (wheels and kick)."""
        return self.v * math.cos(self.th) + self.kick[0], self.v * math.sin(self.th) + self.kick[1]

    def step(self, left_cmd: float, right_cmd: float, dt_ms: float, kick_decay_ms: float) -> None:
        dt = dt_ms * 0.001
        if self.motor_lag_ms > 0:
            a = 1.0 - math.exp(-dt_ms / self.motor_lag_ms)
            self.wl += (left_cmd - self.wl) * a
            self.wr += (right_cmd - self.wr) * a
        else:
            self.wl, self.wr = left_cmd, right_cmd
        if self.wheel_slip > 0:
            # OU process about the mean slip; std half the mean; clipped at no slip
            a = math.exp(-dt_ms / self.slip_time_ms)
            sd = 0.5 * self.wheel_slip * math.sqrt(1.0 - a * a)
            for i in (0, 1):
                self.slip[i] = self.wheel_slip + (self.slip[i] - self.wheel_slip) * a + sd * self.rng.standard_normal()
            gl = self.wl * (1.0 - max(0.0, self.slip[0]))
            gr = self.wr * (1.0 - max(0.0, self.slip[1]))
        else:
            gl, gr = self.wl, self.wr
        self.v, self.w = tracking.body_speeds(gl, gr, self.wheel_base_mm)
        self.x, self.y, self.th = tracking.integrate(self.x, self.y, self.th, self.v, self.w, dt)
        if self.kick[0] or self.kick[1]:
            self.x += self.kick[0] * dt
            self.y += self.kick[1] * dt
            decay = math.exp(-dt_ms / kick_decay_ms)
            self.kick[0] *= decay
            self.kick[1] *= decay
            if abs(self.kick[0]) + abs(self.kick[1]) < 1e-3:
                self.kick = [0.0, 0.0]


class ReflectRecovery(bump.Recovery):
    """The firmware's manoeuvre (back off, turn, escape, wait, rejoin) with the random draws replaced
    by deterministic ones: the heading by the mirror image of the current heading about the contact
    normal, u' = u - 2 (u . n) n (for a contact dead ahead, straight back), the wait by half its
    window. Robots meeting symmetrically leave symmetrically, at the same time."""

    def start(self, contact_robot_rad, heading_rad, attempt=1):
        heading = super().start(contact_robot_rad, heading_rad, attempt)   # the firmware's phases and counters
        c = self.contact
        ux, uy = math.cos(heading_rad), math.sin(heading_rad)
        dot = ux * math.cos(c) + uy * math.sin(c)
        rx, ry = ux - 2.0 * dot * math.cos(c), uy - 2.0 * dot * math.sin(c)
        self.heading = math.atan2(ry, rx)
        self.wait_ms = self.wait_window_ms(attempt) // 2
        del heading
        return self.heading
