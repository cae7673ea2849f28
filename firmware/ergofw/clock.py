"""Millisecond tick clock: MicroPython's `time.ticks_*` on the device, an equivalent on CPython.

Ticks wrap at TICKS_PERIOD (2**30, as on MicroPython's ports); always compare them with
`ticks_diff(a, b)` (a - b, signed) and advance them with `ticks_add`. The host can replace the
source with a simulated clock (`set_source`) so that the firmware's logic runs in simulated time.
"""
try:
    from micropython import const
except ImportError:  # CPython
    def const(x):
        return x

import time

TICKS_PERIOD = const(1 << 30)
TICKS_MAX = const((1 << 30) - 1)
TICKS_HALF = const(1 << 29)

_source = None

if hasattr(time, "ticks_ms"):
    _device_ticks = time.ticks_ms
    ticks_diff = time.ticks_diff
    ticks_add = time.ticks_add
else:
    _t0 = time.monotonic()

    def _device_ticks():
        return int((time.monotonic() - _t0) * 1000.0) & TICKS_MAX

    def ticks_diff(a, b):
        """Signed difference a - b of two tick values, in (-TICKS_HALF, TICKS_HALF]."""
        d = (a - b) & TICKS_MAX
        if d >= TICKS_HALF:
            d -= TICKS_PERIOD
        return d

    def ticks_add(t, delta_ms):
        """The tick value delta_ms milliseconds after t (delta may be negative)."""
        return (t + delta_ms) & TICKS_MAX


def ticks_ms():
    """Current tick value in ms (wrapping)."""
    if _source is not None:
        return _source()
    return _device_ticks()


def set_source(fn):
    """Use fn() -> int ticks instead of the hardware clock (simulator, tests); None restores it."""
    global _source
    _source = fn


class ManualClock:
    """A settable clock for simulations: `advance(ms)` moves it forward, calling it reads it."""

    def __init__(self, start_ms=0):
        self.now_ms = start_ms & TICKS_MAX

    def __call__(self):
        return self.now_ms

    def advance(self, delta_ms):
        self.now_ms = (self.now_ms + delta_ms) & TICKS_MAX
        return self.now_ms
