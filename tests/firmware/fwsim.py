"""A small host simulation around the firmware's own code, for the tests."""
import io
import math
import random

from ergofw import config, contract, planfile, tracking
from ergofw import executive as executive_mod

SQUARE = [(planfile.RING_EXTERIOR, [(0.0, 0.0), (500.0, 0.0), (500.0, 500.0), (0.0, 500.0)])]


class Actuators:
    """Records the executive's commands; the plant reads wheel speeds from it."""

    def __init__(self):
        self.left = 0.0
        self.right = 0.0
        self.fired = []
        self.stops = 0

    def set_wheels(self, left, right):
        self.left = left
        self.right = right

    def stop_wheels(self):
        self.left = 0.0
        self.right = 0.0
        self.stops += 1

    def fire_tool(self, now_ms):
        self.fired.append(now_ms)

    def tool_off(self):
        pass


class Plant:
    """The true robot: a unicycle driven by the wheel speeds, optionally with a speed error."""

    def __init__(self, x, y, th, wheel_base_mm, wheel_gain=(1.0, 1.0)):
        self.x, self.y, self.th = x, y, th
        self.L = wheel_base_mm
        self.gain = wheel_gain

    def step(self, left, right, dt_ms):
        v, w = tracking.body_speeds(left * self.gain[0], right * self.gain[1], self.L)
        self.x, self.y, self.th = tracking.integrate(self.x, self.y, self.th, v, w, dt_ms * 0.001)


def line_records(n, step_ms, speed, x0=50.0, y0=100.0, th=0.0, tool=True):
    recs = []
    x, y = x0, y0
    for i in range(n):
        recs.append((i * step_ms, x, y, th, speed, 0.0, 1 if tool else 0))
        x, y, _ = tracking.integrate(x, y, th, speed, 0.0, step_ms * 0.001)
    return recs


def arc_records(n, step_ms, speed, turn, x0, y0, th0, tool=True):
    recs = []
    x, y, th = x0, y0, th0
    for i in range(n):
        recs.append((i * step_ms, x, y, th, speed, turn, 1 if tool else 0))
        x, y, th = tracking.integrate(x, y, th, speed, turn, step_ms * 0.001)
    return recs


def wander_records(n, step_ms, seed, x0=250.0, y0=250.0, th0=0.3, max_wheel=80.0, L=60.0):
    """A planner-like plan: smooth random speed and turn, held per step, steered off the walls."""
    rng = random.Random(seed)
    recs = []
    x, y, th = x0, y0, th0
    v, w = 30.0, 0.0
    for i in range(n):
        v = min(50.0, max(10.0, v + rng.uniform(-4, 4)))
        w = max(-1.0, min(1.0, w + rng.uniform(-0.2, 0.2)))
        # steer back to the middle near the walls
        if not (80 < x < 420 and 80 < y < 420):
            want = math.atan2(250 - y, 250 - x)
            w = max(-1.0, min(1.0, 2.0 * tracking.wrap_angle(want - th)))
        v, w = tracking.saturate(v, w, L, max_wheel)
        recs.append((i * step_ms, x, y, th, v, w, 1 if (i // 25) % 3 else 0))
        x, y, th = tracking.integrate(x, y, th, v, w, step_ms * 0.001)
    return recs


def plan_bytes(records, rings=SQUARE, robot_id=1, step_ms=200, model=None):
    """A plan file; its robot model is `model`, by default make_config()'s."""
    if model is None:
        model = contract.from_config(make_config())
    return planfile.encode(robot_id, step_ms, rings, records, model)


class FakeStore:
    """Enough of store.PlanStore for the executive: one plan in memory."""

    def __init__(self, data, robot_id=1):
        self.data = data
        self.robot_id = robot_id

    def has_plan(self):
        return self.data is not None

    def open_armed(self):
        return planfile.PlanReader(io.BytesIO(self.data), self.robot_id)

    def armed_sha256(self):
        import hashlib
        return hashlib.sha256(self.data).digest()

    def armed_plan_id(self):
        return "test"


# the robot these tests' plans are made for (wander_records' L = 60 mm; the firmware's defaults
# before they became the shipped jobs' robot): their tracking and dimpling figures are for it
TEST_ROBOT = {"wheel_base_mm": 60.0, "max_wheel_mm_s": 100.0, "dimple_rate_hz": 2.0}


def make_config(**over):
    # the Plant here has no motor lag: a robot calibrated on it has motor_tau_ms 0; the auth tests give keys
    base = dict(TEST_ROBOT, require_localization=False, motor_tau_ms=0.0, auth="open")
    base.update(over)
    return config.Config(base)


def run(exe, plant, act, duration_ms, period_ms=20, fix_every_ms=None, latency_ms=0, start_ms=1000,
        on_step=None, fix_noise_mm=0.0, rng=None, sender_knows_age=True):
    """Step the executive and the plant; feeds fixes of the true pose latency_ms old if asked
    (sender_knows_age False: the fix says age 0, only the configured latency compensates).

    Returns per-step samples (now, plant x, y, th, exe.ref, exe.mode).
    """
    now = start_ms
    samples = []
    history = []  # (t, x, y, th) of the plant, for delayed fixes
    end = start_ms + duration_ms
    while now < end:
        history.append((now, plant.x, plant.y, plant.th))
        if fix_every_ms and (now - start_ms) % fix_every_ms == 0:
            t_meas = now - latency_ms
            past = [h for h in history if h[0] <= t_meas]
            if past:
                h = past[-1]
                nx = fix_noise_mm * rng.gauss(0, 1) if fix_noise_mm else 0.0
                ny = fix_noise_mm * rng.gauss(0, 1) if fix_noise_mm else 0.0
                age = now - h[0] - exe.cfg.loc_latency_ms if sender_knows_age else 0
                exe.on_fix(now, h[1] + nx, h[2] + ny, h[3], age)
        left, right = exe.step(now)
        if on_step is not None:
            on_step(now, exe, plant, act)
        plant.step(act.left, act.right, period_ms)
        samples.append((now, plant.x, plant.y, plant.th, exe.ref, exe.mode))
        now += period_ms
        if len(history) > 100:
            del history[:50]
    return samples


def new_executive(records, rings=SQUARE, log_dir=None, **cfg_over):
    cfg = make_config(**cfg_over)
    act = Actuators()
    store = FakeStore(plan_bytes(records, rings, cfg.robot_id, model=contract.from_config(cfg)))
    exe = executive_mod.Executive(cfg, store, act, log_dir)
    return exe, act, cfg
