"""Dimple scheduling: when may the tool fire, and a record of every time it did.

The tool fires at `rate_hz` (scaled by the plan clock's rate, so the dimple spacing along the
path stays as planned while the robot catches up) only while all hold: the plan says tool on,
the tracking error is within `tolerance_mm`, the tool point is inside the safe region, and no
fault or recovery forbids it. Every dimple fired is logged with its time and estimated position.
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
