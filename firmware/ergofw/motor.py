"""The wheels' motors as the firmware models them, their inversion, and their calibration.

Each wheel's speed follows its command through a first-order lag with time constant tau
(`motor_tau_ms` in the robot config) and reaches the ground scaled by a gain K (1 - slip):

    tau dw/dt + w = u,    ground speed g = K w

- `MotorModel`: the lag stepped with the command held over a control period (exact for a held
  command), giving the mean wheel speed over the period: what the pose estimator dead-reckons.
- `feedforward(reader, t_ms, tau_ms)`: the plan's held commands are steps at every record, which
  no motor with an acceleration limit can follow. The reference wheel speed is their mean over one
  plan step centred at t (a ramp centred on each record boundary whose slope |du| / step is within
  the plan's own acceleration limit, and whose travel equals the plan's at every record midpoint),
  and the command inverts the lag, u = v_d + tau dv_d/dt, evaluated as the time advance
  u(t) = v_d(t + tau): equal to it on every linear piece of v_d, and it never steps, so the slew
  limit at the plan's acceleration limit does not clip it.
- `slew(prev, target, max_step)`: a command moves at most max_step per control step.
- `fit(...)`: tau and each wheel's gain from logged commands and localization fixes.
"""
import math

try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

_R_T_MS = const(0)
_R_SPEED = const(4)
_R_TURN = const(5)


class MotorModel:
    """Both wheels' first-order lag; `advance(ul, ur, dt_ms)` -> mean (left, right) speed over dt_ms."""

    def __init__(self, tau_ms):
        self.tau_ms = tau_ms
        self.left = 0.0
        self.right = 0.0
        self._dt = -1      # the period the factors below are for (the control period: computed once)
        self._e = 0.0
        self._m = 0.0
        self._cs = 1.0     # command_step's factor for it

    def _factors(self, dt_ms):
        if dt_ms != self._dt:
            e = math.exp(-dt_ms / self.tau_ms)
            self._e = e
            self._m = self.tau_ms / dt_ms * (1.0 - e)  # mean of the decaying part over the period
            self._cs = 1.0 / (1.0 - e)
            self._dt = dt_ms

    def reset(self):
        self.left = 0.0
        self.right = 0.0

    def command_step(self, dw_max, dt_ms):
        """How far a command may be from the wheel speed for the wheel to change by at most
        dw_max over dt_ms (dw_max itself without a lag)."""
        if self.tau_ms <= 0.0 or dt_ms <= 0:
            return dw_max
        self._factors(dt_ms)
        return dw_max * self._cs

    def advance(self, ul, ur, dt_ms):
        if self.tau_ms <= 0.0 or dt_ms <= 0:
            self.left, self.right = ul, ur
            return ul, ur
        self._factors(dt_ms)
        dl = self.left - ul
        dr = self.right - ur
        self.left = ul + dl * self._e
        self.right = ur + dr * self._e
        return ul + dl * self._m, ur + dr * self._m


def smoothed_command(reader, t_ms):
    """(speed, turn) of the plan's held commands averaged over one step centred at plan time t_ms
    (zero before the first record and after the last one's step, as `tracking.reference` holds).
    Written for few float temporaries (each is a heap object on the device)."""
    step = reader.step_ms
    a = t_ms - (step >> 1) if not step & 1 else t_ms - 0.5 * step
    n = len(reader)
    if a < 0.0:
        i = -1
        t_next = reader.t_ms(0)
    else:
        i = reader.index_at(a)
        if i + 1 < n:
            t_next = reader.t_ms(i + 1)
        else:
            t_next = reader.t_ms(i) + step
            if a >= t_next:
                return 0.0, 0.0
    wa = (t_next - a) / step  # share of the window held by record i
    if wa > 1.0:
        wa = 1.0
    elif wa < 0.0:
        wa = 0.0
    if i < 0:
        if n == 0:
            return 0.0, 0.0
        r = reader.record(0)
        wb = 1.0 - wa
        return wb * r[_R_SPEED], wb * r[_R_TURN]
    r = reader.record(i)
    if i + 1 >= n:
        return wa * r[_R_SPEED], wa * r[_R_TURN]
    q = reader.record(i + 1)
    v1 = q[_R_SPEED]
    w1 = q[_R_TURN]
    return v1 + wa * (r[_R_SPEED] - v1), w1 + wa * (r[_R_TURN] - w1)


def feedforward(reader, t_ms, tau_ms, rate=1.0):
    """(speed, turn) to command at plan time t_ms so that wheels lagging by tau_ms follow the
    smoothed plan: the smoothed command tau_ms of wall time ahead (plan time runs at rate)."""
    if rate == 1.0:
        return smoothed_command(reader, t_ms + tau_ms)
    v, w = smoothed_command(reader, t_ms + tau_ms * rate)
    return v * rate, w * rate


def slew(prev, target, max_step):
    """target, moved at most max_step from prev (each bound computed once: a float is a heap object)."""
    hi = prev + max_step
    if target > hi:
        return hi
    lo = prev - max_step
    if target < lo:
        return lo
    return target


def lag_response(t_ms, u, tau_ms, times_ms):
    """Travel (mm) of a unit-gain wheel lagging tau_ms behind the command u[k], held from t_ms[k]
    (ms, increasing; the wheel at rest before t_ms[0]), at each of times_ms (increasing)."""
    out = []
    w = 0.0      # wheel speed at the start of the current command
    s = 0.0      # travel at the start of the current command
    k = 0
    n = len(t_ms)
    for t in times_ms:
        while k + 1 < n and t_ms[k + 1] <= t:
            d = t_ms[k + 1] - t_ms[k]
            s, w = _lag_seg(s, w, u[k], d, tau_ms)
            k += 1
        if t < t_ms[0]:
            out.append(0.0)
            continue
        out.append(_lag_seg(s, w, u[k], t - t_ms[k], tau_ms)[0])
    return out


