"""Map accuracy against a ground-truth mesh: cloud-to-mesh, completeness, mesh-to-mesh.

All geometry is in the ground truth's (world) frame, metres. Definitions (shared with
``bench/recon_accuracy.py``, which imports them from here):

* **cloud-to-mesh**: unsigned distance of every cloud point to the nearest true triangle
  (open3d ``RaycastingScene.compute_distance``): RMS, mean, p50, p95, max.
* **completeness** at tolerance tau: the fraction of surface samples (``SAMPLES`` points drawn
  uniformly by area, seed 0) that have a cloud point within tau. With laser positions (one per scan
  or ground-truth pose) only *seen* samples count: a laser position within ``SEEN_RANGE`` (the
  A2's 6 m), clear line of sight (a ray from it reaches the sample within 1 cm; up to 16 nearest
  positions tried) and incidence below ``SEEN_MAX_INCIDENCE_DEG`` (the simulator's grazing
  dropout). Without them every sample counts (``of`` = "surface" rather than "seen").
* **per plane**: the cloud points grouped by the plane of their nearest true triangle (triangles
  whose unit normals agree within ``PLANE_ANGLE_DEG`` and whose offsets agree within
  ``PLANE_OFFSET_M`` are one plane, e.g. one wall of a room), the RMS of their distances per
  plane with at least ``PLANE_MIN_POINTS`` points; "wall" where the normal is within
  ``WALL_MAX_NZ`` of horizontal.
* **mesh-to-mesh**: distance of ``SAMPLES`` points sampled on the reconstructed mesh to the truth
  (RMS, p50, p95, max: accuracy), and of the seen truth samples to the reconstructed mesh
  (completeness of the mesh at each tolerance).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

SEEN_RANGE = 6.0
SEEN_MAX_INCIDENCE_DEG = 80.0
COMPLETE_WITHIN = 0.05
TOLERANCES = (0.02, 0.05, 0.10)
SAMPLES = 200_000
PLANE_ANGLE_DEG = 2.0
PLANE_OFFSET_M = 0.02
PLANE_MIN_POINTS = 500
PLANE_MAX = 2000  # planes looked for in a truth mesh (a room has tens)
WALL_MAX_NZ = 0.1


class MeshScene:
    """A triangle mesh (vertices (N, 3) m, triangles (M, 3)) ready for distance queries and ray
    casts."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        import open3d as o3d

        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self._o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        tm = o3d.t.geometry.TriangleMesh()
        # open3d's stubs make Tensor's dtype and device required; they default from the array
        tm.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))  # type: ignore[call-overload]
        tm.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.int32))  # type: ignore[call-overload]
        self.scene.add_triangles(tm)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(P,) unsigned distance of ``points`` (P, 3) to the mesh, m."""
        if len(points) == 0:
            return np.zeros(0)
        t = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]
        return self.scene.compute_distance(t).numpy().astype(np.float64)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The nearest point on the mesh (P, 3) m and its triangle's index (P,) for ``points``
        (P, 3)."""
        if len(points) == 0:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
        t = self._o3d.core.Tensor(np.asarray(points, dtype=np.float32))  # type: ignore[call-overload]
        ans = self.scene.compute_closest_points(t)
        return (
            ans["points"].numpy().astype(np.float64),
            ans["primitive_ids"].numpy().astype(np.int64),
        )

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(R,) distance along unit ``dirs`` to the first hit (inf when none)."""
        rays = np.hstack([origins, dirs]).astype(np.float32)
        return self.scene.cast_rays(self._o3d.core.Tensor(rays))["t_hit"].numpy()  # type: ignore[call-overload]


def distance_stats(d: np.ndarray) -> dict[str, float]:
    """RMS, mean, p50, p95, max of distances (m); NaN when empty."""
    d = np.asarray(d, dtype=np.float64)
    if d.size == 0:
        return {k: float("nan") for k in ("rms_m", "mean_m", "p50_m", "p95_m", "max_m")} | {
            "count": 0
        }
    return {
        "rms_m": float(np.sqrt(np.mean(d**2))),
        "mean_m": float(d.mean()),
        "p50_m": float(np.percentile(d, 50)),
        "p95_m": float(np.percentile(d, 95)),
        "max_m": float(d.max()),
        "count": int(d.size),
    }


def sample_surface(
    vertices: np.ndarray, triangles: np.ndarray, n: int = SAMPLES, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points uniform by area on the mesh and their triangle normals: ((n, 3), (n, 3))."""
    rng = np.random.default_rng(seed)
    v, tri = np.asarray(vertices, dtype=np.float64), np.asarray(triangles)
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1)
    fn = cr / np.maximum(area, 1e-18)[:, None]
    f = rng.choice(len(tri), n, p=area / area.sum())
    u, vv = rng.random(n), rng.random(n)
    flip = u + vv > 1
    u[flip], vv[flip] = 1 - u[flip], 1 - vv[flip]
    samples = a[f] + u[:, None] * (b[f] - a[f]) + vv[:, None] * (c[f] - a[f])
    return samples, fn[f]


