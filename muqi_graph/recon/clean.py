"""Cleaning of the beams and of the fused voxels; local surface fit and normals.

* :func:`body_mask` - beams that end on the robot itself, tested in base_link at each beam's own
  time (the trajectory interpolated at the beam's stamp), so a driving, turning robot is handled.
* :func:`fit_surface` - for every voxel, the inverse-variance weighted plane through all the
  beams around it (from the voxel moments of :mod:`muqi_graph.recon.fusion`, tent-weighted over
  a coarse grid); the voxel mean is projected onto that plane where the plane explains the beams
  (this is what averages the range noise: a 1.5 cm voxel holds only a few beams, its
  neighbourhood hundreds). Gives the normals too, oriented toward the mean sensor origin.
* :func:`outlier_mask` - statistical (open3d) and radius outlier removal (open3d's rule, on a
  k-d tree).
* :func:`cluster_mask` - small isolated clusters (26-connectivity of a coarse occupancy grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from muqi_graph.backend.beams import (
    BeamCloud,
    interpolate_poses,
    resolve_interpolation,
    tilt_at,
)
from muqi_graph.backend.ingest import PoseStream, ScanArrays
from muqi_graph.geometry import tilted_beam_in_motor
from muqi_graph.recon.fusion import TRIU, VoxelGrid
from muqi_graph.recon.mesh import _slot, key_table
from muqi_graph.recon.settings import ReconConfig
from muqi_graph.voxel_keys import BITS, MASK, OFFSET, pack_keys, unpack_keys


def points_in_base(points: np.ndarray, t: np.ndarray, poses: PoseStream) -> np.ndarray:
    """(P, 3) beam end points expressed in base_link at each beam's time ``t`` (s)."""
    R, p = interpolate_poses(poses, np.asarray(t, dtype=np.float64))
    return np.einsum("pji,pj->pi", R, np.asarray(points, dtype=np.float64) - p)


def body_mask_base(pb: np.ndarray, cfg: ReconConfig) -> np.ndarray:
    """True for base_link points (P, 3) inside the robot body (cylinder and extra boxes, grown by
    the margin)."""
    m = cfg.body_margin
    r = cfg.body_radius + m
    inside = (
        (pb[:, 0] ** 2 + pb[:, 1] ** 2 <= r * r)
        & (pb[:, 2] <= cfg.body_height + m)
        & (pb[:, 2] >= cfg.body_bottom - m)
    )
    for x0, y0, z0, x1, y1, z1 in cfg.extra_body_boxes:
        inside |= (
            (pb[:, 0] >= x0 - m)
            & (pb[:, 0] <= x1 + m)
            & (pb[:, 1] >= y0 - m)
            & (pb[:, 1] <= y1 + m)
            & (pb[:, 2] >= z0 - m)
            & (pb[:, 2] <= z1 + m)
        )
    return inside


def beams_in_base(
    scans: ScanArrays,
    tilt_t: np.ndarray | None,
    tilt: np.ndarray | None,
    T_base_motor: np.ndarray,
    laser_offset: float,
    beams: BeamCloud,
    idx: np.ndarray | None = None,
) -> np.ndarray:
    """(P, 3) end points of placed ``beams`` (of those at ``idx``, default all) in base_link, m,
    from the scan geometry alone.

    The same arithmetic as :func:`muqi_graph.backend.beams.place_beams` up to base_link (range,
    bearing, the tilt at the beam's time, the motor mount), so no trajectory is interpolated:
    :func:`points_in_base` on placed beams slerps the trajectory at every beam a second time
    (2.0 of the 6.4 s of the basement's fusion stage when profiled). The scan and mount arguments
    are those of ``place_beams``; ``beams`` what it returned for them.
    """
    sel = slice(None) if idx is None else idx
    si, bi, t = beams.scan_index[sel], beams.beam_index[sel], beams.t[sel]
    r = scans.ranges[si, bi].astype(np.float64)
    a = scans.angle_min + bi * scans.angle_increment
    if tilt_t is not None and tilt is not None and len(tilt_t):
        phi = tilt_at(tilt_t, tilt, t, resolve_interpolation(tilt_t, "auto"))
    else:
        phi = np.zeros_like(t)
    c, s = np.cos(phi), np.sin(phi)
    pm = np.stack(tilted_beam_in_motor(r, a, c, s, laser_offset), axis=1)
    return pm @ T_base_motor[:3, :3].T + T_base_motor[:3, 3]


