"""Each control step: the tool point from the estimated pose, and the dimpler (and cam tool) at it.

The position trigger judges the tool point's aim (moved ahead by tool_lead_ms for a tool that
strikes later) against the plan's dimples; the clock trigger fires at its rate while the tool
point is within tolerance of the planned one. A cam tool (tool.CamTool behind the actuators)
reports its impacts: each is logged where the tool point was at its index edge, and a revolution
past cam_timeout_ms latches F_TOOL_JAMMED until START.
"""
import math

from ergofw import faults as faults_mod
from ergofw import planfile
from ergofw import tracking


class ToolPoint:
    """cfg: the robot's config (tool_offset_mm, tool_lead_ms). faults: the executive's
    faults.FaultMonitor. control_ms: the control period. `attach` gives it the armed plan's dimpler
    and the cam tool (None without one)."""

    def __init__(self, cfg, faults, ticks_diff, control_ms):
        self.cfg = cfg
        self.faults = faults
        self.ticks_diff = ticks_diff
        self.control_ms = control_ms
        self.dimpler = None
        self.cam = None
        self.position_trigger = cfg.dimple_trigger != "clock"
        self._cam_plan_ms = 0  # the planned instant of the dimple the cam is striking

    def attach(self, dimpler, cam, position_trigger):
        self.dimpler = dimpler
        self.cam = cam
        self.position_trigger = position_trigger

    def reset(self):
        """A run begins."""
        if self.cam is not None:
            self.cam.reset()
        self._cam_plan_ms = 0

    def step(self, now_ms, run_ms, x, y, th, v, w, dt, ref, plan_clock, inhibit, flags, log):
        """The robot at (x, y, th) moving at (v mm/s, w rad/s) over the coming step (the modelled
        wheels), following ref at plan_clock; inhibit: the tool may not fire; flags: DIMPLE_* bits
        for a clock-triggered dimple; log: the run's log or None."""
        cfg = self.cfg
        ox, oy = cfg.tool_offset_mm
        c = math.cos(th)
        sn = math.sin(th)
        ofx = ox * c - oy * sn  # the tool's offset in the world frame (tracking.tool_point, inlined:
        ofy = ox * sn + oy * c  # the cos and sin serve the tool point's velocity too)
        tx = x + ofx
        ty = y + ofy
        self.dimpler.log = log
        if self.position_trigger:
            # the tool point's velocity over the coming step, from the modelled wheels
            tvx = v * c - w * ofy
            tvy = v * sn + w * ofx
            if cfg.tool_lead_ms:  # a tool that strikes later: judge where it will strike
                lead = cfg.tool_lead_ms * 0.001
                aim = (tx + tvx * lead, ty + tvy * lead)
            else:
                aim = (tx, ty)
            if self.dimpler.update(now_ms, run_ms, plan_clock.t_ms, aim,
                                   (tvx, tvy), dt if dt > self.control_ms else self.control_ms, inhibit):
                self._cam_plan_ms = self.dimpler.fired_plan_ms
            if self.cam is not None:
                self._cam_step(now_ms, run_ms, tx, ty, tvx, tvy, log)
        else:
            rx, ry = tracking.tool_point(ref[0], ref[1], ref[2], ox, oy)
            terr = math.sqrt((tx - rx) ** 2 + (ty - ry) ** 2)
            self.dimpler.update(now_ms, run_ms, dt, bool(ref[5] & planfile.REC_TOOL_ON), terr, (tx, ty),
                                plan_clock.rate, inhibit, flags)
            if self.cam is not None:
                self._cam_watch(now_ms)  # (the clock trigger logs each dimple when it fires)

    def _cam_step(self, now_ms, run_ms, tx, ty, tvx, tvy, log):
        """The cam tool: a jam latches F_TOOL_JAMMED; an impact is logged where the tool point was at
        its index edge (the estimate now, moved back by the time since)."""
        self._cam_watch(now_ms)
        t = self.cam.take_impact()
        if t is not None and log is not None:
            back_ms = self.ticks_diff(now_ms, t)
            back = back_ms * 0.001
            log.dimple(run_ms - back_ms, tx - tvx * back, ty - tvy * back, 0, self._cam_plan_ms)

    def _cam_watch(self, now_ms):
        """A cam revolution past cam_timeout_ms is a jam: F_TOOL_JAMMED, latched until START."""
        self.cam.service(now_ms)
        if self.cam.jammed and not self.faults.bits & faults_mod.F_TOOL_JAMMED:
            self.faults.set(faults_mod.F_TOOL_JAMMED)
