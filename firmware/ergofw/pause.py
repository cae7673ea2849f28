"""PAUSE, RESUME and ABORT of a run: the one module of the firmware's run that knows PAUSED and ABORTED.

Mixed into executive.Executive (`PauseCommands`), whose state, actuators, estimator, run log and
event log these commands act on: a pause holds the plan clock with wheels and tool off and saves
the log (halted: flash may be written); a resume moves the run's start by the time paused, so the
plan clock does not catch up over it; an abort ends the run for good.
"""
from ergofw import clock
from ergofw import log as log_mod
from ergofw import protocol


class PauseCommands:
    """The executive's pause, resume and abort (its `_paused_from` state and `_paused_at` ms are
    set by pause)."""

    def pause(self, now_ms):
        """Wheels and tool off, the plan clock held, the robot stays put; 0 or protocol.E_STATE."""
        self.refusal = ""
        if self.state == protocol.S_PAUSED:
            return 0
        if self.state != protocol.S_RUNNING and self.state != protocol.S_WAITING:
            self.refusal = "not running: nothing to pause"
            return protocol.E_STATE
        self.act.stop_wheels()
        self.act.tool_off()
        self.estimator.set_command(now_ms, 0.0, 0.0)
        self._paused_from = self.state
        self._paused_at = now_ms
        self.state = protocol.S_PAUSED
        self._event(log_mod.EV_PAUSE)
        self.runlog.save()  # halted: flash may be written (a long pause is a battery swap)
        return 0

    def resume(self, now_ms):
        """Go on from the plan time the pause held: the run's start moves by the time paused, so the
        plan clock does not catch up over it; 0 or protocol.E_STATE."""
        self.refusal = ""
        if self.state == protocol.S_RUNNING or self.state == protocol.S_WAITING:
            return 0
        if self.state != protocol.S_PAUSED:
            self.refusal = "not paused"
            return protocol.E_STATE
        held = self.ticks_diff(now_ms, self._paused_at)
        if held < 0:
            held = 0
        self.start_at = clock.ticks_add(self.start_at, held)
        self._last_step = now_ms
        self.state = self._paused_from
        self._event(log_mod.EV_RESUME, min(held // 100, 32767))
        return 0

    def abort(self, now_ms):
        """End a run (running, waiting or paused) for good: state ABORTED. Always 0."""
        self.refusal = ""
        self.act.stop_wheels()
        self.act.tool_off()
        if self.busy():
            self._event(log_mod.EV_ABORT)
            self._close_log()
            self.mode = log_mod.MODE_IDLE
            self.state = protocol.S_ABORTED
        self.estimator.set_command(now_ms, 0.0, 0.0)
        return 0