def body_reach(cfg: ReconConfig) -> float:
    """Farthest a point of the robot body (cylinder and extra boxes, grown by the margin) lies
    from base_link's origin, m."""
    m = cfg.body_margin
    z = max(abs(cfg.body_bottom - m), abs(cfg.body_height + m))
    reach = float(np.hypot(cfg.body_radius + m, z))
    for x0, y0, z0, x1, y1, z1 in cfg.extra_body_boxes:
        corner = [max(abs(a - m), abs(b + m)) for a, b in ((x0, x1), (y0, y1), (z0, z1))]
        reach = max(reach, float(np.linalg.norm(corner)))
    return reach


def body_mask(points: np.ndarray, t: np.ndarray, poses: PoseStream, cfg: ReconConfig) -> np.ndarray:
    """True for beams (end ``points`` (P, 3) in the frame of ``poses``, times ``t``) that hit the
    robot."""
    if not cfg.body_filter or len(points) == 0:
        return np.zeros(len(points), dtype=bool)
    return body_mask_base(points_in_base(points, t, poses), cfg)


@dataclass
class SurfaceFit:
    """Per voxel: ``points`` (V, 3) the output position, ``normals`` (V, 3) unit, toward the sensor,
    ``projected`` (V,) whether the voxel mean was moved onto the fitted plane, ``residual`` (V,) rms
    distance of the neighbouring beams to the plane (m), ``support`` (V,) tent-weighted beam
    count."""

    points: np.ndarray
    normals: np.ndarray
    projected: np.ndarray
    residual: np.ndarray
    support: np.ndarray


@numba.njit(cache=True)
def _eig_min(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float
) -> tuple[float, float, float, float]:  # pragma: no cover - numba
    """Smallest eigenvalue and unit eigenvector of a symmetric 3x3 (closed form)."""
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p2 = b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * p1
    pp = np.sqrt(p2 / 6.0)
    if pp < 1e-300:
        return q, 0.0, 0.0, 1.0
    det = (
        b00 * (b11 * b22 - a12 * a12)
        - a01 * (a01 * b22 - a12 * a02)
        + a02 * (a01 * a12 - b11 * a02)
    )
    r = det / (2.0 * pp * pp * pp)
    r = min(1.0, max(-1.0, r))
    l0 = q + 2.0 * pp * np.cos(np.arccos(r) / 3.0 + 2.0 * np.pi / 3.0)
    # eigenvector: the longest cross product of two rows of A - l0 I
    u0, u1, u2 = a00 - l0, a01, a02
    v0, v1, v2 = a01, a11 - l0, a12
    w0, w1, w2 = a02, a12, a22 - l0
    c1 = (u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0)
    c2 = (u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0)
    c3 = (v1 * w2 - v2 * w1, v2 * w0 - v0 * w2, v0 * w1 - v1 * w0)
    n1 = c1[0] * c1[0] + c1[1] * c1[1] + c1[2] * c1[2]
    n2 = c2[0] * c2[0] + c2[1] * c2[1] + c2[2] * c2[2]
    n3 = c3[0] * c3[0] + c3[1] * c3[1] + c3[2] * c3[2]
    if n1 >= n2 and n1 >= n3:
        c, nn = c1, n1
    elif n2 >= n3:
        c, nn = c2, n2
    else:
        c, nn = c3, n3
    if nn <= 0.0:
        return l0, 0.0, 0.0, 1.0
    s = 1.0 / np.sqrt(nn)
    return l0, c[0] * s, c[1] * s, c[2] * s


@numba.njit(cache=True)
def _smallest_eigen_kernel(
    C: np.ndarray, lam: np.ndarray, vec: np.ndarray
) -> None:  # pragma: no cover - numba
    for i in range(C.shape[0]):
        lam[i], vec[i, 0], vec[i, 1], vec[i, 2] = _eig_min(
            C[i, 0, 0], C[i, 0, 1], C[i, 0, 2], C[i, 1, 1], C[i, 1, 2], C[i, 2, 2]
        )