def seen_mask(
    samples: np.ndarray,
    normals: np.ndarray,
    laser: np.ndarray,
    scene: MeshScene,
    seen_range: float = SEEN_RANGE,
    max_incidence_deg: float = SEEN_MAX_INCIDENCE_DEG,
    k: int = 16,
) -> np.ndarray:
    """(n,) bool: which samples a laser position (L, 3) could see (see the module docstring)."""
    from scipy.spatial import cKDTree

    laser = np.unique(np.round(np.asarray(laser) / 0.05) * 0.05, axis=0)  # 5 cm spacing is enough
    dd, ii = cKDTree(laser).query(samples, k=min(k, len(laser)), distance_upper_bound=seen_range)
    dd, ii = dd.reshape(len(samples), -1), ii.reshape(len(samples), -1)
    seen = np.zeros(len(samples), dtype=bool)
    cos_max = np.cos(np.radians(max_incidence_deg))
    for j in range(dd.shape[1]):
        cand = ~seen & np.isfinite(dd[:, j])
        if not cand.any():
            continue
        idx = np.nonzero(cand)[0]
        o = laser[ii[idx, j]]
        ray = samples[idx] - o
        L = np.linalg.norm(ray, axis=1)
        dirs = ray / L[:, None]
        inc_ok = np.abs(np.einsum("ij,ij->i", dirs, normals[idx])) >= cos_max
        vis = inc_ok & (scene.cast(o, dirs) >= L - 0.01)
        seen[idx[vis]] = True
    return seen


def completeness(
    targets: np.ndarray, points: np.ndarray, tolerances: tuple[float, ...] = TOLERANCES
) -> dict[str, float]:
    """Fraction of ``targets`` (n, 3) with a point of ``points`` within each tolerance (keys
    "0.05")."""
    from scipy.spatial import cKDTree

    if len(targets) == 0 or len(points) == 0:
        return {f"{t:g}": float("nan") if len(targets) == 0 else 0.0 for t in tolerances}
    d, _ = cKDTree(points).query(targets, k=1, distance_upper_bound=max(tolerances))
    return {f"{t:g}": float(np.mean(d <= t)) for t in tolerances}


