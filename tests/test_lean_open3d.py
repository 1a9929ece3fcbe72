"""The muqi command's open3d comes without its plotly viewer (cli/lean_open3d.py)."""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import sys
from cli import lean_open3d
lean_open3d.install()
import numpy as np
import open3d as o3d
scene = o3d.t.geometry.RaycastingScene()
box = o3d.t.geometry.TriangleMesh.from_legacy(o3d.geometry.TriangleMesh.create_box())
scene.add_triangles(box)
rays = o3d.core.Tensor(np.array([[0.5, 0.5, -1.0, 0.0, 0.0, 1.0]], np.float32))
print(round(float(scene.cast_rays(rays)["t_hit"].numpy()[0]), 4), "dash" in sys.modules)
try:
    o3d.visualization.draw_plotly([])
except RuntimeError as exc:
    print("viewer:", exc)
"""


def test_open3d_works_without_dash_and_its_viewer_says_why() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert out[0] == "1.0 False"  # the ray met the box 1 m along; dash was not imported
    assert out[1].startswith("viewer: open3d.visualization.draw_plotly is not loaded")


def test_install_leaves_an_imported_open3d_alone() -> None:
    probe = "import open3d, sys\nfrom cli import lean_open3d\nlean_open3d.install()\n"
    probe += "print(type(sys.modules[lean_open3d.PLOTLY_VIEWER]).__name__)"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "module"
