"""Surface mesh of the cleaned cloud: a signed distance on a sparse grid, screened Poisson, or
ball pivoting.

``sdf`` (the default): every cloud point splats its tangent plane (the signed distance
``n . (x - p)`` of a grid corner ``x`` to the plane through the point ``p`` with its normal ``n``)
onto the corners of a sparse grid of ``mesh_resolution`` cells, with tent weights reaching
``mesh_kernel_cells`` cells; each corner holds the weighted mean of those distances. The surface
is the zero set of that field, extracted with surface nets (one vertex per cell the surface
crosses, at the mean of its edges' crossings; one quad per crossed edge). Corners no point
reaches have no value, so the surface stays within about ``mesh_kernel_cells`` cells of the
cloud: it bridges the gaps between scan lines up to about twice that wide and invents nothing
wider.

Poisson closes every hole it is given, so the surface it invents where no beam went must be cut
away: vertices whose Poisson density (how many samples supported them) is in the lowest
``density_trim_quantile``. ``sdf`` and Poisson then drop vertices farther than
``support_distance`` from any cloud point, and only connected components with at least
``min_component_fraction`` of the triangles stay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np

from muqi_graph.recon.settings import ReconConfig
from muqi_graph.voxel_keys import BITS, MASK, OFFSET, pack_keys, unpack_keys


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


@numba.njit(cache=True, nogil=True)
def _root(parent: np.ndarray, i: int) -> int:  # pragma: no cover - numba
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@numba.njit(cache=True, nogil=True)
def _component_roots(n: int, triangles: np.ndarray) -> np.ndarray:  # pragma: no cover - numba
    """Per vertex (n,), the smallest vertex index of its component through shared triangles
    (union-find, the smaller root kept)."""
    parent = np.arange(n)
    for t in range(triangles.shape[0]):
        a = _root(parent, triangles[t, 0])
        for c in range(1, 3):
            b = _root(parent, triangles[t, c])
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
                a = b
    for i in range(n):
        parent[i] = _root(parent, i)
    return parent


def keep_large_components(
    vertices: np.ndarray, triangles: np.ndarray, min_fraction: float
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Drop connected components with fewer than ``min_fraction`` of the triangles (keeps the
    largest; of equally large ones, the one with the lowest vertex index).

    Returns (vertices, triangles, components before, components kept); unused vertices (those of
    trimmed triangles too) removed, so the input need not be compacted first. Components are
    joined through shared vertices by a union-find in numba (scipy's connected_components on the
    vertex graph took 5x longer, most of it building the sparse matrix; open3d's
    cluster_connected_triangles 10x longer still).
    """
    if len(triangles) == 0:
        return vertices, triangles, 0, 0
    root = _component_roots(len(vertices), np.ascontiguousarray(triangles, dtype=np.int64))
    sizes = np.bincount(root[triangles[:, 0]], minlength=len(vertices))
    labels = root[triangles[:, 0]]
    present = sizes > 0
    good = present & (sizes >= min_fraction * len(triangles))
    good[np.argmax(sizes)] = True
    tri = triangles[good[labels]]
    v, t = compact(vertices, tri)
    return v, t, int(present.sum()), int(good.sum())


