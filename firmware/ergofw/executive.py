"""The run: plan, estimator, tracker, dimpler, bump recovery and faults stepped together.

Pure logic (no `machine`): main.py steps it from the control task with the hardware's clock and
actuators, the simulator steps it with a simulated clock and plant. One `step(now_ms)` per control
period returns the wheel speeds to apply.

Modes while running: TRACK (the tracking law, dimpling allowed), REJOIN (far from the plan: drive
back to where the plan clock holds, tool off), RECOVER (bump de-correlation manoeuvre, tool off),
FAULT (wheels stopped, tool off, until the fault clears). The plan clock stops while the robot is
away and catches up (bounded) afterwards. After a fault the robot rejoins where it stopped; after
a bump, where `bump_rejoin` says (rejoin.py: shift, skip, or the default schedule). More than
`max_bump_retries` bumps without 2 s of tracking in between latch the jam fault (F_JAMMED).
Every log entry carries the plan clock as well as the run time.

No flash in the control path: START reads the plan's records into RAM, and the run is logged to
a RAM buffer written to flash only while the robot is halted (runlog.py).
`guarded_step` contains any exception of a step: wheels and tool off, F_INTERNAL latched (HELLO
reports FAULT) until the next START, and the caller (the control task) carries on.
PAUSE, RESUME and ABORT come from pause.py (`PauseCommands`, mixed in).
"""
import math

from ergofw import contract
from ergofw import protocol
from ergofw import region as region_mod
from ergofw import rejoin as rejoin_mod
from ergofw import tracking
from ergofw import toolpoint as toolpoint_mod
from ergofw import dimpler as dimpler_mod
from ergofw import drive as drive_mod
from ergofw import bump
from ergofw import faults as faults_mod
from ergofw import log as log_mod
from ergofw import runlog as runlog_mod
from ergofw import clock
from ergofw import motor as motor_mod
from ergofw import pause as pause_mod

REJOIN_FLAG_MS = 2000  # dimples this soon after a rejoin are flagged DIMPLE_REJOINING


