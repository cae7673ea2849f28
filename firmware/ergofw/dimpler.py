"""Dimple scheduling: when may the tool fire, and a record of every time it did.

Two triggers (config `dimple_trigger`):
- "position" (`DimplePlan`, `PositionDimpler`, the default): the plan's dimple points, computed as
  the planner does, each fired where the tool point passes it within tolerance; the ones missed are
  made up later or reported missed with their reason; every planned dimple's fate is logged.
- "clock" (`Dimpler`): the tool fires at `rate_hz` (scaled by the plan clock's rate, so the dimple
  spacing along the path stays as planned while the robot catches up) only while all hold: the plan
  says tool on, the tracking error is within `tolerance_mm`, the tool point is inside the safe
  region, and no fault or recovery forbids it.
Every dimple fired is logged with its time and estimated position.
"""
try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

# reasons a due dimple was withheld (bit set in Dimpler.last_block)
BLOCK_TOOL_OFF = const(1)
BLOCK_TOLERANCE = const(2)
BLOCK_REGION = const(4)
BLOCK_INHIBIT = const(8)


class Dimpler:
    """fire(now_ms) actuates the tool; log (a log.LogWriter or None) records each dimple."""

    def __init__(self, rate_hz, tolerance_mm, region, fire, log=None):
        self.period_ms = 1000.0 / rate_hz
        self.tolerance_mm = tolerance_mm
        self.region = region
        self.fire = fire
        self.log = log
        self.count = 0
        self.withheld = 0
        self.last_block = 0
        self._phase_ms = 0.0  # ms of (rate-scaled) tool-on time since the last dimple

    def reset(self):
        self._phase_ms = 0.0
        self.count = 0
        self.withheld = 0

    def update(self, now_ms, t_ms, dt_ms, tool_on, error_mm, tool_xy, rate=1.0, inhibit=False,
               flags=0):
        """Advance dt_ms of wall time; fire if due and allowed (t_ms: run time logged). True if fired."""
        if not tool_on:
            self._phase_ms = 0.0
            self.last_block = BLOCK_TOOL_OFF
            return False
        self._phase_ms += dt_ms * rate
        if self._phase_ms < self.period_ms:
            return False
        block = 0
        if inhibit:
            block |= BLOCK_INHIBIT
        if error_mm > self.tolerance_mm:
            block |= BLOCK_TOLERANCE
        if not self.region.contains(tool_xy[0], tool_xy[1]):
            block |= BLOCK_REGION
        self.last_block = block
        if block:
            self.withheld += 1
            self._phase_ms = self.period_ms  # stay due, fire as soon as allowed
            return False
        self._phase_ms -= self.period_ms
        if self._phase_ms > self.period_ms:
            self._phase_ms = 0.0  # never fire a burst to make up for lost time
        self.fire(now_ms)
        self.count += 1
        if self.log is not None:
            self.log.dimple(t_ms, tool_xy[0], tool_xy[1], flags)
        return True


# the fate of a planned dimple (log.KIND_FATE flags)
FATE_PLACED = const(1)       # placed on its pass
FATE_MADE_UP = const(2)      # placed later in the run, when the tool passed within tolerance again
MISS_TOLERANCE = const(3)    # the tool never came within tolerance of it
MISS_REGION = const(4)       # the tool point was outside the safe region
MISS_INHIBIT = const(5)      # recovering from a bump, rejoining, or stopped by a fault
MISS_SKIPPED = const(6)      # its part of the plan was skipped after a bump
MISS_INTERVAL = const(7)     # the tool's minimum interval since the last dimple
MISS_OVERFLOW = const(8)     # the make-up list was full
MISS_NOT_REACHED = const(9)  # the run ended (or was stopped) before the plan got there

_BLOCK_FATE = ((BLOCK_INHIBIT, MISS_INHIBIT), (BLOCK_REGION, MISS_REGION), (BLOCK_TOLERANCE, MISS_TOLERANCE))


