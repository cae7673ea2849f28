"""Make `import ergofw` work before the project is installed, and share the host simulator."""
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))

FIRMWARE = os.path.join(REPO, "firmware")
try:
    import ergofw  # noqa: F401  (installed: pip install -e .)
except ImportError:
    sys.path.insert(0, FIRMWARE)

if HERE not in sys.path:
    sys.path.insert(0, HERE)
