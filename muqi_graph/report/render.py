"""Offscreen views of a cloud and a mesh as PNGs (matplotlib, Agg: no display, no OpenGL).

open3d's renderers need a display or EGL, which these machines lack; matplotlib draws
orthographic projections instead:

* cloud: top (x-y) and side (x-z) scatter of a seeded subsample, coloured by height;
* mesh: an oblique view (azimuth 225 deg, elevation 35 deg) of the mesh decimated to at most
  ``MAX_TRIANGLES`` (open3d quadric decimation), triangles drawn back to front (painter's
  algorithm), Lambert-shaded by a light from the viewer; faces seen from behind are dropped,
  so the near walls and the ceiling do not hide the inside.

Frames: whatever frame the arrays are in (a run folder's odom frame), metres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from muqi_graph.eval.plots import pyplot, save_png

MAX_POINTS = 60_000
MAX_TRIANGLES = 40_000


def render_cloud(path: str | Path, points: np.ndarray, seed: int = 0, title: str = "cloud") -> Path:
    """Top and side views of ``points`` (P, 3) into one PNG."""
    plt = pyplot()
    rng = np.random.default_rng(seed)
    p = (
        points
        if len(points) <= MAX_POINTS
        else points[rng.choice(len(points), MAX_POINTS, replace=False)]
    )
    ext = np.ptp(p, axis=0) if len(p) else np.ones(3)
    wide = ext[0] > 2.5 * max(ext[1], ext[2], 1e-6)  # long drifts: one view above the other
    fig, (a, b) = plt.subplots(2 if wide else 1, 1 if wide else 2, figsize=(11, 6 if wide else 4.5))
    order = np.argsort(p[:, 2])
    a.scatter(p[order, 0], p[order, 1], c=p[order, 2], s=0.3, cmap="viridis", linewidths=0)
    a.set_aspect("equal")
    a.set_title(f"{title}: top view (colour = z)")
    a.set_xlabel("x [m]")
    a.set_ylabel("y [m]")
    order = np.argsort(-p[:, 1])
    sc = b.scatter(p[order, 0], p[order, 2], c=p[order, 2], s=0.3, cmap="viridis", linewidths=0)
    b.set_aspect("equal")
    b.set_title(f"{title}: side view (x-z)")
    b.set_xlabel("x [m]")
    b.set_ylabel("z [m]")
    fig.colorbar(sc, ax=b, shrink=0.7, label="z [m]")
    fig.suptitle(f"{len(points)} points ({len(p)} drawn)", fontsize=9)
    return save_png(fig, path)


def _decimate(v: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if len(t) <= MAX_TRIANGLES:
        return v, t
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))
    m = m.simplify_quadric_decimation(MAX_TRIANGLES)
    return np.asarray(m.vertices), np.asarray(m.triangles)


def render_mesh(
    path: str | Path,
    vertices: np.ndarray,
    triangles: np.ndarray,
    title: str = "mesh",
    azimuth_deg: float = 225.0,
    elevation_deg: float = 35.0,
) -> Path:
    """An oblique, shaded, orthographic view of a triangle mesh (see the module docstring)."""
    from matplotlib.collections import PolyCollection

    plt = pyplot()
    v, t = _decimate(np.asarray(vertices, float), np.asarray(triangles))
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    view = -np.array(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    )  # camera looks along
    right = np.array([-np.sin(az), np.cos(az), 0.0])
    up = np.cross(right, view)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
    facing = n @ view
    keep = facing < 0  # normals point into the free space: keep faces turned towards the camera
    if not keep.any():
        keep = np.ones(len(t), bool)
    a, b, c, shade = a[keep], b[keep], c[keep], np.clip(-facing[keep], 0, 1)
    depth = ((a + b + c) / 3) @ view
    order = np.argsort(-depth)  # far first
    tri2d = np.stack([np.c_[x @ right, x @ up] for x in (a, b, c)], axis=1)[order]
    colours = plt.get_cmap("bone")(0.25 + 0.7 * shade[order])
    fig, ax = plt.subplots(figsize=(8, 6))
    # matplotlib's stubs want a Sequence of polygons; an (N, 3, 2) array is accepted at runtime
    ax.add_collection(PolyCollection(tri2d, facecolors=colours, edgecolors="none"))  # type: ignore[arg-type]
    lo, hi = tri2d.reshape(-1, 2).min(axis=0), tri2d.reshape(-1, 2).max(axis=0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(
        f"{title}: {len(triangles)} triangles ({len(t)} drawn), azimuth {azimuth_deg:g} deg, "
        f"elevation {elevation_deg:g} deg",
        fontsize=9,
    )
    return save_png(fig, path)
