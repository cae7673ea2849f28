"""A fake of the ESP32 port's `network` (station only) that records the calls, in order."""
STA_IF = 0
AP_IF = 1
calls = []
_hostname = ["mpy-esp32"]


def reset():
    del calls[:]
    _hostname[0] = "mpy-esp32"


def hostname(*args):
    if not args:
        return _hostname[0]
    calls.append(("hostname", args[0]))
    _hostname[0] = args[0]


class WLAN:
    PM_NONE = 0
    PM_PERFORMANCE = 1
    PM_POWERSAVE = 2

    def __init__(self, interface=STA_IF):
        self.interface = interface
        self.active_state = False
        self.connected = False

    def active(self, *args):
        if not args:
            return self.active_state
        calls.append(("active", bool(args[0])))
        self.active_state = bool(args[0])

    def config(self, *args, **kw):
        if args:
            return _hostname[0] if args[0] == "hostname" else None
        for k in kw:
            if k not in ("pm", "reconnects", "txpower", "hostname"):
                raise ValueError("unknown config param")
            calls.append(("config", k, kw[k]))

    def isconnected(self):
        return self.connected

    def connect(self, ssid=None, key=None, **kw):
        calls.append(("connect", ssid, key))

    def ifconfig(self):
        return ("127.0.0.1", "255.0.0.0", "127.0.0.1", "127.0.0.1")
