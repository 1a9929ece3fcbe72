"""Gallery of the built-in worlds: stats table and PNG renders.

Usage: .venv/bin/python -m bench.worlds_gallery [OUT_DIR] [--seed N]

For every world prints triangle count, generation time and dimensions, and
writes OUT_DIR/<name>_plan.png (plan view of the free floor, with start pose
and route) and OUT_DIR/<name>_view.png (ray-cast depth/shading view from the
start pose at 0.3 m height, needs open3d).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import numpy as np

from muqi_graph.sim.worlds import BUILTIN_WORLD_NAMES, build_world


def plan_png(w, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection

    v, t = w.vertices, w.triangles
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    up = (n[:, 2] > 0) & (np.abs(v[t][:, :, 2]).max(axis=1) < 1e-9)
    fig, ax = plt.subplots(figsize=(9, 7))
    ax.add_collection(
        PolyCollection(v[t[up]][:, :, :2], facecolor="0.85", edgecolor="0.6", linewidth=0.1)
    )
    walls = np.abs(n[:, 2]) < 1e-6 * np.linalg.norm(n, axis=1)
    for tri in v[t[walls]]:
        ax.plot(tri[:, 0], tri[:, 1], color="k", linewidth=0.2)
    if w.route:
        r = np.array([w.start_pose[:2], *w.route])
        ax.plot(r[:, 0], r[:, 1], "-o", color="tab:red", markersize=2, linewidth=0.8)
    x, y, yaw = w.start_pose
    ax.arrow(x, y, 0.3 * np.cos(yaw), 0.3 * np.sin(yaw), width=0.03, color="tab:blue")
    ax.set_aspect("equal")
    ax.autoscale()
    ax.set_title(f"{w.name}: {len(t)} triangles")
    fig.savefig(path, dpi=150)
    plt.close(fig)


def view_png(w, path: pathlib.Path, width: int = 640, height: int = 360) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import open3d as o3d

    s = o3d.t.geometry.RaycastingScene()
    s.add_triangles(
        o3d.core.Tensor(w.vertices.astype(np.float32)),
        o3d.core.Tensor(w.triangles.astype(np.uint32)),
    )
    x, y, yaw = w.start_pose
    rays = s.create_rays_pinhole(
        fov_deg=90.0,
        center=[x + np.cos(yaw), y + np.sin(yaw), 0.5],
        eye=[x, y, 0.5],
        up=[0, 0, 1],
        width_px=width,
        height_px=height,
    )
    ans = s.cast_rays(rays)
    nrm = ans["primitive_normals"].numpy()
    d = rays.numpy()[..., 3:]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    shade = np.abs((nrm * d).sum(-1))
    th = ans["t_hit"].numpy()
    shade = np.where(np.isfinite(th), shade / (1 + 0.05 * np.nan_to_num(th)), 1.0)
    plt.imsave(path, shade[::-1, ::-1], cmap="gray", vmin=0, vmax=1)  # upright, left = left


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", default="bench/out/worlds")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for name in BUILTIN_WORLD_NAMES:
        t0 = time.perf_counter()
        w = build_world(name, seed=a.seed)
        dt = time.perf_counter() - t0
        print(f"{name:9s} {len(w.triangles):7d} triangles {dt * 1000:7.1f} ms")
        print("          " + json.dumps({k: round(v, 4) for k, v in w.dimensions.items()}))
        plan_png(w, out / f"{name}_plan.png")
        try:
            view_png(w, out / f"{name}_view.png")
        except ImportError:
            pass


if __name__ == "__main__":
    main()
