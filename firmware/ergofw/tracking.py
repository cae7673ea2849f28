"""Time-indexed trajectory tracking for the differential-drive (unicycle) robot.

Pieces, each usable alone (the simulator drives the same ones):
- `reference(reader, t_ms)`: the plan's pose and feedforward (speed, turn) at plan time t_ms,
  integrating exactly the command the plan holds from the record in force.
- `track(pose, ref, gains)`: the nonlinear tracking law of De Luca, Oriolo & Samson (1998),
  with e = R(-theta) (p_d - p), e3 = theta_d - theta:
      v = v_d cos e3 + k1 e1
      w = w_d + k2 v_d sinc(e3) e2 + k3 e3,  k1 = k3 = 2 zeta sqrt(w_d^2 + b v_d^2), k2 = b,
  b = (bandwidth / v_ref)^2, so that at the reference speed the error dynamics have natural
  frequency `bandwidth_rad_s` and damping `damping`. V = b/2 (e1^2 + e2^2) + e3^2/2 decreases for
  any positive k1, k3, so k1, k3 get a floor that keeps correcting when the reference is slow.
- `saturate(v, w, ...)`: scales (v, w) together so that neither wheel exceeds its limit, which
  keeps the curvature w / v of the commanded arc.
- `PoseEstimator`: dead reckoning of the applied commands between fixes; a localization fix
  stamped `age_ms + latency_ms` in the past is predicted forward to now through the recorded
  command history before it is blended in.
- `PlanClock`: the plan time. It runs with the wall clock; when the robot is behind (after a
  bump or a fault) it runs faster, at most 1 + max_catchup and never beyond what the wheel limit
  allows, and it holds while the robot is far from the reference, so the robot goes back to
  where it left the pattern and rejoins it instead of cutting across to where the schedule is.
"""
import math
from array import array

from ergofw import planfile


def wrap_angle(a):
    """a in (-pi, pi]."""
    if -math.pi < a <= math.pi:
        return a  # already there (the usual case: no float temporaries)
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def integrate(x, y, th, v, w, dt_s):
    """Exact unicycle step: the pose after driving speed v, turn rate w for dt_s.

    The chord has length v dt sinc(w dt / 2) along th + w dt / 2. For |w dt| < 1e-3 that form
    is used: the arc form (v/w)(sin th2 - sin th) cancels catastrophically in float32, the
    device's float (5.6 mm off at w = 2e-6 rad/s over 0.2 s at 75 mm/s). There sinc = 1 - h^2/6
    + ... differs from 1 by under 4.2e-8 (below float32's resolution), so the chord is v dt.
    The heading is wrapped only when it leaves (-pi, pi] (fewer float temporaries per call).
    """
    a = w * dt_s
    th2 = th + a
    if -1e-3 < a < 1e-3:
        d = v * dt_s
        m = th + 0.5 * a
        x += d * math.cos(m)
        y += d * math.sin(m)
    else:
        r = v / w
        x += r * (math.sin(th2) - math.sin(th))
        y -= r * (math.cos(th2) - math.cos(th))
    if th2 > math.pi or th2 <= -math.pi:
        th2 = wrap_angle(th2)
    return x, y, th2


def tool_point(x, y, th, offset_x_mm, offset_y_mm):
    """World position of the tool at offset (forward, left) in the robot frame."""
    c = math.cos(th)
    s = math.sin(th)
    return x + offset_x_mm * c - offset_y_mm * s, y + offset_x_mm * s + offset_y_mm * c


def wheel_speeds(v, w, wheel_base_mm):
    """(left, right) wheel speeds in mm/s."""
    h = 0.5 * wheel_base_mm * w
    return v - h, v + h


def body_speeds(v_left, v_right, wheel_base_mm):
    """(v, w) from wheel speeds."""
    return 0.5 * (v_left + v_right), (v_right - v_left) / wheel_base_mm


def saturate(v, w, wheel_base_mm, max_wheel_mm_s):
    """(v, w) scaled by one factor so both wheels are within +-max_wheel_mm_s (curvature kept)."""
    vl, vr = wheel_speeds(v, w, wheel_base_mm)
    m = max(abs(vl), abs(vr))
    if m <= max_wheel_mm_s or m == 0.0:
        return v, w
    s = max_wheel_mm_s / m
    return v * s, w * s


