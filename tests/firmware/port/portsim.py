"""MicroPython-side test helpers (run under the unix port): actuators, a plant, a run loop."""
from ergofw import tracking


class Actuators:
    def __init__(self):
        self.left = 0.0
        self.right = 0.0
        self.fired = 0
        self.stops = 0
        self.tool = 0
        self.steps = 0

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

    # main.control_task's hardware interface
    def service(self, now_ms):
        self.steps += 1

    def set_led(self, on):
        pass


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


def run(exe, plant, act, start_ms, duration_ms, period_ms=20, fix_every_ms=100, bumps_at=(), settle_ms=0):
    """Step exe and plant; a fix of the true pose every fix_every_ms; bumps_at: (ms, switch).
    Returns (end ms, max and mean tracking error while tracking after settle_ms); keeps no
    per-step list (a long list of floats fragments the heap)."""
    now = start_ms
    end = start_ms + duration_ms
    err_max = 0.0
    err_sum = 0.0
    n = 0
    while now < end:
        if fix_every_ms and (now - start_ms) % fix_every_ms == 0:
            exe.on_fix(now, plant.x, plant.y, plant.th, 0)
        for t, switch in bumps_at:
            if t == now:
                exe.bumps.hit(switch)
        exe.step(now)
        plant.step(act.left, act.right, period_ms)
        if exe.ref is not None and exe.mode == 1 and now - start_ms >= settle_ms:
            dx = exe.ref[0] - plant.x
            dy = exe.ref[1] - plant.y
            e = (dx * dx + dy * dy) ** 0.5
            if e > err_max:
                err_max = e
            err_sum += e
            n += 1
        now += period_ms
        if exe.state == 4:
            break
    return now, err_max, err_sum / n if n else 0.0


class CamIndex:
    """The cam and its index sensor on hardware.Hardware's pins (the strict machine fake): the mark
    passes the sensor latency_ms after the cam motor turns on (an edge into the pin's interrupt),
    unless the cam has jammed (after jam_after revolutions; None: never). `edges`: the tick of each."""

    def __init__(self, hw, latency_ms, jam_after=None):
        self.hw = hw
        self.latency_ms = latency_ms
        self.jam_after = jam_after
        self.active = 0 if hw.cfg.cam_index_active_low else 1
        self.edges = []
        self.starts = 0
        self._on_since = None

    def motor_on(self):
        m = self.hw.cam_motor
        if m.pwm is not None:
            return m.pwm.duty_u16() > 0
        return m.pin.value() == m._on_level

    def poll(self, now_ms):
        if not self.motor_on():
            self._on_since = None
            return
        if self._on_since is None:
            self._on_since = now_ms
            self.starts += 1
        if self.jam_after is not None and len(self.edges) >= self.jam_after:
            return
        if now_ms - self._on_since >= self.latency_ms:
            self.edges.append(now_ms)
            self.hw.cam_index.drive(self.active)      # the mark at the sensor: the tool strikes
            self.hw.cam_index.drive(1 - self.active)
            self._on_since = None

    async def run(self, ticks_ms, sleep_ms):
        """Poll every ms (sleep_ms(1): an awaitable) against the clock ticks_ms."""
        while True:
            self.poll(ticks_ms())
            await sleep_ms(1)
