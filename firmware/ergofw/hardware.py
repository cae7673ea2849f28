"""The only module that touches `machine`: motors, tool, bump switches, LED.

Motors: one H-bridge per wheel (DRV8833-style, two PWM inputs per motor, slow decay), speed in
mm/s mapped linearly to duty with `min_duty` added to overcome static friction. Tool: a digital
output pulsed for `tool_pulse_ms` per dimple (the cam-flexure driver). Bump switches: inputs
with pull-ups, falling-edge interrupts into bump.BumpMonitor.hit. The ESP32 port's `Pin.irq`
takes only handler, trigger and wake: its pin interrupts are scheduled (soft), so a stop runs
when the VM next runs (after any flash stall), not within microseconds. A watchdog
(`machine.WDT`) resets the board if the control task stops feeding it.
"""
import machine

from ergofw import clock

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


class Hardware:
    """Implements the actuator interface the executive expects."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.left = Motor(cfg.motor_left_pins[0], cfg.motor_left_pins[1], cfg.pwm_freq_hz, cfg.motor_invert[0])
        self.right = Motor(cfg.motor_right_pins[0], cfg.motor_right_pins[1], cfg.pwm_freq_hz, cfg.motor_invert[1])
        self._tool_on = 1 if cfg.tool_active_high else 0
        self.tool = machine.Pin(cfg.tool_pin, machine.Pin.OUT, value=1 - self._tool_on)  # never glitches on
        self._tool_off_at = None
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

    def fire_tool(self, now_ms):
        self.tool.value(self._tool_on)
        self._tool_off_at = clock.ticks_add(now_ms, self.cfg.tool_pulse_ms)

    def tool_off(self):
        self.tool.value(1 - self._tool_on)
        self._tool_off_at = None

    def service(self, now_ms):
        """End a tool pulse when due (called every control period)."""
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
