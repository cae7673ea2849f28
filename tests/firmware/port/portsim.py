"""MicroPython-side test helpers (run under the unix port): actuators, a plant, a run loop."""
from ergofw import tracking


class Actuators:
    def __init__(self):
        self.left = 0.0
        self.right = 0.0
        self.fired = 0
        self.stops = 0
        self.tool = 0

    def set_wheels(self, left, right):
        self.left = left
        self.right = right

    def stop_wheels(self):
        self.left = 0.0
        self.right = 0.0
        self.stops += 1

    def fire_tool(self, now_ms):
        self.fired += 1
        self.tool = 1

    def tool_off(self):
        self.tool = 0


class Plant:
    """The true robot: a unicycle driven by the wheel speeds, with per-wheel gain errors."""

    def __init__(self, x, y, th, wheel_base_mm, gain_left=1.0, gain_right=1.0):
        self.x = x
        self.y = y
        self.th = th
        self.L = wheel_base_mm
        self.gl = gain_left
        self.gr = gain_right

    def step(self, left, right, dt_ms):
        v, w = tracking.body_speeds(left * self.gl, right * self.gr, self.L)
        self.x, self.y, self.th = tracking.integrate(self.x, self.y, self.th, v, w, dt_ms * 0.001)


def run(exe, plant, act, start_ms, duration_ms, period_ms=20, fix_every_ms=100, bumps_at=(), on_step=None):
    """Step exe and plant; a fix of the true pose every fix_every_ms; bumps_at: (ms, switch)."""
    now = start_ms
    end = start_ms + duration_ms
    errs = []
    while now < end:
        if fix_every_ms and (now - start_ms) % fix_every_ms == 0:
            exe.on_fix(now, plant.x, plant.y, plant.th, 0)
        for t, switch in bumps_at:
            if t == now:
                exe.bumps.hit(switch)
        exe.step(now)
        if on_step is not None:
            on_step(now)
        plant.step(act.left, act.right, period_ms)
        if exe.ref is not None and exe.mode == 1:
            dx = exe.ref[0] - plant.x
            dy = exe.ref[1] - plant.y
            errs.append((dx * dx + dy * dy) ** 0.5)
        now += period_ms
        if exe.state == 4:
            break
    return now, errs
