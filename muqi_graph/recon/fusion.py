"""Voxel fusion: every beam into a sparse voxel grid, keeping per voxel what the later steps need.

Per occupied voxel we keep the beam count, the sum of the beams' weights (inverse range variance,
see :meth:`ReconConfig.range_sigma`), the weighted first and second moments of the beam end
points *about the voxel centre* (so they stay small numbers and lose no precision far from the
grid origin) and the mean sensor origin (to orient normals). The weighted mean is the
maximum-likelihood position of the beams in the voxel; the second moments let
:mod:`muqi_graph.recon.clean` fit the local surface through all the *beams* around a voxel, not
only through the voxel means, without keeping the beams.

Vectorised numpy: voxel indices are packed into one int64 key (21 bits per axis about a grid
origin, i.e. +-15.7 km at 1.5 cm), grouped with ``np.unique`` and summed with ``np.bincount``.
Chunks are fused separately and merged the same way, so peak memory follows the chunk, not the
mission.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.voxel_keys import pack_keys, unpack_keys

# upper triangle of a symmetric 3x3 in the order xx, xy, xz, yy, yz, zz
TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@dataclass
class VoxelGrid:
    """Fused voxels, sorted by key.

    ``origin`` (3,) m and ``voxel_size`` m define the grid: voxel (i, j, k) spans
    ``origin + voxel_size * [i, i+1)`` etc. Per voxel: ``keys`` (V,) int64, ``count`` (V,) int64
    beams, ``weight`` (V,) sum of beam weights (1/m^2), ``m1`` (V, 3) sum of w (p - c),
    ``m2`` (V, 6) sum of w (p - c)(p - c)^T (upper triangle, :data:`TRIU` order) with c the
    voxel centre, ``origin_sum`` (V, 3) sum of the beams' sensor origins (m, unweighted).
    """

    origin: np.ndarray
    voxel_size: float
    keys: np.ndarray
    count: np.ndarray
    weight: np.ndarray
    m1: np.ndarray
    m2: np.ndarray
    origin_sum: np.ndarray

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def centers(self) -> np.ndarray:
        """(V, 3) voxel centres, m."""
        return self.origin + (unpack_keys(self.keys) + 0.5) * self.voxel_size

    @property
    def means(self) -> np.ndarray:
        """(V, 3) weighted mean beam end point of each voxel, m."""
        return self.centers + self.m1 / self.weight[:, None]

    @property
    def sensor_means(self) -> np.ndarray:
        """(V, 3) mean sensor origin of the beams of each voxel, m."""
        return self.origin_sum / self.count[:, None]

    def subset(self, keep: np.ndarray) -> VoxelGrid:
        """The voxels selected by a boolean mask or index array (order kept)."""
        return VoxelGrid(
            self.origin,
            self.voxel_size,
            self.keys[keep],
            self.count[keep],
            self.weight[keep],
            self.m1[keep],
            self.m2[keep],
            self.origin_sum[keep],
        )

    @property
    def nbytes(self) -> int:
        """Bytes held by the per-voxel arrays (keys, counts, weights, moments, origins)."""
        return sum(
            a.nbytes
            for a in (self.keys, self.count, self.weight, self.m1, self.m2, self.origin_sum)
        )


def empty_grid(origin: np.ndarray, voxel_size: float) -> VoxelGrid:
    """A grid with no voxels at ``origin`` (3,) m with ``voxel_size`` m (arrays of length 0)."""
    z = np.zeros
    return VoxelGrid(
        np.asarray(origin, dtype=np.float64),
        float(voxel_size),
        z(0, np.int64),
        z(0, np.int64),
        z(0),
        z((0, 3)),
        z((0, 6)),
        z((0, 3)),
    )


def grid_origin(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """A grid origin near ``points`` on a multiple of 1 m (stable across chunks and runs)."""
    if len(points) == 0:
        return np.zeros(3)
    return np.floor(np.median(points, axis=0))


def _group_sum(inverse: np.ndarray, n: int, values: np.ndarray) -> np.ndarray:
    """Sum the rows of ``values`` (P,) or (P, C) into ``n`` groups."""
    if values.ndim == 1:
        return np.bincount(inverse, weights=values, minlength=n)
    return np.stack(
        [np.bincount(inverse, weights=values[:, c], minlength=n) for c in range(values.shape[1])],
        axis=1,
    )


def fuse_points(
    points: np.ndarray,
    origins: np.ndarray,
    weights: np.ndarray,
    origin: np.ndarray,
    voxel_size: float,
) -> VoxelGrid:
    """Fuse beams into a sparse voxel grid.

    Args:
        points: beam end points (P, 3), m, in the frame of ``origin``.
        origins: sensor origin of each beam (P, 3), m.
        weights: weight of each beam (P,), 1/m^2 (inverse range variance).
        origin: grid origin (3,), m (use the same for every chunk of one mission).
        voxel_size: m.
    """
    origin = np.asarray(origin, dtype=np.float64)
    if len(points) == 0:
        return empty_grid(origin, voxel_size)
    rel = (np.asarray(points, dtype=np.float64) - origin) / voxel_size
    ijk = np.floor(rel).astype(np.int64)
    keys, inverse = np.unique(pack_keys(ijk), return_inverse=True)
    inverse = inverse.ravel()
    n = len(keys)
    local = (rel - ijk - 0.5) * voxel_size  # about the voxel centre, m
    w = np.asarray(weights, dtype=np.float64)
    wl = local * w[:, None]
    m2 = np.stack([wl[:, a] * local[:, b] for a, b in TRIU], axis=1)
    return VoxelGrid(
        origin,
        float(voxel_size),
        keys,
        np.bincount(inverse, minlength=n).astype(np.int64),
        _group_sum(inverse, n, w),
        _group_sum(inverse, n, wl),
        _group_sum(inverse, n, m2),
        _group_sum(inverse, n, np.asarray(origins, dtype=np.float64)),
    )


def merge_grids(grids: list[VoxelGrid]) -> VoxelGrid:
    """Sum grids of the same origin and voxel size (chunks of one mission)."""
    grids = [g for g in grids if len(g)]
    if not grids:
        raise ValueError("no voxels to merge")
    if len(grids) == 1:
        return grids[0]
    g0 = grids[0]
    for g in grids[1:]:
        if g.voxel_size != g0.voxel_size or not np.array_equal(g.origin, g0.origin):
            raise ValueError("grids differ in origin or voxel size")
    keys, inverse = np.unique(np.concatenate([g.keys for g in grids]), return_inverse=True)
    inverse = inverse.ravel()
    n = len(keys)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(g, name) for g in grids])

    return VoxelGrid(
        g0.origin,
        g0.voxel_size,
        keys,
        np.bincount(inverse, weights=cat("count"), minlength=n).astype(np.int64),
        _group_sum(inverse, n, cat("weight")),
        _group_sum(inverse, n, cat("m1")),
        _group_sum(inverse, n, cat("m2")),
        _group_sum(inverse, n, cat("origin_sum")),
    )


class VoxelAccumulator:
    """Fuse a mission chunk by chunk: ``add`` beams, then ``result``.

    Partial grids are merged whenever their total size exceeds the newest one's by a factor, so
    memory stays near the size of the final grid plus one chunk.
    """

    def __init__(self, voxel_size: float, origin: np.ndarray | None = None) -> None:
        self.voxel_size = float(voxel_size)
        self.origin = None if origin is None else np.asarray(origin, dtype=np.float64)
        self._parts: list[VoxelGrid] = []
        self.beams = 0

    def add(self, points: np.ndarray, origins: np.ndarray, weights: np.ndarray) -> None:
        """Fuse a chunk of beams (end points (P, 3), sensor origins (P, 3), weights (P,))."""
        if len(points) == 0:
            return
        if self.origin is None:
            self.origin = grid_origin(points, self.voxel_size)
        self._parts.append(fuse_points(points, origins, weights, self.origin, self.voxel_size))
        self.beams += len(points)
        if len(self._parts) > 1 and sum(len(p) for p in self._parts[:-1]) < 4 * len(
            self._parts[-1]
        ):
            self._parts = [merge_grids(self._parts)]
        elif len(self._parts) > 8:
            self._parts = [merge_grids(self._parts)]

    @property
    def merged(self) -> bool:
        """Whether the voxels are in one part (then :attr:`voxels` is exact)."""
        return len(self._parts) <= 1

    @property
    def voxels(self) -> int:
        """Voxels held now (the parts' sum: at least the merged grid's count)."""
        return sum(len(p) for p in self._parts)

    def result(self) -> VoxelGrid:
        """The merged grid; the accumulator keeps it as its only part (no second copy)."""
        if not self._parts:
            return empty_grid(np.zeros(3) if self.origin is None else self.origin, self.voxel_size)
        self._parts = [merge_grids(self._parts)]
        return self._parts[0]

    def take(self) -> VoxelGrid:
        """The merged grid, handed over: the accumulator forgets it (so it can be freed by the
        taker)."""
        g = self.result()
        self._parts = []
        return g


def moments_about(
    grid: VoxelGrid, idx: np.ndarray, ref: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weight (N,), first (N, 3) and second (N, 3, 3) moments of voxels ``idx`` about points ``ref``
    (N, 3)."""
    w = grid.weight[idx]
    m1 = grid.m1[idx]
    d = (
        grid.origin + (unpack_keys(grid.keys[idx]) + 0.5) * grid.voxel_size - ref
    )  # voxel centre - ref
    M = np.empty((len(idx), 3, 3))
    for c, (a, b) in enumerate(TRIU):
        v = grid.m2[idx, c] + m1[:, a] * d[:, b] + d[:, a] * m1[:, b] + w * d[:, a] * d[:, b]
        M[:, a, b] = v
        M[:, b, a] = v
    return w, m1 + w[:, None] * d, M
