"""Start-up: open3d without its plotly viewer, in the ``muqi`` command's process.

``import open3d`` imports ``open3d.visualization.draw_plotly``, which imports dash and plotly:
0.43 s of open3d's 0.96 s import on the 2-core machine (``python -X importtime -c "import
open3d"``), paid by every command that builds a world, a cloud or a mesh, for a viewer that no
command opens. Before anything imports open3d, the CLI registers a stand-in under that module's
name; whatever open3d takes from it is a function that raises and says why. Programs that import
muqi_graph themselves keep open3d as it is.
"""

from __future__ import annotations

import sys
import types
from typing import Any, NoReturn

PLOTLY_VIEWER = "open3d.visualization.draw_plotly"


def _absent(*_args: Any, **_kwargs: Any) -> NoReturn:
    raise RuntimeError(f"{PLOTLY_VIEWER} is not loaded in the muqi command (cli/lean_open3d.py)")


class _Viewer(types.ModuleType):
    """The stand-in module: every attribute open3d asks for is :func:`_absent`."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return _absent


def install() -> None:
    """Register the stand-in, unless open3d (or its viewer) is already imported."""
    if "open3d" in sys.modules or PLOTLY_VIEWER in sys.modules:
        return
    sys.modules[PLOTLY_VIEWER] = _Viewer(PLOTLY_VIEWER)