class Executive(pause_mod.PauseCommands):
    """actuators: object with set_wheels(left_mm_s, right_mm_s), stop_wheels(), fire_tool(now_ms),
    tool_off(). store: a store.PlanStore. log_dir: folder for run.log (None: no log). `log` is the
    run's log being written (runlog.RunLog.current) or None."""

    def __init__(self, cfg, store, actuators, log_dir=None, ticks_diff=clock.ticks_diff):
        self.cfg = cfg
        self.store = store
        self.act = actuators
        self.log_dir = log_dir
        self.ticks_diff = ticks_diff
        self.gains = tracking.Gains(cfg.bandwidth_rad_s, cfg.damping, cfg.v_ref_mm_s, cfg.min_gain_fraction)
        self.estimator = tracking.PoseEstimator(cfg.loc_latency_ms, cfg.fix_gain)
        self.plan_clock = tracking.PlanClock(cfg.max_catchup, cfg.catchup_time_ms, cfg.hold_slow_mm,
                                             cfg.hold_mm, cfg.wheel_base_mm, cfg.max_wheel_mm_s)
        self.faults = faults_mod.FaultMonitor(cfg.loc_timeout_ms, cfg.track_limit_mm, cfg.fault_retry_ms,
                                              cfg.max_retries, cfg.require_localization)
        self.runlog = runlog_mod.RunLog(cfg, self.faults, log_dir)
        angles = [a * math.pi / 180.0 for a in cfg.bump_angles_deg]
        self.bumps = bump.BumpMonitor(angles, actuators.stop_wheels, cfg.bump_debounce_ms)
        self.rng = bump.robot_rng(cfg.robot_id, cfg.seed)
        self.rejoin = rejoin_mod.Rejoin(cfg, self.rng, self.plan_clock)  # the schedule after bumps
        self.motor = motor_mod.MotorModel(cfg.motor_tau_ms)
        self.drive = drive_mod.Drive(cfg, self.gains, self.motor)  # body command -> wheels
        self.control_ms = self.drive.control_ms
        self.tool = toolpoint_mod.ToolPoint(cfg, self.faults, ticks_diff, self.control_ms)  # dimpling
        self._half_track_limit = 0.5 * cfg.track_limit_mm
        self.recovery = bump.Recovery(self.rng, cfg.backoff_ms, cfg.backoff_mm_s, cfg.escape_ms,
                                      cfg.escape_mm_s, cfg.turn_rad_s, wait_max_ms=cfg.wait_max_ms,
                                      wait_doublings=cfg.wait_doublings, escape_from=cfg.escape_from,
                                      backoff_doublings=cfg.backoff_doublings,
                                      backoff_max_ms=cfg.backoff_max_ms)
        self.reader = None
        self.plan_error = ""      # why the armed plan was not loaded ("" if it was, or there is none)
        self.plan_error_code = 0  # its protocol.E_* code
        self.refusal = ""         # why the last START was refused
        self.region = None
        self.dimpler = None
        self.position_trigger = cfg.dimple_trigger != "clock"
        self.cam = None
        self.log = None
        self.state = protocol.S_IDLE
        self.mode = log_mod.MODE_IDLE
        self.start_at = 0
        self.end_ms = 0
        self.run_ms = 0
        self.error_mm = 0.0
        self.ref = None
        self._last_step = None
        self._last_pose_log = 0
        self._rejoin_since = 0
        self._rejoined_at = None
        self._fault_bits_logged = 0
        self.bumps_in_row = 0     # bumps since the robot last tracked its plan for REJOIN_FLAG_MS
        self.last_error = None    # what the last contained exception said
        self.load_plan()

    # --- plan
    def load_plan(self):
        """(Re)open the armed plan and read its records into RAM; state IDLE if there is none, it does
        not read (a records CRC mismatch included: F_PLAN_READ), or it was made for another robot model
        than this robot's config (plan_error says which fields)."""
        self.close_plan()
        self.plan_error = ""
        self.plan_error_code = 0
        self.faults.set(faults_mod.F_NO_PLAN | faults_mod.F_PLAN_READ, False)
        if not self.store.has_plan():
            self.faults.set(faults_mod.F_NO_PLAN)
            self.state = protocol.S_IDLE
            return False
        try:
            self.reader = self.store.open_armed()
            self.reader.load()  # into RAM now (records CRC checked), so START is instant
        except MemoryError:
            pass  # START tries again
        except Exception as e:
            return self._plan_refused("armed plan does not read: %s" % (e,), protocol.E_FORMAT)
        if self.reader is None:  # no RAM to open it: START tries again
            return self._plan_refused("no RAM to open the armed plan", protocol.E_STORAGE)
        cfg = self.cfg
        problem = contract.mismatch(self.reader.model, contract.from_config(cfg))
        if problem is not None:
            return self._plan_refused("armed plan made for another robot: " + problem, protocol.E_MODEL)
        self.region = region_mod.Region(self.reader.rings, cfg.region_margin_mm)
        self.dimpler = dimpler_mod.for_config(cfg, self.reader, self.region, self.act.fire_tool)
        self.position_trigger = cfg.dimple_trigger != "clock"
        # a tool that reports its impacts (tool.CamTool behind the actuators): log each at its index edge
        self.cam = getattr(self.act, "cam", None)
        if self.position_trigger:
            self.dimpler.log_dimples = self.cam is None
        self.tool.attach(self.dimpler, self.cam, self.position_trigger)
        self.end_ms = self.reader.end_ms()
        self.state = protocol.S_ARMED
        return True

    def _plan_refused(self, why, code):
        """The armed plan cannot run: closed, F_PLAN_READ, state IDLE, plan_error says why."""
        self.close_plan()
        self.plan_error = why
        self.plan_error_code = code
        self.faults.set(faults_mod.F_PLAN_READ)
        self.state = protocol.S_IDLE
        return False

    def close_plan(self):
        if self.reader is not None:
            self.reader.stream.close()
            self.reader = None

    def busy(self):
        s = self.state
        return s == protocol.S_RUNNING or s == protocol.S_WAITING or s == protocol.S_PAUSED

    # --- commands
    def fix_age_ms(self, now_ms):
        """ms since the last localization fix arrived, None if none has."""
        if self.estimator.last_fix_ms is None:
            return None
        return self.ticks_diff(now_ms, self.estimator.last_fix_ms)

    def start(self, now_ms, delay_ms):
        """Arm the run to begin delay_ms after now_ms; returns a protocol.E_* code or 0 (`refusal`
        then says why). With require_localization, a fix older than loc_timeout_ms refuses."""
        self.refusal = ""
        if self.busy():
            self.refusal = "already running: send STOP first"
            return protocol.E_STATE
        if self.reader is None and not self.load_plan():
            self.refusal = self.plan_error or "no plan armed"
            return self.plan_error_code or protocol.E_NO_PLAN
        age = self.fix_age_ms(now_ms)
        if self.cfg.require_localization and (age is None or age > self.cfg.loc_timeout_ms):
            if age is None:
                self.refusal = "no localization fix yet (require_localization is on)"
            else:
                self.refusal = ("last localization fix %d ms old, over loc_timeout_ms %d"
                                % (age, self.cfg.loc_timeout_ms))
            return protocol.E_NO_FIX
        if not self.reader.loaded():
            try:
                self.reader.load()
            except MemoryError:
                self.refusal = "no RAM for the plan's records"
                return protocol.E_STORAGE
            except Exception as e:
                self.faults.set(faults_mod.F_PLAN_READ)
                self.close_plan()
                self.state = protocol.S_IDLE
                self.refusal = "armed plan does not read: %s" % (e,)
                return protocol.E_FORMAT
        self.runlog.prepare(self.end_ms, self.position_trigger)
        self.faults.set(faults_mod.F_INTERNAL, False)  # a new START clears the latch
        self.start_at = clock.ticks_add(now_ms, delay_ms) if delay_ms else now_ms
        self.state = protocol.S_WAITING
        return 0

    def stop(self, now_ms):
        """Always works: wheels and tool off, the run ends, the log is closed."""
        self.act.stop_wheels()
        self.act.tool_off()
        if self.busy():
            if self.state == protocol.S_RUNNING:
                self._close_dimples()
            self._event(log_mod.EV_STOP)
        self._close_log()
        self.mode = log_mod.MODE_IDLE
        self.state = protocol.S_ARMED if self.reader is not None else protocol.S_IDLE
        self.estimator.set_command(now_ms, 0.0, 0.0)

    def on_fix(self, now_ms, x_mm, y_mm, heading_rad, age_ms=0):
        """A localization fix of the robot centre as it was age_ms ago."""
        if self.estimator.fixes == 0:
            self.estimator.reset(x_mm, y_mm, heading_rad, now_ms)
            self.estimator.last_fix_ms = now_ms
            self.estimator.fixes = 1
        else:
            self.estimator.fix(now_ms, x_mm, y_mm, heading_rad, age_ms, self.ticks_diff)

    # --- the run
    def _begin_run(self, now_ms):
        self.state = protocol.S_RUNNING
        self.mode = log_mod.MODE_TRACK
        self.plan_clock.reset(0)
        self.faults.reset()
        self.dimpler.reset()
        self.reader.index_at(0)
        self._last_step = now_ms
        self._last_pose_log = -self.cfg.pose_log_ms
        self._rejoined_at = None
        self._fault_bits_logged = 0
        self.bumps_in_row = 0
        self.rejoin.reset()
        self.ref = None
        self.error_mm = 0.0
        self.bumps.take(now_ms)
        self.drive.reset()
        if self.estimator.fixes == 0:
            r = self.reader.record(0)  # no localization yet: assume the planned start pose
            self.estimator.reset(r[1], r[2], r[3], now_ms)
        self.tool.reset()
        self.log = self.runlog.open(self.store.armed_sha256())
        if self.log is not None:
            self.log.plan_ms = 0
        self._event(log_mod.EV_START)

    def step(self, now_ms):
        """One control period: returns (left_mm_s, right_mm_s) (already applied to actuators)."""
        td = self.ticks_diff
        if self.faults.bits & faults_mod.F_INTERNAL:
            self.act.stop_wheels()  # latched until the next START
            self.act.tool_off()
            return 0.0, 0.0
        dt = 0 if self._last_step is None else td(now_ms, self._last_step)
        if dt < 0:
            dt = 0
        elif dt > 200:
            dt = 200  # a stall (flash write, GC) must not make the plan clock jump
        self._last_step = now_ms
        self.estimator.propagate(now_ms, td)
        if self.state == protocol.S_WAITING and td(now_ms, self.start_at) >= 0:
            self._begin_run(now_ms)
            dt = 0
        if self.state != protocol.S_RUNNING:
            self.estimator.set_command(now_ms, 0.0, 0.0)
            self.act.set_wheels(0.0, 0.0)
            return 0.0, 0.0
        cfg = self.cfg
        self.run_ms = td(now_ms, self.start_at)
        pose = self.estimator.pose()
        x, y, th = pose

        contact = self.bumps.take(now_ms)
        if contact is not None:
            self.bumps_in_row += 1
            heading = self.recovery.start(contact, th, self.bumps_in_row)
            self.mode = log_mod.MODE_RECOVER
            self.faults.set(faults_mod.F_BUMP)
            self._event(log_mod.EV_BUMP, int(heading * log_mod.HEADING_SCALE))
            if self.bumps_in_row > cfg.max_bump_retries:
                self.faults.set(faults_mod.F_JAMMED)  # latched until the next START

        if self.mode == log_mod.MODE_TRACK and self.ref is not None:
            # the plan time moves only while tracking: it waits while the robot rejoins
            self.plan_clock.update(self.run_ms - self.rejoin.schedule_offset_ms, self.error_mm, dt, self.ref[3], self.ref[4],
                                   self.drive.rate_cap if cfg.time_scaling else None)
        else:
            self.plan_clock.rate = 0.0
        if self.plan_clock.t_ms >= self.end_ms:
            self._finish(now_ms)
            return 0.0, 0.0
        if self.log is not None:
            self.log.plan_ms = int(self.plan_clock.t_ms)
        ref, err = self._reference(x, y)

        bad = (self.mode == log_mod.MODE_TRACK and err > cfg.track_limit_mm) or (
            self.mode == log_mod.MODE_REJOIN and td(now_ms, self._rejoin_since) > cfg.rejoin_timeout_ms)
        bits = self.faults.update(now_ms, self.estimator.last_fix_ms, bad, td, err < self._half_track_limit)
        self._log_faults(bits)

        v = 0.0
        w = 0.0
        scale_rate = None  # the plan clock's rate when the tracking law chose the command
        if self.faults.stopped():
            self.mode = log_mod.MODE_FAULT  # a recovery in progress is abandoned; rejoin after
            self.recovery.phase = bump.P_IDLE
            self.faults.set(faults_mod.F_BUMP, False)
        else:
            if self.mode == log_mod.MODE_FAULT:
                self._enter_rejoin(now_ms)
            if self.mode == log_mod.MODE_RECOVER:
                v, w = self.recovery.step(dt, th, self.bumps.held != 0)
                if not self.recovery.active():
                    self.faults.set(faults_mod.F_BUMP, False)
                    self._event(log_mod.EV_RECOVERED)
                    self._enter_rejoin(now_ms)
                    skip = self.rejoin.recovered(self.run_ms, self.end_ms, self.bumps_in_row)
                    if skip:
                        self._skipped(skip)
                        if self.plan_clock.t_ms >= self.end_ms:
                            self._finish(now_ms)
                            return 0.0, 0.0
                        ref, err = self._reference(x, y)
            if self.mode == log_mod.MODE_REJOIN:
                if err < cfg.rejoin_done_mm:
                    self.mode = log_mod.MODE_TRACK
                    self._rejoined_at = now_ms
                    if self.rejoin.shift_pending_ms:
                        self._event(log_mod.EV_SHIFT, self.rejoin.shift(self.run_ms) // 100)
                else:
                    v, w = tracking.go_to(pose, ref, cfg.rejoin_speed_mm_s, cfg.rejoin_turn_gain, 2.0)
            if self.mode == log_mod.MODE_TRACK:
                if self._rejoined_at is not None and td(now_ms, self._rejoined_at) >= REJOIN_FLAG_MS:
                    self.bumps_in_row = 0  # back on the plan: the last recovery worked
                if err > cfg.rejoin_mm:
                    self._enter_rejoin(now_ms)
                    v, w = tracking.go_to(pose, ref, cfg.rejoin_speed_mm_s, cfg.rejoin_turn_gain, 2.0)
                else:
                    # while the plan clock catches up (rate > 1) the reference moves faster than planned,
                    # while time scaling holds it back (capped) slower: scale the feedforward with it
                    pc = self.plan_clock
                    rate = pc.rate if pc.rate > 1.0 or pc.capped else 1.0
                    if cfg.motor_tau_ms > 0.0 or cfg.slew_limit:
                        fv, fw = motor_mod.feedforward(self.reader, pc.t_ms, cfg.motor_tau_ms, rate)
                    else:
                        fv, fw = ref[3] * rate, ref[4] * rate
                    rf = (ref[0], ref[1], ref[2], fv, fw)
                    v, w = tracking.track(pose, rf, self.gains)
                    if cfg.slip_integral_rad_s > 0.0:
                        v, w = self.drive.slip_integral(pose, rf, v, w, dt)
                    scale_rate = rate
        d = self.drive
        d.command(v, w, scale_rate, dt, self.bumps.pending or self.faults.stopped())
        vl = d.cmd_l
        vr = d.cmd_r
        v = d.v
        w = d.w
        self.estimator.set_command(now_ms, v, w)
        self.act.set_wheels(vl, vr)

        # dimpling, on the estimated and the planned tool points
        flags = 0
        if self._rejoined_at is not None and td(now_ms, self._rejoined_at) < REJOIN_FLAG_MS:
            flags = log_mod.DIMPLE_REJOINING
        inhibit = self.mode != log_mod.MODE_TRACK or self.faults.stopped() or self.bumps.pending
        self.tool.step(now_ms, self.run_ms, x, y, th, v, w, dt, ref, self.plan_clock, inhibit, flags, self.log)
        if self.log is not None and self.run_ms - self._last_pose_log >= cfg.pose_log_ms:
            self._last_pose_log = self.run_ms
            self.log.pose(self.run_ms, x, y, th, self.mode)
        return vl, vr

    def _enter_rejoin(self, now_ms):
        self.mode = log_mod.MODE_REJOIN
        self.drive.reset_integral()
        self._rejoin_since = now_ms

    def _reference(self, x, y):
        """The plan's reference at the plan clock, and the distance of the centre (x, y) from it."""
        ref = tracking.reference(self.reader, int(self.plan_clock.t_ms))
        self.ref = ref
        ex = ref[0] - x
        ey = ref[1] - y
        err = math.sqrt(ex * ex + ey * ey)
        self.error_mm = err
        return ref, err

    def _skipped(self, skip_ms):
        """The plan clock skipped skip_ms ahead after a bump (rejoin.Rejoin): the part skipped is not
        dimpled (position trigger: its dimples wait on the make-up list); the log records it
        (EV_SKIP). A skip that reaches the plan's end ends the run (nothing left to rejoin)."""
        if self.position_trigger:
            self.dimpler.log = self.log
            self.dimpler.skip_to(self.run_ms, self.plan_clock.t_ms)
        if self.log is not None:
            self.log.plan_ms = int(self.plan_clock.t_ms)
        self._event(log_mod.EV_SKIP, int(skip_ms / 100))

    def _finish(self, now_ms):
        self.act.stop_wheels()
        self.act.tool_off()
        self.estimator.set_command(now_ms, 0.0, 0.0)
        self.drive.reset()
        self.mode = log_mod.MODE_DONE
        self._close_dimples()
        self._event(log_mod.EV_DONE)
        self._close_log()
        self.state = protocol.S_DONE

    def _close_dimples(self):
        """Log the fate of every planned dimple not placed (position trigger). Contained: STOP always
        works, so a plan read that fails here (the fault that stopped the run) leaves those fates
        unlogged and sets F_LOG_LOST."""
        if self.position_trigger and self.dimpler is not None:
            self.dimpler.log = self.log
            try:
                self.dimpler.close(self.run_ms)
            except Exception as e:  # noqa: BLE001 (any: a flash, memory or plan error)
                self.last_error = e
                self.dimpler._target = None
                self.faults.set(faults_mod.F_LOG_LOST)

    def _log_faults(self, bits):
        stop_bits = bits & faults_mod.STOP_MASK
        if stop_bits != self._fault_bits_logged:
            if stop_bits:
                self.act.stop_wheels()
                self.act.tool_off()
                self._event(log_mod.EV_FAULT, stop_bits)
                self.runlog.save()  # halted: the one time in a run that flash may be written
            else:
                self._event(log_mod.EV_FAULT_CLEAR)
            self._fault_bits_logged = stop_bits

    def reported_state(self):
        if self.faults.bits & faults_mod.F_INTERNAL:
            return protocol.S_FAULT
        if self.state == protocol.S_RUNNING and self.faults.stopped():
            return protocol.S_FAULT  # (a paused robot reports PAUSED: its faults are in the bits)
        return self.state

    # --- fault containment
    def guarded_step(self, now_ms):
        """step(now_ms), containing any exception: True if the step was good (feed the watchdog)."""
        try:
            self.step(now_ms)
            return True
        except Exception as e:
            self.internal_fault(e)
            return False

    def internal_fault(self, error):
        """An exception escaped the control step: stop, latch F_INTERNAL, keep what log there is."""
        self.faults.set(faults_mod.F_INTERNAL)
        self.mode = log_mod.MODE_FAULT
        for off in (self.act.stop_wheels, self.act.tool_off):
            try:
                off()
            except Exception:
                pass  # the other one still runs; the next step tries again
        try:
            self.last_error = "%s: %s" % (type(error).__name__, error)
            self._event(log_mod.EV_FAULT, faults_mod.F_INTERNAL)
            self.runlog.save()
        except Exception:
            pass

    # --- log file (runlog.RunLog)
    def log_path(self):
        return self.runlog.path()

    def _close_log(self):
        self.runlog.close()
        self.log = None

    def log_bytes(self):
        """The run's log from RAM (a memoryview) while it is being written or could not be
        saved; None when the file holds it all."""
        return self.runlog.data()

    def flush_log(self):
        """Write the log to flash, unless a run is in progress (flash stalls the control path)."""
        if self.log is not None and not self.busy():
            self.runlog.save()

    def _event(self, code, arg=0):
        if self.log is not None:
            x, y, _th = self.estimator.pose()
            self.log.event(self.run_ms, code, arg, x, y)