def compact(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove vertices no triangle uses; renumber."""
    used = np.zeros(len(vertices), dtype=bool)
    used[triangles.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[triangles].astype(np.int32)


def watertight(vertices: np.ndarray, triangles: np.ndarray) -> bool:
    """Every edge shared by exactly two triangles."""
    if len(triangles) == 0:
        return False
    t = np.asarray(triangles)
    u = t.ravel()  # the edges (0, 1), (1, 2), (2, 0) of each triangle: from u to w
    w = t[:, [1, 2, 0]].ravel()
    k = np.minimum(u, w).astype(np.int64)  # undirected edge key, built in place
    k *= len(vertices) + 1
    k += np.maximum(u, w)
    del w
    k.sort()
    # every key exactly twice: sorted, equal pairs (0, 1), (2, 3), ... and no pair equals the next
    return bool(
        len(k) % 2 == 0 and np.array_equal(k[0::2], k[1::2]) and np.all(k[2::2] != k[1:-1:2])
    )


def _poisson_piece(
    points: np.ndarray, normals: np.ndarray, cfg: ReconConfig
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Trimmed Poisson surface of one piece: (vertices, triangles, stats); points near the
    origin."""
    import open3d as o3d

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
    # support: no cloud point within support_distance of the vertex
    far = ~near_mask(v, points, cfg.support_distance)
    stats["trimmed_support"] = int((far & ~drop).sum())
    drop |= far
    return v, t[~drop[t].any(axis=1)], stats


# -- signed distance on a sparse grid, surface nets -------------------------------------------
# The kernels' arrays are allocated by their callers, and grown there: numba compiles numpy's
# allocating, slicing and copying code slowly, and a fresh checkout compiles every kernel once.

_SPLAT_BLOCK = 16  # cells per edge of the blocks the points are splatted in, one at a time
_SPLAT_BUFFER = 1 << 20  # corner sums read out of the blocks before they are merged


@numba.njit(cache=True, nogil=True)
def _pack(x: int, y: int, z: int) -> int:  # pragma: no cover - numba
    return ((x + OFFSET) << (2 * BITS)) | ((y + OFFSET) << BITS) | (z + OFFSET)


@numba.njit(cache=True, nogil=True)
def _slot(table: np.ndarray, key: int) -> int:  # pragma: no cover - numba
    """Slot of ``key`` in the open-addressing table (linear probing; length a power of two), or
    of the empty slot (-1) where it would go."""
    mask = len(table) - 1
    # the spatial hash of Teschner et al. (2003) on the key's three 21-bit fields; the products
    # stay below 2^49 (a product that overflowed int64 would be undefined for the compiler)
    h = (
        ((key >> (2 * BITS)) * 73856093)
        ^ (((key >> BITS) & MASK) * 19349663)
        ^ ((key & MASK) * 83492791)
    )
    i = h & mask
    while table[i] != key and table[i] != -1:
        i = (i + 1) & mask
    return i


@numba.njit(cache=True, nogil=True)
def _fill_table(keys: np.ndarray, table: np.ndarray, index: np.ndarray) -> None:  # pragma: no cover
    for j in range(len(keys)):
        i = _slot(table, keys[j])
        table[i] = keys[j]
        index[i] = j


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _splat_kernel(
    u: np.ndarray,
    nrm: np.ndarray,
    starts: np.ndarray,
    s: int,
    block: int,
    first: int,
    dense: np.ndarray,
    keys: np.ndarray,
    acc: np.ndarray,
) -> tuple[int, int]:  # pragma: no cover - numba
    """Splat the blocks from ``first`` on into ``keys``/``acc`` while they have room for one more.

    Block k's points are ``u[starts[k]:starts[k + 1]]`` (N, 3) in grid cells, ``nrm`` their unit
    normals; each block is summed in ``dense`` (zero, (D^3, 5), D = block + 2 s - 1: the corners
    the block's points reach), then its touched corners are read out (and ``dense`` zeroed).
    Returns (corners written, next block).
    """
    D = block + 2 * s - 1
    inv_s = 1.0 / s
    e = 0
    blk = first
    while blk < len(starts) - 1 and e + D * D * D <= len(keys):
        i0, i1 = starts[blk], starts[blk + 1]
        ox = int(np.floor(u[i0, 0])) // block * block - s + 1  # the block's first corner
        oy = int(np.floor(u[i0, 1])) // block * block - s + 1
        oz = int(np.floor(u[i0, 2])) // block * block - s + 1
        for i in range(i0, i1):
            ux, uy, uz = u[i, 0], u[i, 1], u[i, 2]
            nx, ny, nz = nrm[i, 0], nrm[i, 1], nrm[i, 2]
            d = nx * ux + ny * uy + nz * uz
            bx, by, bz = int(np.floor(ux)), int(np.floor(uy)), int(np.floor(uz))
            for ix in range(bx - s + 1, bx + s + 1):
                wx = 1.0 - abs(ix - ux) * inv_s
                if wx <= 0.0:
                    continue
                for iy in range(by - s + 1, by + s + 1):
                    wy = wx * (1.0 - abs(iy - uy) * inv_s)
                    if wy <= 0.0:
                        continue
                    row = ((ix - ox) * D + (iy - oy)) * D - oz
                    for iz in range(bz - s + 1, bz + s + 1):
                        w = wy * (1.0 - abs(iz - uz) * inv_s)
                        if w <= 0.0:
                            continue
                        r = row + iz
                        dense[r, 0] += w
                        dense[r, 1] += w * nx
                        dense[r, 2] += w * ny
                        dense[r, 3] += w * nz
                        dense[r, 4] += w * d
        for j in range(D * D * D):
            if dense[j, 0] <= 0.0:
                continue
            keys[e] = _pack(ox + j // (D * D), oy + (j // D) % D, oz + j % D)
            for q in range(5):
                acc[e, q] = dense[j, q]
                dense[j, q] = 0.0
            e += 1
        blk += 1
    return e, blk


def splat(u: np.ndarray, normals: np.ndarray, s: int) -> tuple[np.ndarray, np.ndarray]:
    """Tent-weighted sums of the points' tangent planes at the grid corners.

    Args:
        u: (N, 3) points in grid cells (position / cell, about the grid's corner 0).
        normals: (N, 3) unit normals.
        s: tent half-width, cells (a point reaches the (2 s)^3 corners around it).

    Returns:
        (corner keys (C,) ascending (:func:`muqi_graph.voxel_keys.pack_keys` of the corner's
        indices), sums (C, 5): W = sum w, sum w n (3), sum w n.u), with w the trilinear tent
        weight of a point at the corner; the field at corner c is (sum w n . c - sum w n.u) / W,
        in cells. The same points in the same order give the same sums, bit for bit.
    """
    B = _SPLAT_BLOCK
    blocks = pack_keys(np.floor(u).astype(np.int64) // B)  # as the kernel finds a block's origin
    order = np.argsort(blocks, kind="stable")
    sb = blocks[order]
    starts = np.r_[0, np.nonzero(sb[1:] != sb[:-1])[0] + 1, len(sb)].astype(np.int64)
    u, normals = np.ascontiguousarray(u[order]), np.ascontiguousarray(normals[order])
    D = B + 2 * s - 1
    dense = np.zeros((D**3, 5))
    size = max(_SPLAT_BUFFER, D**3)
    keys, acc = np.empty(size, np.int64), np.empty((size, 5))
    key_parts, acc_parts = [], []
    blk = 0
    while blk < len(starts) - 1:
        e, blk = _splat_kernel(u, normals, starts, s, B, blk, dense, keys, acc)
        key_parts.append(keys[:e].copy())
        acc_parts.append(acc[:e].copy())
    del keys, acc, dense
    k = np.concatenate(key_parts)
    a = np.concatenate(acc_parts)
    del key_parts, acc_parts
    # a corner reached from two blocks: summed. Each block's keys ascend, so the stable sort
    # (timsort) merges runs; the sums add in the input's order, as np.bincount did (bit for bit).
    order = np.argsort(k, kind="stable")
    sk = k[order]
    n = int(np.count_nonzero(sk[1:] != sk[:-1])) + 1 if len(sk) else 0
    del sk
    uk, sums = np.empty(n, np.int64), np.empty((n, 5))
    _sum_sorted(k, a, order, uk, sums)
    return uk, sums


@numba.njit(cache=True, nogil=True)
def _sum_sorted(
    k: np.ndarray, a: np.ndarray, order: np.ndarray, uk: np.ndarray, sums: np.ndarray
) -> int:  # pragma: no cover - numba
    """Rows of ``a`` (N, C) summed per key of ``k`` (N,) in the order ``order`` (a stable
    argsort of ``k``), each sum from 0.0 in input order; the keys into ``uk``, the sums into
    ``sums``. Returns the number of keys."""
    n = -1
    for i in range(len(order)):
        o = order[i]
        if n < 0 or k[o] != uk[n]:
            n += 1
            uk[n] = k[o]
            for q in range(a.shape[1]):
                sums[n, q] = 0.0
        for q in range(a.shape[1]):
            sums[n, q] += a[o, q]
    return n + 1


@numba.njit(cache=True, nogil=True)
def _vertices_kernel(
    keys: np.ndarray,
    f: np.ndarray,
    table: np.ndarray,
    index: np.ndarray,
    vid: np.ndarray,
    vpos: np.ndarray,
) -> int:  # pragma: no cover - numba
    """Surface nets' vertices: the cell whose lowest corner is ``keys[j]`` gets vertex ``vid[j]``
    (else -1) when its 8 corners all have a value in ``f`` and not all the same sign; ``vpos``
    its position, cells: the mean of the zero crossings on its 12 edges. Returns the count."""
    nv = 0
    val = np.zeros(8)
    for j in range(len(keys)):
        k = keys[j]
        x = ((k >> (2 * BITS)) & MASK) - OFFSET
        y = ((k >> BITS) & MASK) - OFFSET
        z = (k & MASK) - OFFSET
        ok = True
        neg = 0
        for q in range(4):  # corners q and q + 4 at (q & 1, q >> 1, 0 and 1): keys k', k' + 1
            cq = j if q == 0 else index[_slot(table, _pack(x + (q & 1), y + (q >> 1), z))]
            if cq < 0 or cq + 1 >= len(keys) or keys[cq + 1] != keys[cq] + 1:
                ok = False
                break
            val[q] = f[cq]
            val[q + 4] = f[cq + 1]
            if val[q] < 0.0:
                neg += 1
            if val[q + 4] < 0.0:
                neg += 1
        if not ok or neg == 0 or neg == 8:
            continue
        px = py = pz = 0.0
        m = 0
        for a in range(8):
            for axis in range(3):  # the edges from corner a toward +x, +y, +z
                bit = 1 << axis
                if a & bit:
                    continue
                fa, fb = val[a], val[a | bit]
                if (fa < 0.0) == (fb < 0.0):
                    continue
                t = fa / (fa - fb)
                cx, cy, cz = float(a & 1), float((a >> 1) & 1), float(a >> 2)
                if axis == 0:
                    cx += t
                elif axis == 1:
                    cy += t
                else:
                    cz += t
                px += cx
                py += cy
                pz += cz
                m += 1
        vid[j] = nv
        vpos[nv, 0] = x + px / m
        vpos[nv, 1] = y + py / m
        vpos[nv, 2] = z + pz / m
        nv += 1
    return nv


@numba.njit(cache=True, nogil=True)
def _quads_kernel(
    keys: np.ndarray,
    f: np.ndarray,
    own: np.ndarray,
    table: np.ndarray,
    index: np.ndarray,
    vid: np.ndarray,
    tri: np.ndarray,
) -> int:  # pragma: no cover - numba
    """Surface nets' faces: each edge from an ``own``-ed corner toward +x, +y or +z whose sign
    changes joins the vertices of its 4 cells, as two triangles facing +f, into ``tri``. Returns
    the count of triangles."""
    nt = 0
    v = np.zeros(4, np.int64)
    o = np.zeros(3, np.int64)
    for j in range(len(keys)):
        if not own[j]:
            continue
        k = keys[j]
        x = ((k >> (2 * BITS)) & MASK) - OFFSET
        y = ((k >> BITS) & MASK) - OFFSET
        z = (k & MASK) - OFFSET
        for a in range(3):
            if a == 2:  # the corner above is the next key
                jb = j + 1 if j + 1 < len(keys) and keys[j + 1] == k + 1 else -1
            else:
                jb = index[_slot(table, _pack(x + (a == 0), y + (a == 1), z))]
            if jb < 0 or (f[j] < 0.0) == (f[jb] < 0.0):
                continue
            # the 4 cells around the edge: offsets (0, 0), (-1, 0), (-1, -1), (0, -1) along the
            # other two axes b, d (cyclic after a): counter-clockwise about +a. A cell one step
            # down in z is the previous key.
            b, d = (a + 1) % 3, (a + 2) % 3
            good = True
            for q in range(4):
                o[0] = o[1] = o[2] = 0
                if q == 1 or q == 2:
                    o[b] = -1
                if q == 2 or q == 3:
                    o[d] = -1
                if q == 0:
                    jc = j
                elif o[0] == 0 and o[1] == 0:  # only down in z
                    jc = j - 1 if j > 0 and keys[j - 1] == k - 1 else -1
                else:
                    jc = index[_slot(table, _pack(x + o[0], y + o[1], z + o[2]))]
                if jc < 0 or vid[jc] < 0:
                    good = False
                    break
                v[q] = vid[jc]
            if not good:
                continue
            if f[j] < 0.0:  # f rises along +a: the quad as ordered faces +a
                tri[nt, 0], tri[nt, 1], tri[nt, 2] = v[0], v[1], v[2]
                tri[nt + 1, 0], tri[nt + 1, 1], tri[nt + 1, 2] = v[0], v[2], v[3]
            else:
                tri[nt, 0], tri[nt, 1], tri[nt, 2] = v[0], v[2], v[1]
                tri[nt + 1, 0], tri[nt + 1, 1], tri[nt + 1, 2] = v[0], v[3], v[2]
            nt += 2
    return nt


def key_table(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Open-addressing hash table of distinct int64 ``keys`` (K,): (table, index), each of a
    power-of-two length at least 2 K, -1 where empty; ``index[_slot(table, key)]`` is the
    position of ``key`` in ``keys``, or -1 where it is absent."""
    cap = 16
    while cap < 2 * len(keys):
        cap <<= 1
    table, index = np.full(cap, -1, np.int64), np.full(cap, -1, np.int64)
    _fill_table(np.ascontiguousarray(keys, dtype=np.int64), table, index)
    return table, index


def surface_nets(
    keys: np.ndarray, f: np.ndarray, own: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface nets of the sparse field ``f`` (C,) at the ascending corner ``keys`` (C,).

    A cell (named by its lowest corner) whose 8 corners all have a value and not all the same
    sign gets one vertex, at the mean of the zero crossings on its edges. Each edge from an
    ``own``-ed (C,) corner toward +x, +y or +z whose sign changes makes a quad of the vertices of
    its 4 cells (two triangles, facing the side where f > 0).

    Returns:
        (vertex cell keys (V,) ascending, vertex positions (V, 3) in grid cells, triangles
        (T, 3) int64 into the vertices).
    """
    table, index = key_table(keys)
    vid = np.full(len(keys), -1, np.int64)
    vpos = np.empty((len(keys), 3))
    nv = _vertices_kernel(keys, f, table, index, vid, vpos)
    # an edge is one of the 12 of each of its 4 cells, all with vertices: at most 3 quads per vertex
    tri = np.empty((6 * nv, 3), np.int64)
    nt = _quads_kernel(keys, f, own, table, index, vid, tri)
    return keys[vid >= 0], vpos[:nv].copy(), tri[:nt].copy()


@numba.njit(cache=True, nogil=True)
def _near_kernel(
    q: np.ndarray,
    p: np.ndarray,
    lo: np.ndarray,
    cell: float,
    ckeys: np.ndarray,
    starts: np.ndarray,
    radius: float,
    near: np.ndarray,
) -> None:  # pragma: no cover - numba
    """``near[i]``: some point of ``p`` (P, 3), sorted by cell (cell c's points
    ``starts[c]:starts[c + 1]``, its key ``ckeys[c]`` ascending, cells of edge ``cell`` about
    ``lo``), lies within ``radius`` (<= ``cell``) of ``q[i]``. The distance is the square root of
    (dx^2 + dy^2) + dz^2, as scipy's cKDTree computes it. The own cell is searched first."""
    nc = ckeys.shape[0]
    for i in range(q.shape[0]):
        x = int(np.floor((q[i, 0] - lo[0]) / cell))
        y = int(np.floor((q[i, 1] - lo[1]) / cell))
        z = int(np.floor((q[i, 2] - lo[2]) / cell))
        found = False
        for t in range(28):  # t = 0: the own cell; then the 27 of the block, the own skipped
            o = 13 if t == 0 else t - 1
            if t > 0 and o == 13:
                continue
            key = _pack(x + o // 9 - 1, y + (o // 3) % 3 - 1, z + o % 3 - 1)
            c = np.searchsorted(ckeys, key)
            if c >= nc or ckeys[c] != key:
                continue
            for j in range(starts[c], starts[c + 1]):
                d0 = p[j, 0] - q[i, 0]
                d1 = p[j, 1] - q[i, 1]
                d2 = p[j, 2] - q[i, 2]
                if np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= radius:
                    found = True
                    break
            if found:
                break
        near[i] = found


def near_mask(queries: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """True for the ``queries`` (Q, 3), m, with a point of ``points`` (P, 3), m, within
    ``radius`` m (distance <= radius).

    The same answer as ``cKDTree(points).query(queries, distance_upper_bound=...)`` compared with
    ``radius`` (the same distance arithmetic), found by binning the points in cells a little
    larger than the radius and searching a query's cell and the 26 around it until one point is
    near enough: building the k-d tree and querying it was a third of each mesh tile's time.
    """
    near = np.zeros(len(queries), dtype=bool)
    if len(queries) == 0 or len(points) == 0:
        return near
    p = np.ascontiguousarray(points, dtype=np.float64)
    cell = float(radius) * 1.001  # a neighbour within the radius is at most one cell away
    lo = p.min(axis=0) - cell
    keys = pack_keys(np.floor((p - lo) / cell).astype(np.int64))
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    first = np.r_[True, sk[1:] != sk[:-1]]
    starts = np.r_[np.nonzero(first)[0], len(sk)].astype(np.int64)
    _near_kernel(
        np.ascontiguousarray(queries, dtype=np.float64),
        p[order],
        lo,
        cell,
        sk[first],
        starts,
        float(radius),
        near,
    )
    return near


def _sdf_piece(
    points: np.ndarray,
    normals: np.ndarray,
    cfg: ReconConfig,
    core: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Surface nets of the splatted signed distance of one piece of the cloud.

    Args:
        points: (P, 3) cloud points, m, about the mesh's shift (the grid's corner 0 is there).
        normals: (P, 3) unit normals, toward the sensor.
        cfg: ``mesh_resolution`` (cell, m), ``mesh_kernel_cells``, ``support_distance``.
        core: (4,) xmin, ymin, xmax, ymax, m: only the edges whose lowest corner lies there make
            triangles (the tiles' cores partition the plane); None: all.

    Returns:
        (vertex cell keys (V,) ascending, vertices (V, 3) m about the shift, triangles (T, 3)
        int64, stats). Vertices farther than ``support_distance`` from the points are dropped
        with their triangles; a vertex is named by its cell, so the same cell in two pieces
        (same points around it) is the same vertex.
    """
    h = cfg.mesh_resolution
    keys, acc = splat(points / h, np.asarray(normals, dtype=np.float64), cfg.mesh_kernel_cells)
    ijk = unpack_keys(keys)
    f = (np.einsum("ij,ij->i", acc[:, 1:4], ijk) - acc[:, 4]) / acc[:, 0]
    if core is None:
        own = np.ones(len(keys), dtype=bool)
    else:
        xy = ijk[:, :2] * h
        own = np.all(xy >= core[:2], axis=1) & np.all(xy < core[2:], axis=1)
    del acc, ijk
    vkey, vpos, tri = surface_nets(keys, f, own)
    del keys, f, own
    v = vpos * h
    stats = {"grid_vertices": int(len(v)), "grid_triangles": int(len(tri)), "trimmed_support": 0}
    if len(tri):
        far = ~near_mask(v, points, cfg.support_distance)
        stats["trimmed_support"] = int(far.sum())
        tri = tri[~far[tri].any(axis=1)]
    used = np.zeros(len(v), dtype=bool)
    used[tri.ravel()] = True
    remap = np.cumsum(used) - 1
    return vkey[used], v[used], remap[tri], stats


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


def sdf_tiles(
    points: np.ndarray, size: float, margin: float, reach: float
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Square xy tiles of edge ``size`` (m) for the ``sdf`` mesh: for each tile with a point
    within ``reach`` of its core, (indices of the points within ``margin`` of the core, (4,) core
    bounds xmin, ymin, xmax, ymax). The outer tiles' cores reach to infinity, so the cores
    partition the plane and every grid edge near a point is in exactly one of them."""
    x, y = points[:, 0], points[:, 1]
    lo = np.array([x.min(), y.min()])
    n = np.maximum(np.ceil((np.array([x.max(), y.max()]) - lo) / size), 1).astype(int)
    out = []
    for ix in range(n[0]):
        # the points of this column of tiles first, then each tile's among them
        x0 = -np.inf if ix == 0 else lo[0] + size * ix
        x1 = np.inf if ix == n[0] - 1 else lo[0] + size * (ix + 1)
        col = np.nonzero((x >= x0 - margin) & (x <= x1 + margin))[0]
        xc, yc = x[col], y[col]
        for iy in range(n[1]):
            y0 = -np.inf if iy == 0 else lo[1] + size * iy
            y1 = np.inf if iy == n[1] - 1 else lo[1] + size * (iy + 1)
            sel = (yc >= y0 - margin) & (yc <= y1 + margin)
            reached = (
                (xc[sel] >= x0 - reach)
                & (xc[sel] < x1 + reach)
                & (yc[sel] >= y0 - reach)
                & (yc[sel] < y1 + reach)
            )
            if reached.any():
                out.append((col[sel], np.array([x0, y0, x1, y1])))
    return out


def _sdf_mesh(local: np.ndarray, normals: np.ndarray, cfg: ReconConfig) -> tuple:
    """``sdf`` mesh of the whole cloud (about the shift), per ``mesh_tile_size`` tile when larger:
    (vertices (V, 3), triangles (T, 3) int64, stats). The tiles' vertices are welded by cell."""
    size = cfg.mesh_tile_size
    extent = local[:, :2].max(axis=0) - local[:, :2].min(axis=0)
    stats: dict = {"cell": cfg.mesh_resolution}
    if size <= 0 or np.all(extent <= size):
        _, v, t, piece = _sdf_piece(local, normals, cfg)
        stats.update(piece, tiles=1)
        return v, t, stats
    # an edge's quad has vertices 1 cell beyond it, their cells' corners 1 more, and those
    # corners' values come from points up to mesh_kernel_cells cells away; the trimming looks
    # support_distance from the vertices: the halo holds all of that
    reach = (cfg.mesh_kernel_cells + 3) * cfg.mesh_resolution
    margin = reach + cfg.support_distance
    keys, verts, tris = [], [], []
    offset = 0
    agg = {"grid_vertices": 0, "grid_triangles": 0, "trimmed_support": 0}
    parts = sdf_tiles(local, size, margin, reach)
    for idx, core in parts:
        k, v, t, piece = _sdf_piece(local[idx], normals[idx], cfg, core)
        for name in agg:
            agg[name] += piece[name]
        keys.append(k)
        verts.append(v)
        tris.append(t + offset)
        offset += len(v)
    allkeys = np.concatenate(keys)
    _, first, inverse = np.unique(allkeys, return_index=True, return_inverse=True)
    v = np.concatenate(verts)[first]
    t = inverse.ravel()[np.concatenate(tris)]
    stats.update(agg, tiles=len(parts))
    return v, t, stats


def build_mesh(points: np.ndarray, normals: np.ndarray, cfg: ReconConfig) -> MeshResult:
    """Mesh of the cloud ``points`` (P, 3) with oriented ``normals`` (P, 3) (method from ``cfg``).

    The cloud is shifted to its centroid first (the grid's and Poisson octree's numbers stay
    small) and the mesh shifted back. Both ``sdf`` and Poisson run per xy tile of
    ``mesh_tile_size`` m when the cloud is larger than one tile: memory then follows the tile, not
    the mine.

    ``sdf``: each tile takes the points within ``mesh_kernel_cells + 3`` cells and
    ``support_distance`` of its core (all that its field and trimming see), makes the quads of the
    grid edges in its core, and the tiles' vertices (one per grid cell, the same in both tiles at
    a seam) are welded into one mesh; small components are dropped over the whole mesh.

    Poisson: each tile solves with ``mesh_tile_overlap`` m of neighbouring points (so that the
    surface at its edge is as well supported as inside) and keeps the triangles whose centroid
    lies in it (the cell stays ``mesh_resolution``); the tiles' meshes are concatenated (their
    seams are not welded) and small components are dropped per tile.
    """
    if len(points) < 10:
        return MeshResult(
            np.zeros((0, 3)),
            np.zeros((0, 3), np.int32),
            {"method": cfg.mesh_method, "skipped": "too few points"},
        )
    shift = np.floor(points.mean(axis=0))
    local = points - shift
    stats: dict = {"method": cfg.mesh_method}
    if cfg.mesh_method == "sdf":
        v, t, piece = _sdf_mesh(local, normals, cfg)
        stats.update(piece)
        if len(t):
            v, t, n_comp, n_kept = keep_large_components(v, t, cfg.min_component_fraction)
            stats.update(components=n_comp, components_kept=n_kept)
    elif cfg.mesh_method == "poisson":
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
        import open3d as o3d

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
        v, t = np.zeros((0, 3)), np.zeros((0, 3), np.int32)
    stats.update(vertices=int(len(v)), triangles=int(len(t)), watertight=watertight(v, t))
    return MeshResult(v + shift, t, stats)
