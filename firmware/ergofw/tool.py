"""The cam tool: one revolution of a cam motor per dimple, ended by its index sensor.

The tool strikes when the cam's mark passes the index sensor, `tool_lead_ms` (calibrated) after
the command: the dimpler aims at the predicted impact point and the executive logs the impact at
the index edge. A revolution that does not reach the index within `timeout_ms` is a jammed cam:
motor off, `jammed` set (the executive latches faults.F_TOOL_JAMMED until the next START).

Behind the hardware interface: `motor_on()` / `motor_off()` drive the cam motor, `index_edge(now_ms)`
is called from the index pin's interrupt (sets fields only, no allocation), `service(now_ms)` from
the control task, `halt()` when the robot stops its tool. On the board `hardware.Hardware` builds
it on `tool_pin` (the cam motor) and `cam_index_pin` (`tool_driver` "cam"); the simulator and the
host tests drive the same class with a fake motor and index pin.
"""


class CamTool:
    def __init__(self, motor_on, motor_off, timeout_ms=400, ticks_diff=None):
        self._on = motor_on
        self._off = motor_off
        self.timeout_ms = timeout_ms
        if ticks_diff is None:
            def ticks_diff(a, b):
                return a - b
        self._td = ticks_diff
        self.busy = False
        self.jammed = False
        self.started_ms = 0
        self.impact_ms = 0
        self.impacts = 0
        self._new = False

    def fire(self, now_ms):
        """Start one revolution; False (nothing done) while one runs or the cam is jammed."""
        if self.busy or self.jammed:
            return False
        self.busy = True
        self.started_ms = now_ms
        self._on()
        return True

    def index_edge(self, now_ms):
        """Interrupt context: the cam's mark reached the index: the tool has struck."""
        if not self.busy:
            return
        self._off()
        self.busy = False
        self.impact_ms = now_ms
        self.impacts += 1
        self._new = True

    def service(self, now_ms):
        """Control task: a revolution longer than timeout_ms is a jam (motor off)."""
        if self.busy and self._td(now_ms, self.started_ms) > self.timeout_ms:
            self._off()
            self.busy = False
            self.jammed = True

    def halt(self):
        """Tool off (STOP, a fault, the run's end): a revolution in progress is abandoned, motor off;
        a jam stays latched."""
        if self.busy:
            self._off()
        self.busy = False

    def take_impact(self):
        """The time of the impact since the last call, or None."""
        if not self._new:
            return None
        self._new = False
        return self.impact_ms

    def reset(self):
        """A new run: a jam is cleared (the operator freed the cam)."""
        if self.busy:
            self._off()
        self.busy = False
        self.jammed = False
        self._new = False
