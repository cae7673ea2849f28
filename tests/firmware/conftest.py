"""Make `import ergofw` work before the project is installed, and share the host simulator."""
import os
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))

try:
    import ergofw  # noqa: F401  (installed: pip install -e .)
except ImportError:
    _link_dir = tempfile.mkdtemp(prefix="ergofw-path-")
    os.symlink(os.path.join(REPO, "firmware"), os.path.join(_link_dir, "ergofw"))
    sys.path.insert(0, _link_dir)

if HERE not in sys.path:
    sys.path.insert(0, HERE)
