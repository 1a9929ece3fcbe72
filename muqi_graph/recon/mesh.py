"""Surface mesh of the cleaned cloud: screened Poisson with trimming, or ball pivoting.

Poisson closes every hole it is given, so the surface it invents where no beam went must be cut
away: vertices whose Poisson density (how many samples supported them) is in the lowest
``density_trim_quantile``, and vertices farther than ``support_distance`` from any cloud point.
Then only connected components with at least ``min_component_fraction`` of the triangles stay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from muqi_graph.recon.settings import ReconConfig


@dataclass
class MeshResult:
    """``vertices`` (N, 3) float64 m, ``triangles`` (M, 3) int32, ``stats`` (depth, trimmed counts,
    watertight)."""

    vertices: np.ndarray
    triangles: np.ndarray
    stats: dict = field(default_factory=dict)


def poisson_depth(points: np.ndarray, cfg: ReconConfig) -> int:
    """Octree depth whose cell is at most ``mesh_resolution`` over the cloud's extent (capped)."""
    extent = float(np.max(points.max(axis=0) - points.min(axis=0))) * cfg.poisson_scale
    return int(
        min(
            cfg.poisson_max_depth,
            max(5, math.ceil(math.log2(max(extent, 1e-6) / cfg.mesh_resolution))),
        )
    )


def _o3d_mesh(vertices: np.ndarray, triangles: np.ndarray):  # noqa: ANN202
    import open3d as o3d

    return o3d.geometry.TriangleMesh(
        o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(triangles)
    )