@numba.njit(cache=True)
def _fit_kernel(
    rel: np.ndarray,
    h: float,
    table: np.ndarray,
    index: np.ndarray,
    block: np.ndarray,
    off: np.ndarray,
    normal: np.ndarray,
    lam: np.ndarray,
    noise: np.ndarray,
    sup: np.ndarray,
    wsum: np.ndarray,
) -> None:  # pragma: no cover
    for i in range(rel.shape[0]):
        acc = np.zeros(11)
        ux, uy, uz = rel[i, 0] / h - 0.5, rel[i, 1] / h - 0.5, rel[i, 2] / h - 0.5
        bx, by, bz = np.floor(ux), np.floor(uy), np.floor(uz)
        fx, fy, fz = ux - bx, uy - by, uz - bz
        for dx in range(2):
            for dy in range(2):
                key0 = (
                    ((int(bx) + dx + OFFSET) << (2 * BITS))
                    | ((int(by) + dy + OFFSET) << BITS)
                    | (int(bz) + OFFSET)
                )
                for dz in range(2):
                    j = index[_slot(table, key0 + dz)]
                    if j < 0:
                        continue
                    w = (
                        (fx if dx else 1.0 - fx)
                        * (fy if dy else 1.0 - fy)
                        * (fz if dz else 1.0 - fz)
                    )
                    for c in range(11):
                        acc[c] += w * block[j, c]
        W = acc[0]
        if W <= 0.0:
            off[i] = 0.0
            normal[i, 0], normal[i, 1], normal[i, 2] = 0.0, 0.0, 1.0
            lam[i] = np.inf
            noise[i] = np.inf
            sup[i] = 0.0
            wsum[i] = 0.0
            continue
        mx, my, mz = acc[2] / W, acc[3] / W, acc[4] / W
        l0, nx, ny, nz = _eig_min(
            acc[5] / W - mx * mx,
            acc[6] / W - mx * my,
            acc[7] / W - mx * mz,
            acc[8] / W - my * my,
            acc[9] / W - my * mz,
            acc[10] / W - mz * mz,
        )
        off[i] = (mx - rel[i, 0]) * nx + (my - rel[i, 1]) * ny + (mz - rel[i, 2]) * nz
        normal[i, 0], normal[i, 1], normal[i, 2] = nx, ny, nz
        lam[i] = max(l0, 0.0)
        noise[i] = acc[1] / W
        sup[i] = acc[1]
        wsum[i] = W


