"""Fault monitor: which conditions stop the robot, and when it may go on.

- F_LOC_LOST: no localization fix for longer than `loc_timeout_ms`; clears with the next fix.
- F_TRACKING: tracking error above `track_limit_mm` while tracking, or a rejoin that takes
  longer than the executive allows; the robot stops for `retry_ms`, then the
  fault clears and the robot tries to rejoin with the tool off (the dimpler's tolerance gate);
  after `max_retries` consecutive trips it latches F_LATCHED until a new START.
- F_BUMP: set by the executive while a bump recovery runs (reported, not a stop).
- F_JAMMED: set by the executive when bump recoveries keep failing (more than `max_bump_retries`
  bumps without tracking the plan in between); latched until a new START.
- F_NO_PLAN / F_PLAN_READ: nothing to run.
- F_INTERNAL: an exception in a control step (a flash or memory error, a bug): wheels and tool
  off at once, latched until a new START; the link keeps serving and HELLO reports FAULT.
- F_LOG_LOST: the as-built log could not be kept whole (its RAM buffer filled, or writing it to
  flash failed, e.g. ENOSPC); reported, not a stop.
- F_TOOL_JAMMED: the cam tool did not reach its index edge within `cam_timeout_ms` (ergofw.tool);
  latched until a new START.
Any of STOP_MASK set: tool off, wheels stopped, state reported in HELLO_REPLY.
"""
try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

F_LOC_LOST = const(1)
F_TRACKING = const(2)
F_BUMP = const(4)
F_NO_PLAN = const(8)
F_PLAN_READ = const(16)
F_LATCHED = const(32)
F_JAMMED = const(64)
F_INTERNAL = const(128)
F_LOG_LOST = const(256)
F_TOOL_JAMMED = const(512)  # the cam tool did not reach its index in time (latched until START)
STOP_MASK = const(1 | 2 | 8 | 16 | 32 | 64 | 128 | 512)

NAMES = ((F_LOC_LOST, "localization lost"), (F_TRACKING, "tracking error"), (F_BUMP, "bump"),
         (F_NO_PLAN, "no plan"), (F_PLAN_READ, "plan read error"), (F_LATCHED, "latched"),
         (F_JAMMED, "jammed"), (F_INTERNAL, "internal error"), (F_LOG_LOST, "log lost"),
         (F_TOOL_JAMMED, "tool jammed"))


def describe(bits):
    return ", ".join([name for bit, name in NAMES if bits & bit]) or "ok"


class FaultMonitor:
    def __init__(self, loc_timeout_ms=500, track_limit_mm=40.0, retry_ms=2000, max_retries=5,
                 require_localization=True):
        self.loc_timeout_ms = loc_timeout_ms
        self.track_limit_mm = track_limit_mm
        self.retry_ms = retry_ms
        self.max_retries = max_retries
        self.require_localization = require_localization
        self.bits = 0
        self.retries = 0
        self._track_since = None
        self.trips = 0

    def reset(self):
        self.bits = 0
        self.retries = 0
        self._track_since = None

    def set(self, bit, on=True):
        if on:
            self.bits |= bit
        else:
            self.bits &= ~bit

    def stopped(self):
        return (self.bits & STOP_MASK) != 0

    def update(self, now_ms, last_fix_ms, tracking_bad, ticks_diff, tracking_good=False):
        """Re-evaluate; returns the fault bits.

        tracking_bad: the executive's verdict this step (error above the limit while tracking,
        or a rejoin that took too long); tracking_good: error well within the limit.
        """
        lost = self.require_localization and (
            last_fix_ms is None or ticks_diff(now_ms, last_fix_ms) > self.loc_timeout_ms)
        if lost and not self.bits & F_LOC_LOST:
            self.trips += 1
        self.set(F_LOC_LOST, lost)
        if self.bits & F_TRACKING:
            if ticks_diff(now_ms, self._track_since) >= self.retry_ms:
                self.set(F_TRACKING, False)  # retry: the tracker rejoins with the tool off
        elif tracking_bad:
            self.retries += 1
            self.trips += 1
            self.set(F_TRACKING, True)
            self._track_since = now_ms
            if self.retries > self.max_retries:
                self.set(F_LATCHED, True)
        elif tracking_good:
            self.retries = 0
        return self.bits