class Gains:
    """Tracking gains from a bandwidth (rad/s) and a damping ratio at a reference speed."""

    def __init__(self, bandwidth_rad_s, damping, v_ref_mm_s, min_gain_fraction=0.3):
        self.bandwidth_rad_s = bandwidth_rad_s
        self.damping = damping
        self.b = (bandwidth_rad_s / v_ref_mm_s) ** 2
        self.k_min = 2.0 * damping * bandwidth_rad_s * min_gain_fraction
        self._two_damping = 2.0 * damping

    def k13(self, v_d, w_d):
        k = self._two_damping * math.sqrt(w_d * w_d + self.b * v_d * v_d)
        return k if k > self.k_min else self.k_min


def errors(pose, ref):
    """(e1 along, e2 lateral, e3 heading) of reference ref in the robot frame of pose."""
    x, y, th = pose[0], pose[1], pose[2]
    dx = ref[0] - x
    dy = ref[1] - y
    c = math.cos(th)
    s = math.sin(th)
    return c * dx + s * dy, c * dy - s * dx, wrap_angle(ref[2] - th)


def track(pose, ref, gains):
    """(v, w) from the tracking law for pose (x, y, th) and ref (x, y, th, v_d, w_d)."""
    e1, e2, e3 = errors(pose, ref)
    v_d = ref[3]
    w_d = ref[4]
    k = gains.k13(v_d, w_d)
    sinc = math.sin(e3) / e3 if abs(e3) > 1e-6 else 1.0
    v = v_d * math.cos(e3) + k * e1
    w = w_d + gains.b * v_d * sinc * e2 + k * e3
    return v, w


def go_to(pose, target_xy, speed_mm_s, turn_gain, pos_gain):
    """(v, w) that drives towards a point: turn to face it, move while roughly facing it."""
    dx = target_xy[0] - pose[0]
    dy = target_xy[1] - pose[1]
    d = math.sqrt(dx * dx + dy * dy)
    err = wrap_angle(math.atan2(dy, dx) - pose[2])
    v = min(speed_mm_s, pos_gain * d) * max(0.0, math.cos(err))
    return v, turn_gain * err


def reference(reader, t_ms):
    """(x, y, th, v_d, w_d, flags, index) of the plan at plan time t_ms (clamped to its ends)."""
    i = reader.index_at(t_ms)
    r = reader.record(i)
    dt_s = (t_ms - r[planfile.R_T_MS]) * 0.001
    if dt_s < 0.0 or i == len(reader) - 1 and dt_s * 1000.0 >= reader.step_ms:
        # before the start or after the end: hold the record's pose, no feedforward
        return r[1], r[2], r[3], 0.0, 0.0, 0, i
    x, y, th = integrate(r[1], r[2], r[3], r[4], r[5], dt_s)
    return x, y, th, r[4], r[5], r[6], i


class PlanClock:
    """Plan time in ms that catches up a bounded amount and waits for the robot when it is far.

    `update(schedule_ms, error_mm, dt_ms, ff_speed, ff_turn)` advances the plan time over the
    dt_ms that just passed (schedule_ms: run time now) and returns the rate it used.
    """

    def __init__(self, max_catchup=0.5, catchup_time_ms=2000, slow_mm=10.0, hold_mm=25.0,
                 wheel_base_mm=60.0, max_wheel_mm_s=100.0):
        self.t_ms = 0.0
        self.max_catchup = max_catchup
        self.catchup_time_ms = catchup_time_ms
        self.slow_mm = slow_mm
        self.hold_mm = hold_mm
        self.wheel_base_mm = wheel_base_mm
        self.max_wheel_mm_s = max_wheel_mm_s
        self.rate = 1.0
        self.capped = False

    def reset(self, t_ms=0.0):
        self.t_ms = float(t_ms)
        self.rate = 1.0

    def lag_ms(self, schedule_ms):
        return schedule_ms - self.t_ms

    def update(self, schedule_ms, error_mm, dt_ms, ff_speed=0.0, ff_turn=0.0, max_rate=None):
        """max_rate: a cap on the rate (time scaling while the wheels saturate); self.capped says
        whether it bit."""
        lag = schedule_ms - self.t_ms
        if 0.0 < lag <= dt_ms and error_mm <= self.slow_mm and error_mm < self.hold_mm and (
                max_rate is None or max_rate >= 1.0 + self.max_catchup):
            # the usual step: the clock catches up within it at any rate it may take (>= 1, not
            # capped, not slowed), so it lands on the schedule; what the full rule below gives,
            # without its dozen float temporaries (each a heap object on the device)
            self.capped = False
            self.rate = lag / dt_ms
            self.t_ms = schedule_ms
            return self.rate
        rate = 1.0
        if lag > 0.0:
            rate = 1.0 + min(self.max_catchup, lag / self.catchup_time_ms)
            vl, vr = wheel_speeds(ff_speed, ff_turn, self.wheel_base_mm)
            m = max(abs(vl), abs(vr))
            if m > 0.0:
                rate = max(1.0, min(rate, self.max_wheel_mm_s / m))
        elif lag < 0.0:
            rate = 0.0  # ahead of the schedule (never happens unless the schedule jumps back)
        self.capped = max_rate is not None and rate > max_rate
        if self.capped:
            rate = max_rate
        if error_mm >= self.hold_mm:
            rate = 0.0
        elif error_mm > self.slow_mm:
            rate *= (self.hold_mm - error_mm) / (self.hold_mm - self.slow_mm)
        t = self.t_ms + rate * dt_ms
        if lag >= 0.0 and t > schedule_ms:
            t = schedule_ms  # caught up: never run ahead of the schedule
            rate = (t - self.t_ms) / dt_ms if dt_ms > 0 else 1.0
        self.rate = rate
        self.t_ms = t
        return rate