class DimplePlan:
    """The plan's dimples, computed as the planner does (`ergoplan.planners.base.segment_dimples`):
    instants n / rate_hz (phase fixed at t = 0) from the first record up to the last record's time,
    those at which the record in force has its tool on, each at the tool point on the exact arc of
    the record's held command."""

    def __init__(self, reader, rate_hz, tool_offset_mm):
        from ergofw import tracking
        self._tracking = tracking
        self.reader = reader
        self.rate_hz = rate_hz
        self.ox = tool_offset_mm[0]
        self.oy = tool_offset_mm[1]
        n = len(reader)
        self.t0_ms = reader.record(0)[0] if n else 0
        self.t_end_ms = reader.record(n - 1)[0] if n else 0
        self.first = _ceil(self.t0_ms * 0.001 * rate_hz - 1e-9)
        self.stop = _ceil(self.t_end_ms * 0.001 * rate_hz - 1e-9)  # n < stop

    def t_ms(self, n):
        return n * 1000.0 / self.rate_hz

    def point(self, n):
        """(x, y) of dimple instant n, or None if the plan's tool is off then (no dimple)."""
        if n < self.first or n >= self.stop:
            return None
        t = self.t_ms(n)
        r = self.reader.record(self.reader.index_at(t))
        if not r[6] & 1:
            return None
        x, y, th = self._tracking.integrate(r[1], r[2], r[3], r[4], r[5], (t - r[0]) * 0.001)
        return self._tracking.tool_point(x, y, th, self.ox, self.oy)

    def next_from(self, n):
        """(n', x, y) of the first planned dimple with index >= n, or None."""
        while n < self.stop:
            p = self.point(n)
            if p is not None:
                return n, p[0], p[1]
            n += 1
        return None


def _ceil(v):
    i = int(v)
    return i + 1 if v > i else i


