"""The sdf mesh (splatted signed distance, surface nets), its tiles, and the radius filter."""

from __future__ import annotations

import numpy as np

from muqi_graph.recon.clean import _cell_sums, _global_moments, radius_mask
from muqi_graph.recon.fusion import fuse_points
from muqi_graph.recon.mesh import build_mesh, splat
from muqi_graph.recon.settings import ReconConfig
from muqi_graph.voxel_keys import pack_keys, unpack_keys


def _box_cloud(spacing: float = 0.015) -> tuple[np.ndarray, np.ndarray]:
    """Points on the walls, floor and ceiling of a 4 x 3 x 2 m room (inside: normals inward)."""
    pts, nrm = [], []
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([4.0, 3.0, 2.0])
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        ga = np.arange(lo[a] + spacing / 2, hi[a], spacing)
        gb = np.arange(lo[b] + spacing / 2, hi[b], spacing)
        A, B = np.meshgrid(ga, gb, indexing="ij")
        for side, sign in ((lo[axis], 1.0), (hi[axis], -1.0)):
            p = np.zeros((A.size, 3))
            p[:, a], p[:, b], p[:, axis] = A.ravel(), B.ravel(), side
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    return np.concatenate(pts) + [100.0, -50.0, 3.0], np.concatenate(nrm)


def test_sdf_mesh_lies_on_the_walls_and_faces_the_sensor() -> None:
    p, n = _box_cloud()
    m = build_mesh(p, n, ReconConfig())
    assert m.stats["method"] == "sdf" and len(m.triangles) > 10_000
    v = m.vertices - [100.0, -50.0, 3.0]
    size = np.array([4.0, 3.0, 2.0])
    d = np.min(np.abs(np.concatenate([v, size - v], axis=1)), axis=1)  # to the nearest wall
    flat = np.sum((v > 0.1) & (v < size - 0.1), axis=1) == 2  # on one wall, away from its edges
    assert flat.sum() > 0.8 * len(v)
    assert np.max(d[flat]) < 1e-9  # a plane's field is exact: its zero crossing is on it
    assert np.max(d) < 0.03  # at the room's edges the surface rounds the corner within a cell
    # triangles face inward, toward the sensor side of the points (the normals' side)
    tri = m.vertices[m.triangles]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    c = tri.mean(axis=1) - [100.0, -50.0, 3.0] - [2.0, 1.5, 1.0]
    assert np.mean(np.einsum("ij,ij->i", fn, c) < 0) > 0.99


def test_tiled_sdf_mesh_is_the_whole_one_welded() -> None:
    p, n = _box_cloud(0.02)
    whole = build_mesh(p, n, ReconConfig(mesh_tile_size=0))
    tiled = build_mesh(p, n, ReconConfig(mesh_tile_size=1.5))
    assert tiled.stats["tiles"] >= 4 and whole.stats["tiles"] == 1
    np.testing.assert_array_equal(tiled.vertices, whole.vertices)  # no seam duplicates
    assert len(tiled.triangles) == len(whole.triangles)

    def faces(t: np.ndarray) -> np.ndarray:
        """Triangles as rows starting at their smallest index (orientation kept), sorted."""
        r = t[np.arange(len(t))[:, None], (np.argmin(t, axis=1)[:, None] + np.arange(3)) % 3]
        return r[np.lexsort(r.T[::-1])]

    np.testing.assert_array_equal(faces(tiled.triangles), faces(whole.triangles))
    again = build_mesh(p, n, ReconConfig(mesh_tile_size=1.5))
    np.testing.assert_array_equal(again.vertices, tiled.vertices)
    np.testing.assert_array_equal(again.triangles, tiled.triangles)