def keep_large_components(
    vertices: np.ndarray, triangles: np.ndarray, min_fraction: float
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Drop connected components with fewer than ``min_fraction`` of the triangles (keeps the
    largest).

    Returns (vertices, triangles, components before, components kept); unused vertices (those of
    trimmed triangles too) removed, so the input need not be compacted first.
    """
    if len(triangles) == 0:
        return vertices, triangles, 0, 0
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    # components through shared vertices (scipy; open3d's cluster_connected_triangles took ~10x
    # longer)
    n = len(vertices)
    r = np.concatenate([triangles[:, 0], triangles[:, 1]])
    c = np.concatenate([triangles[:, 1], triangles[:, 2]])
    _, vlabel = connected_components(
        coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(n, n)), directed=False
    )
    labels = vlabel[triangles[:, 0]]
    sizes = np.bincount(labels)
    good = sizes >= min_fraction * len(triangles)
    good[np.argmax(sizes)] = True
    tri = triangles[good[labels]]
    v, t = compact(vertices, tri)
    return v, t, int(len(sizes)), int(good.sum())


def compact(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove vertices no triangle uses; renumber."""
    used = np.zeros(len(vertices), dtype=bool)
    used[triangles.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[triangles].astype(np.int32)


def watertight(vertices: np.ndarray, triangles: np.ndarray) -> bool:
    """Every edge shared by exactly two triangles (and the mesh vertex-manifold)."""
    if len(triangles) == 0:
        return False
    e = np.sort(
        np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1
    )
    _, counts = np.unique(
        e[:, 0].astype(np.int64) * (len(vertices) + 1) + e[:, 1], return_counts=True
    )
    return bool(np.all(counts == 2))


def _poisson_piece(
    points: np.ndarray, normals: np.ndarray, cfg: ReconConfig
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Trimmed Poisson surface of one piece: (vertices, triangles, stats); points near the
    origin."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    depth = poisson_depth(points, cfg)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        pc, depth=depth, scale=cfg.poisson_scale, linear_fit=False
    )
    v = np.asarray(mesh.vertices).copy()
    t = np.asarray(mesh.triangles).astype(np.int32)
    density = np.asarray(dens, dtype=np.float64)
    del mesh, pc, dens
    stats = {"depth": depth, "poisson_vertices": len(v), "poisson_triangles": len(t)}
    drop = np.zeros(len(v), dtype=bool)
    if cfg.density_trim_quantile > 0 and len(density):
        drop |= density < np.quantile(density, cfg.density_trim_quantile)
    stats["trimmed_density"] = int(drop.sum())
    # support: distance from each vertex to the nearest cloud point
    dist, _ = cKDTree(points).query(v, k=1, distance_upper_bound=cfg.support_distance * 1.001)
    far = ~np.isfinite(dist) | (dist > cfg.support_distance)
    stats["trimmed_support"] = int((far & ~drop).sum())
    drop |= far
    return v, t[~drop[t].any(axis=1)], stats


def tiles(points: np.ndarray, size: float, margin: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Square xy tiles of edge ``size`` (m) over the cloud: for each occupied tile, (indices of
    the points within ``margin`` of it, (4,) core bounds xmin, ymin, xmax, ymax)."""
    lo = points[:, :2].min(axis=0)
    n = np.maximum(np.ceil((points[:, :2].max(axis=0) - lo) / size), 1).astype(int)
    out = []
    for ix in range(n[0]):
        for iy in range(n[1]):
            core = np.r_[lo + size * np.array([ix, iy]), lo + size * np.array([ix + 1, iy + 1])]
            near = np.nonzero(
                np.all(points[:, :2] >= core[:2] - margin, axis=1)
                & np.all(points[:, :2] <= core[2:] + margin, axis=1)
            )[0]
            inside = np.all(points[near, :2] >= core[:2], axis=1) & np.all(
                points[near, :2] < core[2:], axis=1
            )
            if inside.sum() >= 10:
                out.append((near, core))
    return out


def build_mesh(points: np.ndarray, normals: np.ndarray, cfg: ReconConfig) -> MeshResult:
    """Mesh of the cloud ``points`` (P, 3) with oriented ``normals`` (P, 3) (method from ``cfg``).

    The cloud is shifted to its centroid first (open3d works in float64, but the Poisson octree
    is happier near the origin) and the mesh shifted back. Poisson runs per xy tile of
    ``mesh_tile_size`` m (with ``mesh_tile_overlap`` m of neighbouring points, so that the surface
    at a tile's edge is as well supported as inside) when the cloud is larger than one tile: the
    octree's memory then follows the tile, not the mine, and the cell stays ``mesh_resolution``.
    Each tile keeps the triangles whose centroid lies in it; the tiles' meshes are concatenated
    (their seams are not welded) and small components are dropped per tile.
    """
    import open3d as o3d

    if len(points) < 10:
        return MeshResult(
            np.zeros((0, 3)),
            np.zeros((0, 3), np.int32),
            {"method": cfg.mesh_method, "skipped": "too few points"},
        )
    shift = np.floor(points.mean(axis=0))
    local = points - shift
    stats: dict = {"method": cfg.mesh_method}
    if cfg.mesh_method == "poisson":
        extent = local[:, :2].max(axis=0) - local[:, :2].min(axis=0)
        size = cfg.mesh_tile_size
        if size <= 0 or np.all(extent <= size):
            v, t, piece = _poisson_piece(local, normals, cfg)
            stats.update(piece, tiles=1)
            if len(t):
                v, t, n_comp, n_kept = keep_large_components(v, t, cfg.min_component_fraction)
                stats.update(components=n_comp, components_kept=n_kept)
        else:
            vs, ts, offset = [], [], 0
            agg = {
                "depth": 0,
                "poisson_vertices": 0,
                "poisson_triangles": 0,
                "trimmed_density": 0,
                "trimmed_support": 0,
                "components": 0,
                "components_kept": 0,
            }
            parts = tiles(local, size, cfg.mesh_tile_overlap)
            for idx, core in parts:
                pv, pt, piece = _poisson_piece(local[idx], normals[idx], cfg)
                c = pv[pt].mean(axis=1)[:, :2] if len(pt) else np.zeros((0, 2))
                pt = pt[np.all(c >= core[:2], axis=1) & np.all(c < core[2:], axis=1)]
                if len(pt) == 0:
                    continue
                pv, pt, n_comp, n_kept = keep_large_components(pv, pt, cfg.min_component_fraction)
                agg["depth"] = max(agg["depth"], piece["depth"])
                for k in (
                    "poisson_vertices",
                    "poisson_triangles",
                    "trimmed_density",
                    "trimmed_support",
                ):
                    agg[k] += piece[k]
                agg["components"] += n_comp
                agg["components_kept"] += n_kept
                vs.append(pv)
                ts.append(pt + offset)
                offset += len(pv)
            v = np.concatenate(vs) if vs else np.zeros((0, 3))
            t = np.concatenate(ts).astype(np.int32) if ts else np.zeros((0, 3), np.int32)
            stats.update(agg, tiles=len(parts))
    else:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(local))
        pc.normals = o3d.utility.Vector3dVector(normals)
        radii = o3d.utility.DoubleVector(list(cfg.ball_radii))
        mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pc, radii)
        v = np.asarray(mesh.vertices).copy()
        t = np.asarray(mesh.triangles).astype(np.int32)
        if len(t):
            v, t, n_comp, n_kept = keep_large_components(v, t, cfg.min_component_fraction)
            stats.update(components=n_comp, components_kept=n_kept)
    if len(t) == 0:
        v = np.zeros((0, 3))
    stats.update(vertices=int(len(v)), triangles=int(len(t)), watertight=watertight(v, t))
    return MeshResult(v + shift, t, stats)
