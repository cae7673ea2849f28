"""A fake of MicroPython's `micropython` module for host tests."""


def const(x):
    return x


_kbd_intr = 3


def kbd_intr(ch):
    global _kbd_intr
    _kbd_intr = ch


def schedule(fn, arg):
    fn(arg)


def alloc_emergency_exception_buf(n):
    pass
