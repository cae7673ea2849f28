"""The only module that touches `machine`: motors, tool, bump switches, LED.

Motors: one H-bridge per wheel (DRV8833-style, two PWM inputs per motor, slow decay), speed in
mm/s mapped linearly to duty with `min_duty` added to overcome static friction. Tool
(`tool_driver`): "pulse", a digital output held on for `tool_pulse_ms` per dimple; "cam", the
paper's cam tool: `tool_pin` drives the cam motor (a digital output, or PWM at `cam_motor_duty`)
for one revolution per dimple, ended by the index sensor on `cam_index_pin`, through the driver
the twin runs (`tool.CamTool`, as `self.cam`: the executive logs each impact at the index edge and
latches F_TOOL_JAMMED when a revolution times out). Bump switches: inputs with pull-ups,
falling-edge interrupts into bump.BumpMonitor.hit. The ESP32 port's `Pin.irq` takes only handler,
trigger and wake: its pin interrupts are scheduled (soft), so a stop runs when the VM next runs
(after any flash stall), not within microseconds, and an index edge is stamped then too. A
watchdog (`machine.WDT`) resets the board if the control task stops feeding it.
"""
import machine

from ergofw import clock
from ergofw import tool as tool_mod

DUTY_MAX = 65535


class Motor:
    def __init__(self, pin_a, pin_b, freq_hz, invert=False):
        self.a = machine.PWM(machine.Pin(pin_a, machine.Pin.OUT), freq=freq_hz, duty_u16=0)
        self.b = machine.PWM(machine.Pin(pin_b, machine.Pin.OUT), freq=freq_hz, duty_u16=0)
        self.invert = invert

    def set(self, fraction):
        """fraction in [-1, 1] of full speed; sign is direction."""
        if self.invert:
            fraction = -fraction
        if fraction > 1.0:
            fraction = 1.0
        elif fraction < -1.0:
            fraction = -1.0
        d = int(abs(fraction) * DUTY_MAX)
        if fraction >= 0.0:
            self.b.duty_u16(0)
            self.a.duty_u16(d)
        else:
            self.a.duty_u16(0)
            self.b.duty_u16(d)

    def stop(self):
        """Interrupt-safe: two register writes, no allocation."""
        self.a.duty_u16(0)
        self.b.duty_u16(0)


class CamMotor:
    """The cam motor's switch on one pin: a digital output (duty 1.0), or PWM at that duty
    (`invert` for an active-low driver, so off is the idle level from the start)."""

    def __init__(self, pin_id, active_high, duty, freq_hz):
        self._on_level = 1 if active_high else 0
        self.pin = machine.Pin(pin_id, machine.Pin.OUT, value=1 - self._on_level)  # never glitches on
        self.pwm = None
        if duty < 1.0:
            self._duty_u16 = int(duty * DUTY_MAX)
            self.pwm = machine.PWM(self.pin, freq=freq_hz, duty_u16=0, invert=not active_high)

    def on(self):
        if self.pwm is not None:
            self.pwm.duty_u16(self._duty_u16)
        else:
            self.pin.value(self._on_level)

    def off(self):
        """Interrupt-safe: one register write, no allocation."""
        if self.pwm is not None:
            self.pwm.duty_u16(0)
        else:
            self.pin.value(1 - self._on_level)


