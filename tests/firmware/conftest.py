"""Make `import ergofw` work before the project is installed, and share the host simulator and fakes."""
import os
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))

FIRMWARE = os.path.join(REPO, "firmware")
try:
    import ergofw  # noqa: F401  (installed: pip install -e .)
except ImportError:
    sys.path.insert(0, FIRMWARE)

if HERE not in sys.path:
    sys.path.insert(0, HERE)

FAKES = os.path.join(HERE, "fakes")
_FAKED = ("machine", "micropython", "network", "ergofw.hardware")


@pytest.fixture
def fake_machine():
    """The strict ESP32 `machine` fake (and `micropython`, `network`) importable; a fresh hardware module."""
    sys.path.insert(0, FAKES)
    saved = {k: sys.modules.pop(k) for k in _FAKED if k in sys.modules}
    try:
        import machine
        machine.Pin.instances.clear()
        machine.WDT.instances.clear()
        yield machine
    finally:
        sys.path.remove(FAKES)
        for k in _FAKED:
            sys.modules.pop(k, None)
        sys.modules.update(saved)