class PositionDimpler:
    """Position-synchronized dimpling, as laser and galvo machines fire on position, not on a clock.

    The next planned dimple becomes the target when the plan clock is within `window` (3/4 of a
    dimple period) of its instant; the tool fires at the control step where the estimated tool
    point passes it (the point is at most half a step's travel ahead, or behind) within
    `tolerance_mm`, at least `min_interval_ms` after the last dimple, inside the safe region and
    while tracking. A target not placed by the end of its window goes to a make-up list (at most
    `slots`): it fires later in the run when the tool passes within tolerance of it again. Every
    planned dimple's fate is logged (log.KIND_FATE): placed, made up, or missed with its reason
    (the make-up list's leftovers when the run ends, the reason each was deferred for).
    """

    def __init__(self, plan, tolerance_mm, min_interval_ms, region, fire, slots=32, log=None):
        from array import array
        self.plan = plan
        self.tolerance_mm = tolerance_mm
        self.min_interval_ms = min_interval_ms
        self.region = region
        self.fire = fire
        self.log = log
        self.period_ms = 1000.0 / plan.rate_hz
        self.window_ms = 0.75 * self.period_ms
        self.slots = slots
        self._mn = array("i", [0] * slots)
        self._mx = array("f", [0.0] * slots)
        self._my = array("f", [0.0] * slots)
        self._mwhy = bytearray(slots)
        self._mclose = array("f", [0.0] * slots)
        self.aim = None
        self.fired_plan_ms = 0   # planned instant of the last dimple fired
        self.log_dimples = True  # False: the executive logs each dimple at its impact (cam tool)
        self.reset()

    def reset(self):
        self.count = 0           # dimples fired
        self.made_up = 0
        self.missed = 0
        self.withheld = 0
        self.last_block = 0
        self.pending = 0         # make-up list length
        self._last_fire = None
        self._set_target(self.plan.next_from(self.plan.first))
        self._block = 0          # why the current target is held (BLOCK_* bits seen)
        self._inhibited = False  # ... and whether firing was inhibited during its window
        self._closest = 1e9

    def _log_fate(self, t_ms, n, fate, err_mm, x, y):
        if fate >= MISS_TOLERANCE:
            self.missed += 1
        if self.log is not None:
            self.log.fate(t_ms, n, fate, err_mm, x, y)

    def _reason(self):
        """Why the current target was not placed: what blocked it when the tool passed within
        tolerance, else an inhibit during its window, else the tolerance."""
        for bit, fate in _BLOCK_FATE:
            if self._block & bit:
                return fate
        if self._block & 16:
            return MISS_INTERVAL
        if self._inhibited:
            return MISS_INHIBIT
        return MISS_TOLERANCE

    def _defer(self, t_ms, reason):
        n, x, y = self._target
        if self.pending >= self.slots:
            self._log_fate(t_ms, n, MISS_OVERFLOW, self._closest, x, y)
        else:
            k = self.pending
            self._mn[k] = n
            self._mx[k] = x
            self._my[k] = y
            self._mwhy[k] = reason
            self._mclose[k] = self._closest
            self.pending += 1
        self._set_target(self.plan.next_from(n + 1))
        self._block = 0
        self._inhibited = False
        self._closest = 1e9

    def skip_to(self, t_ms, plan_ms):
        """The plan clock jumped to plan_ms (after a bump): the dimples before it go to make-up."""
        while self._target is not None and self.plan.t_ms(self._target[0]) < plan_ms:
            self._defer(t_ms, MISS_SKIPPED)

    def _passes(self, px, py, vx, vy, dt_ms, x, y):
        """Distance to (x, y) if the tool point passes it in this step, else -1."""
        dx = x - px
        dy = y - py
        d = (dx * dx + dy * dy) ** 0.5
        if d > self.tolerance_mm:
            return -1.0
        sp = (vx * vx + vy * vy) ** 0.5
        half = 0.5 * sp * dt_ms * 0.001
        if half < 1e-3:
            return d  # standing (nearly) still within tolerance
        along = (dx * vx + dy * vy) / sp
        return d if along <= half else -1.0

    def _set_target(self, tg):
        self._target = tg
        if tg is not None:   # its window, computed once per target (float temporaries cost heap)
            t = self.plan.t_ms(tg[0])
            self._t_open = t - self.window_ms
            self._t_close = t + self.window_ms
            self._t_near = t - self.min_interval_ms

    def update(self, now_ms, t_ms, plan_ms, tool_xy, tool_v, dt_ms, inhibit=False, flags=0):
        """One control step: fire at most one dimple. t_ms: run time (logged); plan_ms: plan clock;
        tool_v: the tool point's velocity (mm/s). True if fired. The safe region is tested only
        when it decides (a dimple passed, or the make-up list is searched)."""
        while self._target is not None and plan_ms > self._t_close:
            self._defer(t_ms, self._reason())
        px = tool_xy[0]
        py = tool_xy[1]
        block = 0
        if inhibit:
            block |= BLOCK_INHIBIT
        if self._last_fire is not None and now_ms - self._last_fire < self.min_interval_ms:
            block |= 16
        tg = self._target
        if tg is not None and plan_ms >= self._t_open:
            dx = tg[1] - px
            dy = tg[2] - py
            dd = (dx * dx + dy * dy) ** 0.5
            if dd < self._closest:
                self._closest = dd
            if inhibit:
                self._inhibited = True
            if dd <= self.tolerance_mm and self._passes(px, py, tool_v[0], tool_v[1], dt_ms, tg[1], tg[2]) >= 0.0:
                if not self.region.contains(px, py):
                    block |= BLOCK_REGION
                if block:
                    self._block |= block
                    self.withheld += 1
                else:
                    self._fired(now_ms, t_ms, tg[0], FATE_PLACED, dd, px, py, tg[1], tg[2], flags)
                    self._set_target(self.plan.next_from(tg[0] + 1))
                    self._block = 0
                    self._closest = 1e9
                    return True
            self.last_block = block
            if plan_ms >= self._t_near:
                return False  # the scheduled dimple is near: it has the tool
        if block or self.pending == 0:
            self.last_block = block
            return False
        for k in range(self.pending):
            d = self._passes(px, py, tool_v[0], tool_v[1], dt_ms, self._mx[k], self._my[k])
            if d >= 0.0:
                if not self.region.contains(px, py):
                    self.last_block = BLOCK_REGION
                    return False
                n = self._mn[k]
                x = self._mx[k]
                y = self._my[k]
                last = self.pending - 1  # unordered list: move the last into the gap
                self._mn[k] = self._mn[last]
                self._mx[k] = self._mx[last]
                self._my[k] = self._my[last]
                self._mwhy[k] = self._mwhy[last]
                self._mclose[k] = self._mclose[last]
                self.pending = last
                self.made_up += 1
                self._fired(now_ms, t_ms, n, FATE_MADE_UP, d, px, py, x, y, flags)
                return True
        return False

    def _fired(self, now_ms, t_ms, n, fate, err_mm, px, py, x, y, flags):
        self.fire(now_ms)
        self._last_fire = now_ms
        self.count += 1
        self.aim = (x, y)
        self.fired_plan_ms = int(self.plan.t_ms(n))
        if self.log is not None and self.log_dimples:
            self.log.dimple(t_ms, px, py, flags, self.fired_plan_ms)
        self._log_fate(t_ms, n, fate, err_mm, px, py)

    def close(self, t_ms):
        """The run is over: every dimple not placed is logged missed, with its reason."""
        for k in range(self.pending):
            self._log_fate(t_ms, self._mn[k], self._mwhy[k], self._mclose[k], self._mx[k], self._my[k])
        self.pending = 0
        while self._target is not None:
            n, x, y = self._target
            self._log_fate(t_ms, n, MISS_NOT_REACHED, self._closest, x, y)
            self._closest = 1e9
            self._target = self.plan.next_from(n + 1)


def for_config(cfg, reader, region, fire):
    """The dimpler cfg.dimple_trigger asks for, on the plan that reader holds (loaded)."""
    if cfg.dimple_trigger == "clock":
        return Dimpler(cfg.dimple_rate_hz, cfg.tolerance_mm, region, fire)
    dplan = DimplePlan(reader, cfg.dimple_rate_hz, cfg.tool_offset_mm)
    return PositionDimpler(dplan, cfg.position_tolerance_mm, cfg.tool_min_interval_ms, region, fire,
                           cfg.makeup_slots)
