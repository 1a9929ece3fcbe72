"""An interactive 3D viewer of a cloud (and mesh) as one self-contained HTML fragment.

The fragment is a ``<div>`` with a ``<canvas>``, the data as JSON and the WebGL 1 script
``viewer.js`` inlined: no library, no network. Coordinates travel as float32 offsets from a float64
local origin (printed in the page), so grid coordinates (E 512,345.678) keep millimetres: a float32
step at such values costs up to 0.18 m (docs/survey.md §2).

Decimation is a seeded random order of the points (deterministic), cut at ``max_points``; every
prefix of that order is a uniform subset, so the levels of detail are prefix counts: the coarsest
is drawn while the camera moves, all the kept points when it stops.
"""

from __future__ import annotations

import base64
import html
import json
from functools import lru_cache
from importlib import resources
from typing import Any

import numpy as np

from muqi_graph.errors import InputError

#: points of the coarsest level of detail (drawn while the camera moves), at most
COARSE_POINTS = 25_000


@lru_cache(maxsize=1)
def _script() -> str:
    return resources.files("muqi_graph.report").joinpath("viewer.js").read_text(encoding="utf-8")


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=dtype).tobytes()).decode("ascii")


def _levels(n: int) -> list[int]:
    """Prefix counts of the levels of detail, coarse to full: [<= COARSE_POINTS, ..., n]."""
    out = [n]
    while out[0] > COARSE_POINTS:
        out.insert(0, max(out[0] // 4, 1))
    return out


def _decimate_mesh(
    verts: np.ndarray, tris: np.ndarray, max_triangles: int
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_triangles``: open3d's vertex clustering (deterministic), then drop the vertices
    no triangle uses. ``verts`` (V, 3) float64 local, ``tris`` (F, 3) int.

    Vertex clustering, not quadric decimation: for a view it looks the same and it is 10-20x
    faster (1.3 M to 0.3 M triangles: 3 s against 35 s, open3d 0.20). The cell starts at the side
    of an equilateral triangle of the mean target area and grows until the count fits.
    """
    if len(tris) > max_triangles:
        import open3d as o3d

        m = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris.astype(np.int32))
        )
        area = max(float(m.get_surface_area()), 1e-12)
        cell = float(np.sqrt(4.0 * area / (np.sqrt(3.0) * max(int(max_triangles), 1))))
        out = m
        for _ in range(6):
            out = m.simplify_vertex_clustering(voxel_size=cell)
            n = len(out.triangles)
            if n <= max_triangles:
                break
            cell *= float(np.sqrt(n / max(int(max_triangles), 1))) * 1.05
        verts = np.asarray(out.vertices, dtype=np.float64)
        tris = np.asarray(out.triangles, dtype=np.int64)[: max(int(max_triangles), 0)]
    used, inv = np.unique(tris.ravel(), return_inverse=True)
    return verts[used], inv.reshape(-1, 3)


def _range(v: np.ndarray) -> tuple[float, float, bool]:
    """Colour range of a scalar (2nd to 98th percentile of the finite values); signed values get
    a symmetric range and a diverging map."""
    f = v[np.isfinite(v)]
    if len(f) == 0:
        return 0.0, 1.0, False
    lo, hi = (float(x) for x in np.percentile(f, [2.0, 98.0]))
    if lo < 0.0 < hi:
        m = max(-lo, hi)
        return -m, m, True
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi, False


def viewer_html(
    cloud: np.ndarray,
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    scalars: dict[str, np.ndarray] | None = None,
    max_points: int = 200_000,
    max_triangles: int = 300_000,
    seed: int = 0,
    title: str = "",
) -> str:
    """The viewer as an HTML fragment (one per page: it uses fixed element ids).

    Args:
        cloud: (N, 3) float64 points, metres, in any frame (grid or odom); N may be 0 with a mesh.
        mesh: (vertices (V, 3) float64, triangles (F, 3) int) in the cloud's frame, or None.
        scalars: extra colourings, name -> (N,) float per cloud point (NaN drawn grey), e.g. the
            change in m or the over/under break in m; height (z) is always offered first.
        max_points: points kept (a seeded uniform random subset above it).
        max_triangles: triangles kept (vertex clustering above it).
        seed: seed of the point order and subset.
        title: a heading shown above the canvas.

    Returns:
        ``<div id="muqi-viewer">`` with the canvas, controls, the element ``#muqi-measure``
        (the distance of two picks, "2.345 m"), the data and the script; it sets
        ``window.muqiViewer`` (see viewer.js).

    Raises:
        InputError: a shape is wrong, nothing to show, or a scalar has not N values.
    """
    pts = np.asarray(cloud, dtype=np.float64)
    if pts.size == 0:
        pts = np.zeros((0, 3))
    elif pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"viewer: cloud must be (N, 3), got shape {pts.shape}")
    keep = np.isfinite(pts).all(axis=1)
    scal: dict[str, np.ndarray] = {}
    for name, v in (scalars or {}).items():
        a = np.asarray(v, dtype=np.float64).ravel()
        if len(a) != len(pts):
            raise InputError(
                f"viewer: scalar {name!r} has {len(a)} values for {len(pts)} cloud points"
            )
        scal[str(name)] = a[keep]
    pts = pts[keep]
    mv = mt = None
    if mesh is not None:
        mv = np.asarray(mesh[0], dtype=np.float64)
        mt = np.asarray(mesh[1], dtype=np.int64)
        if mv.ndim != 2 or mv.shape[1] != 3 or mt.ndim != 2 or mt.shape[1] != 3:
            raise InputError(
                f"viewer: mesh must be (V, 3) vertices and (F, 3) triangles, got {mv.shape} and "
                f"{mt.shape}"
            )
        if len(mt) and (mt.min() < 0 or mt.max() >= len(mv)):
            raise InputError("viewer: mesh triangle index out of range of its vertices")
        if len(mt) == 0:
            mv = mt = None
    if len(pts) == 0 and mv is None:
        raise InputError("viewer: nothing to show (no cloud points, no mesh triangles)")
    # float64 local origin, rounded to the metre so that it reads well in the page
    ref = pts if len(pts) else mv
    assert ref is not None
    origin = np.floor((ref.min(axis=0) + ref.max(axis=0)) / 2.0)
    order = np.random.default_rng(seed).permutation(len(pts))[: max(int(max_points), 0)]
    rel = pts[order] - origin
    data: dict[str, Any] = {
        "origin": [float(x) for x in origin],
        "pos": _b64(rel, "<f4"),
        "levels": _levels(len(rel)),
        "title": title,
    }
    colours: list[tuple[str, np.ndarray | None, np.ndarray]] = [
        ("height (z, m)", None, rel[:, 2] + origin[2])
    ]
    colours += [(name, v[order], v[order]) for name, v in scal.items()]
    data["scalars"] = []
    for name, vals, rng_of in colours:
        lo, hi, div = _range(rng_of)
        shift = 0.0
        if vals is None:  # height: from z in the script, relative to the origin
            lo, hi, shift = lo - origin[2], hi - origin[2], float(origin[2])
        data["scalars"].append(
            {
                "name": name,
                "shift": shift,
                "data": None
                if vals is None
                else _b64(np.where(np.isfinite(vals), vals, -3.0e38), "<f4"),
                "lo": lo,
                "hi": hi,
                "diverging": div,
            }
        )
    data["mesh"] = None
    n_tris = 0
    if mv is not None and mt is not None:
        dv, dt = _decimate_mesh(mv - origin, mt, max_triangles)
        n_tris = len(dt)
        data["mesh"] = {"pos": _b64(dv, "<f4"), "idx": _b64(dt, "<u4")}
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    o = ", ".join(f"{x:.3f}" for x in origin)
    head = f"<h3>{html.escape(title)}</h3>" if title else ""
    return (
        '<div id="muqi-viewer" class="muqi-viewer">'
        f"{head}"
        '<div style="font-size:13px;margin:.3em 0">colour '
        '<select class="muqi-colour"></select> '
        '<label><input type="checkbox" class="muqi-points"> points</label> '
        '<label><input type="checkbox" class="muqi-mesh"> mesh</label> '
        'point size <input type="range" class="muqi-size" min="1" max="8" value="2"> '
        '<button type="button" class="muqi-reset">reset view</button> '
        '<span class="muqi-legend"></span></div>'
        '<canvas id="muqi-canvas" style="width:100%;height:540px;display:block;'
        'background:#1c1f24;cursor:crosshair"></canvas>'
        '<div style="font-size:13px;margin:.3em 0">measure: '
        '<b id="muqi-measure">click two points to measure</b> '
        '<span id="muqi-pick"></span></div>'
        f'<p style="font-size:12px;color:#555">{len(rel)} of {len(pts)} points'
        f"{f', {n_tris} triangles' if n_tris else ''}; local origin {o} m "
        "(coordinates shown are in the cloud's frame). Left drag orbits, right or shift drag "
        "pans, the wheel zooms, a click picks a point; two picks measure their distance.</p>"
        f'<script type="application/json" id="muqi-viewer-data">{blob}</script>'
        f"<script>{_script()}</script></div>"
    )
