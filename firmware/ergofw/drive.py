"""From the body command to the wheels: slip integral, time scaling, saturation, slew, motor model.

The executive chooses a body command (speed mm/s, turn rad/s) each control period; `Drive.command`
turns it into the wheel commands to apply (wheel gains, saturation with the curvature kept, the slew
limit) and dead-reckons what the wheels will do over the period with the motor model, which is what
the pose estimator integrates. Time scaling caps the plan clock's rate while a wheel saturates (the
path is kept, its time lags and is caught up later). No allocation beyond the float temporaries:
the results are attributes (`cmd_l`, `cmd_r`, `v`, `w`).
"""
from ergofw import tracking
from ergofw import motor as motor_mod


class Drive:
    """cfg: the robot's config. gains: the tracking law's tracking.Gains. motor: the executive's
    motor.MotorModel (its state is the modelled wheels)."""

    def __init__(self, cfg, gains, motor):
        self.cfg = cfg
        self.gains = gains
        self.motor = motor
        self.control_ms = 1000 // cfg.control_hz
        # the slew limit's step: how far a command may be from the modelled wheel speed (constant)
        self._slew_step = motor.command_step(cfg.max_accel_mm_s2 * self.control_ms * 0.001, self.control_ms)
        self.cmd_l = 0.0        # wheel commands of the last step (mm/s)
        self.cmd_r = 0.0
        self.v = 0.0            # what the wheels will do over it, as body speeds (mm/s, rad/s)
        self.w = 0.0
        self.rate_cap = 2.0     # time scaling: the plan clock's rate cap while the wheels saturate
        self._int_v = 0.0       # slip integrals (speed mm/s, turn rad/s)
        self._int_w = 0.0

    def reset(self):
        """A run begins or ends: wheels (as modelled) still, no cap, no integral."""
        self.motor.reset()
        self.cmd_l = self.cmd_r = 0.0
        self.rate_cap = 2.0
        self._int_v = self._int_w = 0.0

    def reset_integral(self):
        """The tracking law lets go (a rejoin): the slip integrals start again from zero."""
        self._int_v = self._int_w = 0.0

    def slip_integral(self, pose, ref, v, w, dt):
        """Integral action against slip: the tracking law's own corrections (k e1 on the speed,
        b v_d e2 + k e3 on the turn) integrated at slip_integral_rad_s and added, each bounded to
        what a 10 % slip needs, so the steady lag that a constant slip leaves goes to zero."""
        e1, e2, e3 = tracking.errors(pose, ref)
        k = self.gains.k13(ref[3], ref[4])
        ki = self.cfg.slip_integral_rad_s * dt * 0.001
        lim_v = 0.1 * self.cfg.max_wheel_mm_s
        lim_w = 2.0 * lim_v / self.cfg.wheel_base_mm
        iv = self._int_v + ki * k * e1
        iw = self._int_w + ki * (self.gains.b * ref[3] * e2 + k * e3)
        self._int_v = lim_v if iv > lim_v else (-lim_v if iv < -lim_v else iv)
        self._int_w = lim_w if iw > lim_w else (-lim_w if iw < -lim_w else iw)
        return v + self._int_v, w + self._int_w

    def command(self, v, w, scale_rate, dt, stop):
        """The body command (v mm/s, w rad/s) to wheel commands (`cmd_l`, `cmd_r`), and the body
        speeds the modelled wheels will give over the control period (`v`, `w`). scale_rate: the
        plan clock's rate when the tracking law chose the command (time scaling), else None. stop: a
        bump arrived during this step, or a fault: the wheels stop at once."""
        cfg = self.cfg
        gl, gr = cfg.wheel_gain
        unit_gains = gl == 1.0 and gr == 1.0
        vl, vr = tracking.wheel_speeds(v, w, cfg.wheel_base_mm)
        if scale_rate is not None:
            self._time_scale(vl, vr, scale_rate, dt)
        if not unit_gains:  # ground speeds -> wheel commands
            vl = vl / gl
            vr = vr / gr
        m = abs(vl) if abs(vl) > abs(vr) else abs(vr)
        if m > cfg.max_wheel_mm_s:  # saturate: both scaled by one factor (curvature kept)
            m = cfg.max_wheel_mm_s / m
            vl *= m
            vr *= m
        if stop:
            vl = vr = 0.0
        elif cfg.slew_limit and cfg.max_accel_mm_s2 > 0.0:
            # the wheels (as modelled) change by at most a_max dt over the step
            a = self._slew_step
            vl = motor_mod.slew(self.motor.left, vl, a)
            vr = motor_mod.slew(self.motor.right, vr, a)
        self.cmd_l = vl
        self.cmd_r = vr
        ml, mr = self.motor.advance(vl, vr, self.control_ms)  # what the wheels will do: dead-reckoned
        if not unit_gains:
            ml *= gl
            mr *= gr
        self.v, self.w = tracking.body_speeds(ml, mr, cfg.wheel_base_mm)

    def _time_scale(self, vl, vr, rate, dt):
        """Time scaling: when the command (wheel speeds vl, vr) saturates a wheel, cap the plan
        clock's rate for the next step at the share of it the wheels can deliver; the cap relaxes
        within 250 ms once they no longer saturate."""
        m = abs(vl) if abs(vl) > abs(vr) else abs(vr)
        lim = self.cfg.max_wheel_mm_s
        if m > lim:
            self.rate_cap = rate * lim / m
        elif self.rate_cap < 2.0:
            self.rate_cap += dt / 250.0