def smallest_eigen(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest eigenvalue (V,) and its unit eigenvector (V, 3) of symmetric 3x3 matrices (V, 3, 3).

    Closed form (trigonometric roots of the characteristic cubic, eigenvector from cross products
    of the rows of C - lambda I) in numba: ~20x faster than ``np.linalg.eigh`` on a million
    matrices, which took most of the surface fit's time.
    """
    C = np.ascontiguousarray(C, dtype=np.float64)
    lam = np.empty(len(C))
    vec = np.empty((len(C), 3))
    if len(C):
        _smallest_eigen_kernel(C, lam, vec)
    return lam, vec


def _global_moments(grid: VoxelGrid) -> np.ndarray:
    """(V, 11) per voxel: W, N, sum w p (3), sum w p p^T (6, TRIU order), p about the grid origin.

    About the grid origin (within a few km of every point, see :func:`grid_origin`), float64 keeps
    the covariance of a cell to ~1e-10 m^2, far below the noise variance (~1e-5 m^2).
    """
    c = (unpack_keys(grid.keys) + 0.5) * grid.voxel_size
    w, m1 = grid.weight, grid.m1
    out = np.empty((len(grid), 11))
    out[:, 0] = w
    out[:, 1] = grid.count
    out[:, 2:5] = m1 + w[:, None] * c
    for k, (a, b) in enumerate(TRIU):
        out[:, 5 + k] = (
            grid.m2[:, k] + m1[:, a] * c[:, b] + c[:, a] * m1[:, b] + w * c[:, a] * c[:, b]
        )
    return out


@numba.njit(cache=True)
def _cell_sums_kernel(
    inv: np.ndarray, mom: np.ndarray, sums: np.ndarray
) -> None:  # pragma: no cover - numba
    """``sums[inv[i]] += mom[i]`` in voxel order (as ``np.bincount`` adds)."""
    for i in range(inv.shape[0]):
        c = inv[i]
        for j in range(mom.shape[1]):
            sums[c, j] += mom[i, j]


@numba.njit(cache=True)
def _block_sums_kernel(
    ckeys: np.ndarray, sums: np.ndarray, block: np.ndarray
) -> None:  # pragma: no cover - numba
    """``block[c]`` = the sum of ``sums`` over cell c's 3 x 3 x 3 block (the cells present), the
    27 added in the order dx, dy, dz = -1..1."""
    nc = ckeys.shape[0]
    for c in range(nc):
        k = ckeys[c]
        x = ((k >> (2 * BITS)) & MASK) - OFFSET
        y = ((k >> BITS) & MASK) - OFFSET
        z = (k & MASK) - OFFSET
        for dx in range(-1, 2):
            for dy in range(-1, 2):
                # the three cells along z are consecutive keys: one search finds them
                key0 = (
                    ((x + dx + OFFSET) << (2 * BITS)) | ((y + dy + OFFSET) << BITS) | (z + OFFSET)
                )
                j = np.searchsorted(ckeys, key0 - 1)
                for dz in range(-1, 2):
                    if j >= nc or ckeys[j] != key0 + dz:
                        continue
                    for q in range(sums.shape[1]):
                        block[c, q] += sums[j, q]
                    j += 1


def _cell_sums(grid: VoxelGrid, mom: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Voxel moments summed into cells of size ``h``, then over each cell's 3 x 3 x 3 block.

    Returns (sorted cell keys, (C, 11) block sums): every cell carries the beams within about
    +-1.5 h of its centre, so a voxel mean a few centimetres off the surface (range noise) still
    sees the surface's beams.
    """
    cijk = np.floor((grid.centers - grid.origin) / h).astype(np.int64)
    ckeys, inv = np.unique(pack_keys(cijk), return_inverse=True)
    sums = np.zeros((len(ckeys), mom.shape[1]))
    _cell_sums_kernel(inv.ravel(), np.ascontiguousarray(mom), sums)
    block = np.zeros_like(sums)
    _block_sums_kernel(ckeys, sums, block)
    return ckeys, block


def _tent_fit(
    grid: VoxelGrid, cells: tuple[np.ndarray, np.ndarray], p: np.ndarray, h: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plane fit at ``p`` (V, 3) over the block sums ``cells`` of size ``h``, blended with tent
    weights.

    Returns (offset of p to the plane along the normal (V,), normal (V, 3), lambda_min (V,),
    expected noise variance (V,), beam support (V,), summed inverse variances (V,), 1/m^2).
    """
    ckeys, block = cells
    V = len(p)
    off, lam, noise, sup = np.empty(V), np.empty(V), np.empty(V), np.empty(V)
    wsum = np.empty(V)
    normal = np.empty((V, 3))
    if V:
        # a hash table of the cells: 8 lookups per voxel instead of 4 binary searches over the
        # cells (which took most of the kernel's time on the mine's million voxels)
        table, index = key_table(ckeys)
        _fit_kernel(
            np.ascontiguousarray(p - grid.origin),
            float(h),
            table,
            index,
            np.ascontiguousarray(block),
            off,
            normal,
            lam,
            noise,
            sup,
            wsum,
        )
    return off, normal, lam, noise, sup, wsum


def fit_surface(
    grid: VoxelGrid, cfg: ReconConfig, positions: np.ndarray | None = None
) -> SurfaceFit:
    """Weighted plane through the beams around each voxel; project the voxel means onto it.

    The beams' moments are summed into cells of ``smooth_radius / 1.5`` and over each cell's
    3 x 3 x 3 block (+-``smooth_radius``); at each voxel mean the eight blocks whose centres
    surround it are blended with trilinear (tent) weights, so the neighbourhood is about
    +-``smooth_radius`` (tapering to +-1.7 ``smooth_radius``) and varies smoothly from voxel to
    voxel. The plane is the weighted least-squares one (smallest eigenvector of the weighted
    covariance).
    A fit is accepted when the neighbourhood has ``smooth_min_beams`` beams and the rms
    distance of its beams to the plane exceeds their expected range noise by less than
    ``smooth_max_residual``. The fit is repeated over the neighbourhoods ``smooth_scales`` times
    as wide where it was not accepted or where its plane is known to no better than
    ``smooth_target_std`` (far, sparse, noisy beams); each voxel keeps its widest accepted fit,
    or its mean where none is.
    """
    p = grid.means if positions is None else positions
    mom = _global_moments(grid)
    out = p.copy()
    normals = np.zeros_like(p)
    projected = np.zeros(len(p), dtype=bool)
    residual = np.full(len(p), np.nan)
    support = np.zeros(len(p))
    todo = np.ones(len(p), dtype=bool)
    for scale in cfg.smooth_scales:
        idx = np.nonzero(todo)[0]
        if len(idx) == 0:
            break
        h = cfg.smooth_radius * scale / 1.5
        cells = _cell_sums(grid, mom, h)
        q = p[idx].copy()
        # the tent weights centred on an off-surface voxel favour the beams on its side of the
        # surface; refitting at the projected point removes that bias
        for _ in range(cfg.smooth_iterations):
            off, n, lam0, noise, sup, wsum = _tent_fit(grid, cells, q, h)
            q += np.where(np.isfinite(off), off, 0.0)[:, None] * n
        # the beams' variance about their plane scatters by about noise * sqrt(2 / N) with N
        # beams: that much is allowed (times smooth_noise_allowance) before what is left counts
        # as the surface's own
        k = cfg.smooth_noise_allowance
        with np.errstate(invalid="ignore", divide="ignore"):
            spread = noise * (1.0 + k * np.sqrt(2.0 / np.maximum(sup, 1.0)))
            excess = np.sqrt(np.maximum(np.nan_to_num(lam0 - spread, nan=np.inf), 0.0))
        good = (sup >= cfg.smooth_min_beams) & (excess <= cfg.smooth_max_residual)
        # the weighted plane's std at its centroid: 1 / sqrt(sum of the beams' inverse variances)
        precise = good & (wsum * cfg.smooth_target_std**2 >= 1.0)
        first = scale == cfg.smooth_scales[0]
        set_n = good | first  # the fine fit's normal unless a coarser fit is accepted
        normals[idx[set_n]] = n[set_n]
        residual[idx[set_n]] = np.sqrt(lam0[set_n])
        support[idx[set_n]] = sup[set_n]
        g = idx[good]
        out[g] = q[good]
        projected[g] = True
        todo[idx[precise]] = False
    # orient toward the mean sensor origin of each voxel
    flip = np.einsum("ij,ij->i", grid.sensor_means - out, normals) < 0
    normals[flip] *= -1.0
    return SurfaceFit(out, normals, projected, residual, support)


@numba.njit(cache=True)
def _radius_kernel(
    p: np.ndarray,
    cell: np.ndarray,
    ckeys: np.ndarray,
    starts: np.ndarray,
    radius: float,
    more_than: int,
    keep: np.ndarray,
) -> None:  # pragma: no cover - numba
    """``keep[i]``: more than ``more_than`` of the points ``p`` (P, 3), sorted by their cell of
    edge ``radius`` (``cell`` (P,) index into the ascending ``ckeys``, cell c's points
    ``starts[c]:starts[c + 1]``), point i itself included, lie closer than ``radius`` to point i.
    The own cell is searched first, then the 26 around it (stopping at enough)."""
    r2 = radius * radius
    nc = ckeys.shape[0]
    for i in range(p.shape[0]):
        n = 0
        c0 = cell[i]
        k = ckeys[c0]
        x = ((k >> (2 * BITS)) & MASK) - OFFSET
        y = ((k >> BITS) & MASK) - OFFSET
        z = (k & MASK) - OFFSET
        for t in range(28):  # t = 0: the own cell; then the 27 of the block, the own skipped
            if t == 0:
                c = c0
            else:
                o = t - 1
                if o == 13:
                    continue
                key = (
                    ((x + o // 9 - 1 + OFFSET) << (2 * BITS))
                    | ((y + (o // 3) % 3 - 1 + OFFSET) << BITS)
                    | (z + o % 3 - 1 + OFFSET)
                )
                c = np.searchsorted(ckeys, key)
                if c >= nc or ckeys[c] != key:
                    continue
            for q in range(starts[c], starts[c + 1]):
                d0 = p[q, 0] - p[i, 0]
                d1 = p[q, 1] - p[i, 1]
                d2 = p[q, 2] - p[i, 2]
                if d0 * d0 + d1 * d1 + d2 * d2 < r2:
                    n += 1
            if n > more_than:
                break
        keep[i] = n > more_than


def radius_mask(points: np.ndarray, radius: float, more_than: int) -> np.ndarray:
    """True for the points (P, 3), m, with more than ``more_than`` points (themselves included)
    closer than ``radius`` (m): open3d's ``remove_radius_outlier(more_than, radius)`` rule.

    Points are binned in cells of edge ``radius``, so each one's neighbours are in its own cell
    and the 26 around it; the search stops as soon as there are enough (most points: within their
    own cell).
    """
    keep = np.zeros(len(points), dtype=bool)
    if len(points) == 0:
        return keep
    p = np.ascontiguousarray(points, dtype=np.float64)
    keys = pack_keys(np.floor((p - p.min(axis=0)) / radius).astype(np.int64))
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    first = np.r_[True, sk[1:] != sk[:-1]]
    ckeys = sk[first]
    starts = np.r_[np.nonzero(first)[0], len(sk)].astype(np.int64)
    cell = np.cumsum(first) - 1
    kept = np.zeros(len(p), dtype=bool)
    _radius_kernel(p[order], cell, ckeys, starts, float(radius), int(more_than), kept)
    keep[order] = kept
    return keep


def outlier_mask(points: np.ndarray, cfg: ReconConfig) -> np.ndarray:
    """True for points (P, 3), m, kept by the statistical and radius outlier filters (as
    configured).

    The statistical filter is open3d's. The radius filter keeps the points with more than
    ``radius_outlier_min_points`` points (themselves included) closer than
    ``radius_outlier_radius``, open3d's ``remove_radius_outlier`` rule, with :func:`radius_mask`
    (the same points kept; open3d's counts every neighbour in the radius, which took most of the
    cleaning stage).
    """
    keep = np.ones(len(points), dtype=bool)
    if len(points) < 3 or not (cfg.statistical_outlier or cfg.radius_outlier):
        return keep
    idx = np.arange(len(points))
    if cfg.statistical_outlier and len(idx) > cfg.statistical_neighbors:
        import open3d as o3d

        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[idx]))
        _, ind = pc.remove_statistical_outlier(cfg.statistical_neighbors, cfg.statistical_std_ratio)
        idx = idx[np.asarray(ind, dtype=np.int64)]
    if cfg.radius_outlier and len(idx):
        idx = idx[
            radius_mask(points[idx], cfg.radius_outlier_radius, cfg.radius_outlier_min_points)
        ]
    keep[:] = False
    keep[idx] = True
    return keep


def cluster_labels(points: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of the cells of size ``cell`` occupied by ``points`` (26-connectivity).

    Returns (label per point (P,), points per label).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    origin = points.min(axis=0) - cell
    keys, inv = np.unique(
        pack_keys(np.floor((points - origin) / cell).astype(np.int64)), return_inverse=True
    )
    inv = inv.ravel()
    ijk = unpack_keys(keys)
    rows, cols = [], []
    offsets = [
        (a, b, c)
        for a in (-1, 0, 1)
        for b in (-1, 0, 1)
        for c in (-1, 0, 1)
        if (a, b, c) > (0, 0, 0)
    ]
    for off in offsets:
        k = pack_keys(ijk + np.array(off))
        pos = np.clip(np.searchsorted(keys, k), 0, len(keys) - 1)
        hit = keys[pos] == k
        rows.append(np.nonzero(hit)[0])
        cols.append(pos[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    n = len(keys)
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n))
    _, cell_label = connected_components(graph, directed=False)
    label = cell_label[inv]
    return label, np.bincount(label)


def cluster_mask(points: np.ndarray, cfg: ReconConfig) -> np.ndarray:
    """True for points in clusters of at least ``cluster_min_points`` (always keeps the largest)."""
    if not cfg.cluster_filter or len(points) == 0:
        return np.ones(len(points), dtype=bool)
    label, sizes = cluster_labels(points, cfg.cluster_cell)
    good = sizes >= cfg.cluster_min_points
    good[np.argmax(sizes)] = True
    return good[label]


def open3d_normals(points: np.ndarray, sensors: np.ndarray, k: int) -> np.ndarray:
    """open3d k-NN normals, each flipped toward its sensor position."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(k))
    n = np.asarray(pc.normals).copy()
    flip = np.einsum("ij,ij->i", sensors - points, n) < 0
    n[flip] *= -1.0
    return n
