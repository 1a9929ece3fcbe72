"""Where numba keeps its compiled functions: one directory per version of this package's source.

Numba's ``cache=True`` validates a cached function against its own source file only, not against
the files of the ``inline="always"`` helpers compiled into it. A long-lived checkout therefore ran
stale compiled code after a helper changed in another file (how it showed: docs/commands.md).
Keying the cache directory on a hash of every ``.py`` file of the package makes any source change
start a fresh cache. Runs only when numba has not been imported yet and ``NUMBA_CACHE_DIR`` is not
set.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path


def source_hash(root: Path) -> str:
    """sha1 (16 hex digits) of the relative paths and contents of every ``.py`` file under
    ``root``."""
    h = hashlib.sha1()
    for p in sorted(root.rglob("*.py")):
        h.update(str(p.relative_to(root)).encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def configure() -> None:
    """Set ``NUMBA_CACHE_DIR`` to ``<user cache>/muqi_graph/numba/<source hash>`` (see above)."""
    if "numba" in sys.modules or "NUMBA_CACHE_DIR" in os.environ:
        return
    root = Path(__file__).resolve().parent
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "muqi_graph" / "numba"
    os.environ["NUMBA_CACHE_DIR"] = str(base / source_hash(root))
