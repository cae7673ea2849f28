"""A strict fake of MicroPython's `machine` for the ESP32 port, for CPython and the unix port.

Keywords are exactly those of the ESP32 port's C argument tables (ports/esp32/machine_pin.c,
machine_pwm.c; extmod/machine_wdt.c with ports/esp32/machine_wdt.c); any other keyword raises
TypeError("extra keyword arguments given"), as py/argcheck.c does on the board. The objects
record what is done to them, and `Pin.drive` plays switch levels into the IRQ handler.
"""


def _check_kw(kw, allowed):
    for k in kw:
        if k not in allowed:
            raise TypeError("extra keyword arguments given")


def _check_positional(args, most):
    if len(args) > most:
        raise TypeError("function takes %d positional arguments but %d were given" % (most, len(args)))


class Pin:
    IN = 1
    OUT = 3
    OPEN_DRAIN = 7
    PULL_UP = 2
    PULL_DOWN = 1
    IRQ_RISING = 1   # GPIO_INTR_POSEDGE
    IRQ_FALLING = 2  # GPIO_INTR_NEGEDGE
    WAKE_LOW = 4
    WAKE_HIGH = 5
    instances = {}

    def __init__(self, id, *args, **kw):
        # Pin(id, mode=None, pull=-1, *, value, drive, hold)
        _check_positional(args, 2)
        _check_kw(kw, ("mode", "pull", "value", "drive", "hold"))
        self.id = id
        self.mode = None
        self.pull = None
        self._value = 0
        self.handler = None
        self.trigger = None
        self.history = []  # every level written, in order (value= at construction included)
        self.init(*args, **kw)
        Pin.instances[id] = self

    def init(self, *args, **kw):
        _check_positional(args, 2)
        _check_kw(kw, ("mode", "pull", "value", "drive", "hold"))
        mode = args[0] if len(args) > 0 else kw.get("mode")
        pull = args[1] if len(args) > 1 else kw.get("pull", -1)
        if mode is not None:
            self.mode = mode
        if pull != -1:
            self.pull = pull
            if pull == Pin.PULL_UP and self.mode == Pin.IN:
                self._value = 1
        if kw.get("value") is not None:
            self._set(kw["value"])

    def _set(self, v):
        self._value = 1 if v else 0
        self.history.append(self._value)

    def value(self, *args):
        _check_positional(args, 1)
        if not args:
            return self._value
        self._set(args[0])

    def __call__(self, *args):
        return self.value(*args)

    def on(self):
        self._set(1)

    def off(self):
        self._set(0)

    def irq(self, *args, **kw):
        """irq(handler=None, trigger=IRQ_FALLING | IRQ_RISING, wake=None): no `hard` on ESP32."""
        _check_positional(args, 3)
        _check_kw(kw, ("handler", "trigger", "wake"))
        names = ("handler", "trigger", "wake")
        got = {"handler": None, "trigger": Pin.IRQ_FALLING | Pin.IRQ_RISING, "wake": None}
        for i in range(len(args)):
            got[names[i]] = args[i]
        for k in kw:
            got[k] = kw[k]
        self.handler = got["handler"]
        self.trigger = got["trigger"]
        return self

    # test helpers: what a switch wired to this input does
    def drive(self, level):
        """Set the input level; run the handler on an edge its trigger selects."""
        old = self._value
        self._value = 1 if level else 0
        if self.handler is None or old == self._value:
            return
        if (self._value == 0 and self.trigger & Pin.IRQ_FALLING) or (
                self._value == 1 and self.trigger & Pin.IRQ_RISING):
            self.handler(self)

    def press(self):
        self.drive(0)

    def release(self):
        self.drive(1)


class PWM:
    """PWM(pin, freq, *, duty, duty_u16, duty_ns, invert, lightsleep) and its methods."""
    _KW = ("freq", "duty", "duty_u16", "duty_ns", "invert", "lightsleep")

    def __init__(self, pin, *args, **kw):
        _check_positional(args, 1)
        self.pin = pin
        self._freq = 5000
        self._duty_u16 = 0
        self.invert = False
        self.init(*args, **kw)

    def init(self, *args, **kw):
        _check_positional(args, 1)
        _check_kw(kw, PWM._KW)
        freq = args[0] if args else kw.get("freq", -1)
        if freq != -1:
            self.freq(freq)
        if "duty" in kw:
            self.duty(kw["duty"])
        if "duty_u16" in kw:
            self.duty_u16(kw["duty_u16"])
        if "duty_ns" in kw:
            self.duty_ns(kw["duty_ns"])
        if "invert" in kw:
            self.invert = bool(kw["invert"])

    def freq(self, *args):
        _check_positional(args, 1)
        if not args:
            return self._freq
        if not 1 <= args[0] <= 40000000:
            raise ValueError("frequency must be from 1Hz to 40MHz")
        self._freq = int(args[0])

    def duty_u16(self, *args):
        _check_positional(args, 1)
        if not args:
            return self._duty_u16
        d = int(args[0])
        if not 0 <= d <= 65535:
            raise ValueError("duty_u16 must be from 0 to 65535")
        self._duty_u16 = d

    def duty(self, *args):
        _check_positional(args, 1)
        if not args:
            return self._duty_u16 >> 6
        self.duty_u16(int(args[0]) << 6)

    def duty_ns(self, *args):
        _check_positional(args, 1)
        if not args:
            return int(self._duty_u16 * 1000000000 // (65536 * self._freq))
        self.duty_u16(int(args[0]) * 65536 * self._freq // 1000000000)

    def deinit(self):
        self._duty_u16 = 0


class WDT:
    """WDT(id=0, timeout=5000) with feed(); counts feeds (and what `feed_hook` returns, if set)."""
    instances = []

    def __init__(self, *args, **kw):
        _check_positional(args, 2)
        _check_kw(kw, ("id", "timeout"))
        wid = args[0] if len(args) > 0 else kw.get("id", 0)
        timeout = args[1] if len(args) > 1 else kw.get("timeout", 5000)
        if wid != 0:
            raise ValueError()
        if timeout <= 0:
            raise ValueError("WDT timeout too short")
        self.timeout = timeout
        self.feeds = 0
        WDT.instances.append(self)

    def feed(self):
        self.feeds += 1


PWRON_RESET = 1
HARD_RESET = 2
WDT_RESET = 3
DEEPSLEEP_RESET = 4
SOFT_RESET = 5


def reset_cause():
    return PWRON_RESET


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
