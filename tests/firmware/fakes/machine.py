"""A fake of MicroPython's `machine` for host tests: Pin and PWM that record what is done."""


class Pin:
    IN = 1
    OUT = 2
    PULL_UP = 4
    IRQ_FALLING = 8
    IRQ_RISING = 16
    instances = {}

    def __init__(self, id, mode=None, pull=None, value=None):
        self.id = id
        self.mode = mode
        self.pull = pull
        self._value = 1 if pull == Pin.PULL_UP else 0
        self.handler = None
        self.trigger = None
        Pin.instances[id] = self

    def value(self, v=None):
        if v is None:
            return self._value
        self._value = 1 if v else 0

    def on(self):
        self._value = 1

    def off(self):
        self._value = 0

    def irq(self, handler=None, trigger=None, hard=False):
        self.handler = handler
        self.trigger = trigger

    # test helper: drive an input like a switch would
    def press(self):
        self._value = 0
        if self.handler is not None and self.trigger == Pin.IRQ_FALLING:
            self.handler(self)

    def release(self):
        self._value = 1


class PWM:
    def __init__(self, pin, freq=1000, duty_u16=0):
        self.pin = pin
        self._freq = freq
        self._duty = duty_u16

    def freq(self, f=None):
        if f is None:
            return self._freq
        self._freq = f

    def duty_u16(self, d=None):
        if d is None:
            return self._duty
        self._duty = int(d)

    def deinit(self):
        self._duty = 0


def reset():
    raise SystemExit("machine.reset()")


class ADC:
    ATTN_11DB = 3

    voltage_uv = 1850000  # what the pin reads (a 3.7 V cell through a 1:2 divider)

    def __init__(self, pin):
        self.pin = pin
        self._atten = None

    def atten(self, a):
        self._atten = a

    def read_uv(self):
        return ADC.voltage_uv


PWRON_RESET = 1
WDT_RESET = 3


def reset_cause():
    return WDT_RESET