def triangle_planes(
    vertices: np.ndarray,
    triangles: np.ndarray,
    angle_deg: float = PLANE_ANGLE_DEG,
    offset_m: float = PLANE_OFFSET_M,
    max_planes: int = PLANE_MAX,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planes of a mesh: (plane index of every triangle (M,), unit normals (Q, 3), offsets
    (Q,) m with ``normal . x = offset`` on the plane). Triangles are joined greedily, largest
    first: a triangle joins the first plane whose normal is within ``angle_deg`` of its own (the
    sign ignored) and whose offset is within ``offset_m``. Degenerate triangles get plane -1, and
    so does every triangle left once ``max_planes`` planes exist (a rock surface is no set of
    planes: one plane per triangle would make the search quadratic in the triangles).

    Each new plane takes every unlabelled triangle that matches it at once: the triangles larger
    than its seed are labelled already, so each triangle still joins the first plane (in order
    of creation) that matches it, as one triangle at a time would.
    """
    v, tri = np.asarray(vertices, dtype=np.float64), np.asarray(triangles)
    a, b, c = v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]]
    cr = np.cross(b - a, c - a)
    area = np.linalg.norm(cr, axis=1)
    n = cr / np.maximum(area, 1e-18)[:, None]
    d = np.einsum("ij,ij->i", n, a)
    cos_max = np.cos(np.radians(angle_deg))
    label = np.full(len(tri), -1, dtype=np.int64)
    normals: list[np.ndarray] = []
    offsets: list[float] = []
    todo = np.argsort(-area)
    todo = todo[area[todo] > 1e-12]  # largest first
    while len(todo) and len(normals) < max_planes:
        seed = todo[0]
        nq, dq = n[seed], float(d[seed])
        dots = n[todo] @ nq
        sign = np.where(dots >= 0, 1.0, -1.0)
        join = (sign * dots >= cos_max) & (np.abs(sign * d[todo] - dq) <= offset_m)
        join[0] = True
        label[todo[join]] = len(normals)
        normals.append(nq)
        offsets.append(dq)
        todo = todo[~join]
    return label, np.asarray(normals).reshape(-1, 3), np.asarray(offsets)


def plane_rms(
    points: np.ndarray, truth: MeshScene, min_points: int = PLANE_MIN_POINTS
) -> list[dict[str, Any]]:
    """Per plane of the truth (:func:`triangle_planes`), the points of ``points`` (P, 3, the
    truth's frame, m) whose nearest triangle lies on it: one dict per plane with at least
    ``min_points`` of them (``normal`` (3,), ``offset_m``, ``kind`` "wall", "floor" or "ceiling"
    (a horizontal plane below or above the cloud's median height), ``points``, and
    :func:`distance_stats` of their distances), largest first."""
    label, normals, offsets = triangle_planes(truth.vertices, truth.triangles)
    if len(points) == 0 or len(normals) == 0:
        return []
    closest, tri = truth.closest(points)
    plane = label[tri]
    d = np.linalg.norm(points - closest, axis=1)
    z_mid = float(np.median(points[:, 2]))
    out: list[dict[str, Any]] = []
    for q in np.unique(plane[plane >= 0]):
        sel = plane == q
        if sel.sum() < min_points:
            continue
        nq = normals[q]
        if abs(nq[2]) < WALL_MAX_NZ:
            kind = "wall"
        else:
            kind = "floor" if offsets[q] / nq[2] < z_mid else "ceiling"
        out.append(
            {
                "normal": [float(x) for x in nq],
                "offset_m": float(offsets[q]),
                "kind": kind,
                "points": int(sel.sum()),
            }
            | distance_stats(d[sel])
        )
    out.sort(key=lambda e: -e["points"])
    return out


@dataclass
class MapEvaluation:
    """Figures of one map against the truth; ``c2m`` keeps the per-point distances for plots."""

    figures: dict[str, Any]
    c2m: np.ndarray
    mesh_to_truth: np.ndarray | None


def evaluate_map(
    points: np.ndarray,
    truth: MeshScene,
    laser: np.ndarray | None = None,
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
    tolerances: tuple[float, ...] = TOLERANCES,
    samples: int = SAMPLES,
    seed: int = 0,
) -> MapEvaluation:
    """Cloud-to-mesh, completeness and (with ``mesh`` = (vertices, triangles)) mesh-to-mesh figures
    of a cloud ``points`` (P, 3) in the truth's frame; ``laser`` (L, 3) positions define "seen"."""
    dc = truth.distance(points)
    fig: dict[str, Any] = {"points": int(len(points)), "cloud_to_mesh": distance_stats(dc)}
    planes = plane_rms(points, truth)
    walls = [p["rms_m"] for p in planes if p["kind"] == "wall"]
    fig["planes"] = planes
    fig["worst_wall_rms_m"] = float(max(walls)) if walls else float("nan")
    s, n = sample_surface(truth.vertices, truth.triangles, samples, seed)
    if laser is not None and len(laser):
        seen = seen_mask(s, n, laser, truth)
        fig["completeness_of"] = "seen surface"
        fig["seen_fraction"] = float(seen.mean())
    else:
        seen = np.ones(len(s), dtype=bool)
        fig["completeness_of"] = "whole surface (no laser positions given)"
    fig["completeness"] = completeness(s[seen], points, tolerances)
    d_mesh = None
    if mesh is not None and len(mesh[1]):
        mv, mt = mesh
        ms = MeshScene(mv, mt)
        ms_samples, _ = sample_surface(mv, mt, samples, seed)
        d_mesh = truth.distance(ms_samples)
        d_back = ms.distance(s[seen])
        fig["mesh_to_truth"] = distance_stats(d_mesh)
        fig["mesh_completeness"] = (
            {f"{t:g}": float(np.mean(d_back <= t)) for t in tolerances} if len(d_back) else {}
        )
        fig["mesh_triangles"] = int(len(mt))
    return MapEvaluation(fig, dc, d_mesh)