def _lag_seg(s, w, u, d_ms, tau_ms):
    d = d_ms * 0.001
    if tau_ms <= 0.0:
        return s + u * d, u
    tau = tau_ms * 0.001
    e = math.exp(-d / tau)
    return s + u * d + (w - u) * tau * (1.0 - e), u + (w - u) * e


def _solve(a, b):
    """x with a x = b (small dense system, Gaussian elimination with partial pivoting)."""
    n = len(b)
    m = [list(a[i]) + [b[i]] for i in range(n)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        m[c], m[p] = m[p], m[c]
        if m[c][c] == 0.0:
            raise ValueError("singular calibration data: drive both wheels")
        for r in range(c + 1, n):
            f = m[r][c] / m[c][c]
            for k in range(c, n + 1):
                m[r][k] -= f * m[c][k]
    x = [0.0] * n
    for c in range(n - 1, -1, -1):
        x[c] = (m[c][n] - sum(m[c][k] * x[k] for k in range(c + 1, n))) / m[c][c]
    return x


def _fit_gains(cmd_t_ms, ul, ur, fix_t_ms, s, th, wheel_base_mm, tau_ms):
    """Least-squares (K_left, K_right, s0, th0) for one tau and the residual (mm^2)."""
    yl = lag_response(cmd_t_ms, ul, tau_ms, fix_t_ms)
    yr = lag_response(cmd_t_ms, ur, tau_ms, fix_t_ms)
    h = 0.5 * wheel_base_mm  # weight of the heading rows: a wheel's travel per radian
    rows = []
    rhs = []
    for j in range(len(fix_t_ms)):
        rows.append((0.5 * yl[j], 0.5 * yr[j], 1.0, 0.0))   # travel of the centre
        rhs.append(s[j])
        rows.append((-yl[j] / wheel_base_mm * h, yr[j] / wheel_base_mm * h, 0.0, h))  # heading
        rhs.append(th[j] * h)
    ata = [[sum(r[i] * r[k] for r in rows) for k in range(4)] for i in range(4)]
    atb = [sum(rows[j][i] * rhs[j] for j in range(len(rows))) for i in range(4)]
    x = _solve(ata, atb)
    res = 0.0
    for j in range(len(rows)):
        e = rhs[j] - sum(rows[j][i] * x[i] for i in range(4))
        res += e * e
    return x, res


def fit(cmd_t_ms, cmd_left, cmd_right, fix_t_ms, fix_x, fix_y, fix_th, wheel_base_mm,
        tau_max_ms=300.0):
    """(tau_ms, gain_left, gain_right) that best explain the fixes by the logged commands.

    cmd_*: the wheel commands (mm/s) held from cmd_t_ms[k] (ms); fix_*: localization fixes of the
    centre, stamped with the time they were taken (the camera's latency removed). The fixes give the
    centre's travel along its heading (s = sum of each displacement projected on the mean heading
    of its interval) and the unwrapped heading; for each tau the model's travel and heading are
    linear in the two gains (plus an offset each), solved by least squares; tau minimises the
    residual (golden-section search on [0, tau_max_ms] after a coarse scan). Drive a manoeuvre with
    speed steps and turns in both directions (e.g. `calibration_commands`)."""
    s = [0.0]
    th = [fix_th[0]]
    for j in range(1, len(fix_t_ms)):
        d = fix_th[j] - fix_th[j - 1]
        d = math.atan2(math.sin(d), math.cos(d))
        th.append(th[-1] + d)
        mid = 0.5 * (th[-1] + th[-2])
        s.append(s[-1] + (fix_x[j] - fix_x[j - 1]) * math.cos(mid) + (fix_y[j] - fix_y[j - 1]) * math.sin(mid))

    def cost(tau):
        return _fit_gains(cmd_t_ms, cmd_left, cmd_right, fix_t_ms, s, th, wheel_base_mm, tau)[1]

    grid = [tau_max_ms * i / 30.0 for i in range(31)]
    costs = [cost(t) for t in grid]
    b = min(range(len(grid)), key=lambda i: costs[i])
    lo = grid[b - 1] if b > 0 else 0.0
    hi = grid[b + 1] if b < len(grid) - 1 else tau_max_ms
    g = 0.5 * (math.sqrt(5.0) - 1.0)
    c = hi - g * (hi - lo)
    d = lo + g * (hi - lo)
    fc = cost(c)
    fd = cost(d)
    for _ in range(30):
        if fc < fd:
            hi, d, fd = d, c, fc
            c = hi - g * (hi - lo)
            fc = cost(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + g * (hi - lo)
            fd = cost(d)
    tau = 0.5 * (lo + hi)
    x = _fit_gains(cmd_t_ms, cmd_left, cmd_right, fix_t_ms, s, th, wheel_base_mm, tau)[0]
    return tau, x[0], x[1]


def calibration_commands(speed_mm_s=40.0, hold_ms=600):
    """A calibration manoeuvre: (t_ms, left, right) steps forward, turning both ways, back, still."""
    pattern = [(1.0, 1.0), (0.3, 1.0), (1.0, 0.3), (0.0, 0.0), (-1.0, -1.0), (-1.0, 1.0),
               (1.0, -1.0), (0.6, 0.6), (0.0, 0.0)]
    t = []
    left = []
    right = []
    for k, (a, b) in enumerate(pattern):
        t.append(k * hold_ms)
        left.append(a * speed_mm_s)
        right.append(b * speed_mm_s)
    return t, left, right