def test_splat_sums_every_points_tent_weights_once() -> None:
    rng = np.random.default_rng(0)
    u = rng.random((500, 3)) * 40.0  # spans several of the kernel's 16-cell blocks
    nrm = rng.normal(size=(500, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    keys, sums = splat(u, nrm, 2)
    assert np.all(np.diff(keys) > 0)
    # reference: every corner within 2 cells of each point, by brute force
    ref: dict[int, np.ndarray] = {}
    for p, nn in zip(u, nrm, strict=True):
        b = np.floor(p).astype(np.int64)
        for off in np.array(np.meshgrid(*[range(-1, 3)] * 3, indexing="ij")).reshape(3, -1).T:
            c = b + off
            w = np.prod(1.0 - np.abs(c - p) / 2)
            if np.all(np.abs(c - p) < 2):
                k = int(pack_keys(c[None])[0])
                ref[k] = ref.get(k, np.zeros(5)) + w * np.r_[1.0, nn, nn @ p]
    assert set(keys.tolist()) == set(ref)
    np.testing.assert_allclose(sums, np.array([ref[int(k)] for k in keys]), rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(unpack_keys(keys)) < 50)


def test_radius_filter_keeps_what_open3d_keeps() -> None:
    import open3d as o3d

    rng = np.random.default_rng(1)
    p, _ = _box_cloud(0.03)
    p = np.concatenate([p, p[rng.integers(0, len(p), 3000)] + rng.normal(0, 0.08, (3000, 3))])
    for radius, k in ((0.10, 3), (0.05, 1), (0.05, 6)):
        _, ind = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).remove_radius_outlier(
            k, radius
        )
        ref = np.zeros(len(p), dtype=bool)
        ref[np.asarray(ind)] = True
        np.testing.assert_array_equal(radius_mask(p, radius, k), ref)
    # open3d's rule is strict: a neighbour exactly at the radius does not count
    line = np.zeros((4, 3))
    line[:, 0] = [0.0, 1.0, 2.0, 3.0]
    assert not radius_mask(line, 1.0, 1).any()
    assert radius_mask(line, 1.0001, 2).tolist() == [False, True, True, False]


def test_cell_sums_equal_the_bincount_and_shifted_lookups_they_replace() -> None:
    rng = np.random.default_rng(2)
    pts = rng.random((20_000, 3)) * [3.0, 2.0, 0.4]
    g = fuse_points(pts, pts + [0.0, 0.0, 2.0], rng.random(len(pts)) + 0.5, np.zeros(3), 0.015)
    mom = _global_moments(g)
    h = 0.04
    ckeys, block = _cell_sums(g, mom, h)
    # the former numpy version: bincount per column, then the 27 shifted lookups added in order
    cijk = np.floor((g.centers - g.origin) / h).astype(np.int64)
    rk, inv = np.unique(pack_keys(cijk), return_inverse=True)
    sums = np.stack([np.bincount(inv.ravel(), weights=mom[:, j]) for j in range(11)], axis=1)
    ijk = unpack_keys(rk)
    ref = np.zeros_like(sums)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                k = pack_keys(ijk + np.array([dx, dy, dz]))
                pos = np.clip(np.searchsorted(rk, k), 0, len(rk) - 1)
                hit = rk[pos] == k
                ref[hit] += sums[pos[hit]]
    np.testing.assert_array_equal(ckeys, rk)
    np.testing.assert_array_equal(block, ref)  # bit for bit: the same additions in the same order


def test_near_mask_is_the_kd_tree_answer() -> None:
    from scipy.spatial import cKDTree

    from muqi_graph.recon.mesh import near_mask

    rng = np.random.default_rng(5)
    pts = rng.uniform(-1.0, 1.0, (20000, 3)) * [3.0, 2.0, 0.5] + [7.0e3, -3.0e3, 50.0]
    q = pts[rng.integers(0, len(pts), 30000)] + rng.normal(0.0, 0.04, (30000, 3))
    q[:50] = pts[:50] + [0.04, 0.0, 0.0]  # on the radius (up to the rounding of the subtraction)
    d, _ = cKDTree(pts).query(q, k=1, distance_upper_bound=0.04 * 1.001)
    want = np.isfinite(d) & (d <= 0.04)
    got = near_mask(q, pts, 0.04)
    assert 0.2 < want.mean() < 0.9  # both answers occur
    assert np.array_equal(got, want)
    assert not near_mask(q, pts[:0], 0.04).any() and len(near_mask(q[:0], pts, 0.04)) == 0


def test_keep_large_components_keeps_the_big_ones_and_compacts() -> None:
    from muqi_graph.recon.mesh import keep_large_components

    # three strips of 2 n triangles: the 100-triangle and 60-triangle ones, and a 4-triangle one;
    # vertex numbering interleaved so components are not contiguous index ranges
    def strip(n: int, y: float) -> tuple[np.ndarray, np.ndarray]:
        v = np.array([[x, y + dy, 0.0] for x in range(n + 1) for dy in (0.0, 1.0)])
        t = np.array([[2 * i, 2 * i + 2, 2 * i + 1] for i in range(n)])
        t = np.r_[t, [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(n)]]
        return v, t

    parts = [strip(50, 0.0), strip(2, 5.0), strip(30, 10.0)]
    verts = np.concatenate([p[0] for p in parts])
    offsets = np.cumsum([0] + [len(p[0]) for p in parts])[:-1]
    tris = np.concatenate([p[1] + o for p, o in zip(parts, offsets, strict=True)])
    perm = np.random.default_rng(1).permutation(len(verts))  # new index of each old vertex
    v2 = np.empty_like(verts)
    v2[perm] = verts
    t2 = perm[tris]
    v, t, n_comp, n_kept = keep_large_components(v2, t2, 0.05)
    assert (n_comp, n_kept) == (3, 2)
    assert len(t) == 160 and len(v) == 102 + 62
    assert set(np.unique(v[:, 1])) == {0.0, 1.0, 10.0, 11.0}
    # every kept triangle is one of the input's, in input order
    kept = v[t].reshape(len(t), -1)
    src = v2[t2].reshape(len(t2), -1)
    big = np.isin(src[:, 1], [0.0, 1.0, 10.0, 11.0])
    assert np.array_equal(kept, src[big])
    # the largest is kept even above the fraction
    assert keep_large_components(v2, t2, 0.9)[3] == 1


def test_watertight_needs_every_edge_twice() -> None:
    import trimesh

    from muqi_graph.recon.mesh import watertight

    s = trimesh.creation.icosphere(2)
    v, t = np.asarray(s.vertices), np.asarray(s.faces)
    assert watertight(v, t)
    assert not watertight(v, t[1:])  # a hole
    assert not watertight(v, np.r_[t, t[:1]])  # an edge shared by three (and a duplicate face)
    assert not watertight(v, t[:0])