class PoseEstimator:
    """Dead reckoning plus latency-compensated localization fixes."""

    def __init__(self, latency_ms=0, fix_gain=1.0, history=64):
        self.x = 0.0
        self.y = 0.0
        self.th = 0.0
        self.t_ms = None  # ticks of the last propagation
        self.latency_ms = latency_ms
        self.fix_gain = fix_gain
        self.last_fix_ms = None
        self.fixes = 0
        self._v = 0.0
        self._w = 0.0
        self._n = history
        self._ht = array("i", [0] * history)  # ticks when each command began (wrapping)
        self._hv = array("f", [0.0] * history)
        self._hw = array("f", [0.0] * history)
        self._head = 0
        self._count = 0

    def pose(self):
        return self.x, self.y, self.th

    def reset(self, x, y, th, now_ms):
        self.x, self.y, self.th = x, y, wrap_angle(th)
        self.t_ms = now_ms
        self._count = 0
        self.set_command(now_ms, 0.0, 0.0)

    def propagate(self, now_ms, ticks_diff):
        """Dead-reckon the command in force up to now_ms."""
        if self.t_ms is None:
            self.t_ms = now_ms
            return
        dt = ticks_diff(now_ms, self.t_ms)
        if dt > 0:
            self.x, self.y, self.th = integrate(self.x, self.y, self.th, self._v, self._w, dt * 0.001)
            self.t_ms = now_ms

    def set_command(self, now_ms, v, w):
        """The (v, w) actually applied from now_ms on (after saturation; 0 when stopped)."""
        self._v = v
        self._w = w
        self._ht[self._head] = now_ms
        self._hv[self._head] = v
        self._hw[self._head] = w
        self._head = (self._head + 1) % self._n
        if self._count < self._n:
            self._count += 1

    def fix(self, now_ms, x, y, th, age_ms, ticks_diff):
        """Blend in a fix of where the robot was age_ms (+ the configured latency) before now_ms."""
        back = age_ms + self.latency_ms
        self.propagate(now_ms, ticks_diff)
        px, py, pth = self._predict(x, y, th, now_ms, back, ticks_diff)
        g = self.fix_gain
        self.x += g * (px - self.x)
        self.y += g * (py - self.y)
        self.th = wrap_angle(self.th + g * wrap_angle(pth - self.th))
        self.last_fix_ms = now_ms
        self.fixes += 1

    def _predict(self, x, y, th, now_ms, back_ms, ticks_diff):
        # walk the command history from the newest back to the fix time, then replay forward
        if back_ms <= 0 or self._count == 0:
            return x, y, th
        k = self._count
        idx = (self._head - 1) % self._n
        j = 0
        while j < k - 1 and ticks_diff(now_ms, self._ht[idx]) < back_ms:
            idx = (idx - 1) % self._n
            j += 1
        # idx: the command in force at the fix time (or the oldest held)
        t = back_ms  # ms before now, of the current point
        while True:
            nxt = (idx + 1) % self._n
            if nxt == self._head:
                seg_end = 0
            else:
                seg_end = ticks_diff(now_ms, self._ht[nxt])
                if seg_end < 0:
                    seg_end = 0
            if t > seg_end:
                x, y, th = integrate(x, y, th, self._hv[idx], self._hw[idx], (t - seg_end) * 0.001)
                t = seg_end
            if nxt == self._head:
                break
            idx = nxt
        return x, y, th