class Hardware:
    """Implements the actuator interface the executive expects."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.left = Motor(cfg.motor_left_pins[0], cfg.motor_left_pins[1], cfg.pwm_freq_hz, cfg.motor_invert[0])
        self.right = Motor(cfg.motor_right_pins[0], cfg.motor_right_pins[1], cfg.pwm_freq_hz, cfg.motor_invert[1])
        self._tool_on = 1 if cfg.tool_active_high else 0
        self._tool_off_at = None
        self.cam = None  # the cam tool's driver (tool_driver "cam"), which the executive finds here
        if cfg.tool_driver == "cam":
            self.cam_motor = CamMotor(cfg.tool_pin, cfg.tool_active_high, cfg.cam_motor_duty, cfg.pwm_freq_hz)
            self.tool = self.cam_motor.pin
            self.cam = tool_mod.CamTool(self.cam_motor.on, self.cam_motor.off, cfg.cam_timeout_ms, clock.ticks_diff)
            low = cfg.cam_index_active_low
            self.cam_index = machine.Pin(cfg.cam_index_pin, machine.Pin.IN,
                                         machine.Pin.PULL_UP if low else machine.Pin.PULL_DOWN)
            self.cam_index.irq(handler=self._index_edge,
                               trigger=machine.Pin.IRQ_FALLING if low else machine.Pin.IRQ_RISING)
        else:
            self.tool = machine.Pin(cfg.tool_pin, machine.Pin.OUT, value=1 - self._tool_on)  # never glitches on
        self.bump_pins = [machine.Pin(p, machine.Pin.IN, machine.Pin.PULL_UP) for p in cfg.bump_pins]
        self.led = machine.Pin(cfg.led_pin, machine.Pin.OUT, value=1)  # active low: off
        self.wdt = None
        self.max_wheel = cfg.max_wheel_mm_s
        self.min_duty = cfg.min_duty
        self.stop_wheels = self._stop  # bound once, so the interrupt does not allocate it
        self.battery = None
        if cfg.battery_adc_pin >= 0:
            self.battery = machine.ADC(machine.Pin(cfg.battery_adc_pin))
            self.battery.atten(machine.ADC.ATTN_11DB)  # full range about 0..3.1 V on the ESP32-S3

    def _stop(self):
        self.left.stop()
        self.right.stop()

    def _fraction(self, speed_mm_s):
        if speed_mm_s == 0.0:
            return 0.0
        f = abs(speed_mm_s) / self.max_wheel
        f = self.min_duty + (1.0 - self.min_duty) * f
        return f if speed_mm_s > 0.0 else -f

    def set_wheels(self, left_mm_s, right_mm_s):
        self.left.set(self._fraction(left_mm_s))
        self.right.set(self._fraction(right_mm_s))

    def _index_edge(self, pin):
        """The index pin's interrupt: the cam's mark passed the sensor, the tool struck (no allocation)."""
        self.cam.index_edge(clock.ticks_ms())

    def fire_tool(self, now_ms):
        if self.cam is not None:
            self.cam.fire(now_ms)  # one revolution; refused while one runs or the cam is jammed
            return
        self.tool.value(self._tool_on)
        self._tool_off_at = clock.ticks_add(now_ms, self.cfg.tool_pulse_ms)

    def tool_off(self):
        if self.cam is not None:
            self.cam.halt()
            return
        self.tool.value(1 - self._tool_on)
        self._tool_off_at = None

    def service(self, now_ms):
        """End a tool pulse when due (called every control period; the executive services the cam)."""
        if self._tool_off_at is not None and clock.ticks_diff(now_ms, self._tool_off_at) >= 0:
            self.tool_off()

    def attach_bumps(self, monitor):
        """Falling-edge interrupts into monitor, which reads the pins back to confirm a contact."""
        monitor.attach(self.bump_pressed)
        for i, pin in enumerate(self.bump_pins):
            pin.irq(handler=monitor.handler(i), trigger=machine.Pin.IRQ_FALLING)

    def start_watchdog(self, timeout_ms):
        """Arm the hardware watchdog (it cannot be stopped again); 0: none."""
        if timeout_ms > 0:
            self.wdt = machine.WDT(timeout=timeout_ms)

    def feed_watchdog(self):
        if self.wdt is not None:
            self.wdt.feed()

    def bump_pressed(self, index):
        return self.bump_pins[index].value() == 0

    def set_led(self, on):
        self.led.value(0 if on else 1)

    def reset_cause(self):
        """machine.reset_cause() where the port has it (ESP32: 1 power-on ... 5 soft), else None."""
        cause = getattr(machine, "reset_cause", None)
        return cause() if cause is not None else None

    def battery_mv(self):
        """Battery voltage in mV through the configured divider, None if the board has no battery input."""
        if self.battery is None:
            return None
        return int(self.battery.read_uv() * self.cfg.battery_divider / 1000)
