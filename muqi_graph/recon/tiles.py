"""Spatial xy tiles of the fused voxels, so the per-voxel stages work on one tile at a time.

The surface fit and the outlier filter only look at a voxel's neighbourhood (the fit at most
~0.25 m, the radius filter ``radius_outlier_radius``), so they can run on one tile's voxels plus
a margin (its *halo*) and give, for the tile's own voxels (its *core*), what they would give on the
whole grid. Every voxel lies in exactly one core (its centre's xy in ``[lo, hi)``), so the
concatenated cores hold each voxel once: no gaps, no duplicates at the seams.

Tiles start as a regular xy grid of ``tile_size`` m; a tile whose halo holds more than
``max_voxels`` voxels is split into four (down to ``min_size``), so the work of the largest tile
is bounded by a voxel count, not by how many laps the robot drove over the same floor.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np


@dataclass
class Tile:
    """One tile: ``lo``/``hi`` (2,) xy corners of its core, m; ``halo`` (H,) sorted indices of the
    voxels within ``margin`` of the core (core included); ``core`` (H,) bool: which of them are the
    core's."""

    lo: np.ndarray
    hi: np.ndarray
    halo: np.ndarray
    core: np.ndarray


def in_box(xy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: the points (N, >=2) whose x, y lie in [lo, hi) (2,) m."""
    # column by column: np.all over the (N, 2) comparisons' rows took most of the tiling's time
    x, y = xy[:, 0], xy[:, 1]
    return (x >= lo[0]) & (x < hi[0]) & (y >= lo[1]) & (y < hi[1])


def xy_tiles(
    xy: np.ndarray, tile_size: float, margin: float, max_voxels: int = 0, min_size: float = 0.0
) -> Iterator[Tile]:
    """Tiles covering the points ``xy`` (V, 2), m, each with its halo of ``margin`` m.

    Args:
        xy: (V, 2) voxel centres' xy, m.
        tile_size: edge of the first-level tiles, m (``<= 0``: one tile holding everything).
        margin: halo width, m (must be below ``tile_size``: halos come from the 8 neighbour tiles).
        max_voxels: split a tile into four while its halo holds more (0: never split).
        min_size: do not split tiles below this edge, m.
    """
    xy = np.asarray(xy, dtype=np.float64)
    if len(xy) == 0:
        return
    if tile_size <= 0:
        everything = np.arange(len(xy))
        yield Tile(xy.min(axis=0), xy.max(axis=0) + 1.0, everything, np.ones(len(xy), dtype=bool))
        return
    if margin >= tile_size:
        raise ValueError("tile margin must be below the tile size")
    origin = np.floor(xy.min(axis=0) / tile_size) * tile_size
    ij = np.floor((xy - origin) / tile_size).astype(np.int64)
    ncol = int(ij[:, 1].max()) + 3
    key = (ij[:, 0] + 1) * ncol + (ij[:, 1] + 1)
    order = np.argsort(key, kind="stable")
    skey = key[order]
    for k in np.unique(skey):
        i, j = divmod(int(k), ncol)
        lo = origin + np.array([i - 1, j - 1]) * tile_size
        hi = lo + tile_size
        parts = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                kk = (i + di) * ncol + (j + dj)
                a, b = np.searchsorted(skey, kk), np.searchsorted(skey, kk, side="right")
                if b > a:
                    parts.append(order[a:b])
        cand = np.sort(np.concatenate(parts))
        halo = cand[in_box(xy[cand], lo - margin, hi + margin)]
        yield from _split(xy, lo, hi, halo, margin, max_voxels, min_size)


def _split(
    xy: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    halo: np.ndarray,
    margin: float,
    max_voxels: int,
    min_size: float,
) -> Iterator[Tile]:
    """The tile [lo, hi), split into quarters while its halo holds more than ``max_voxels``."""
    core = in_box(xy[halo], lo, hi)
    if not core.any():
        return
    half = (hi - lo) / 2
    if max_voxels <= 0 or len(halo) <= max_voxels or np.any(half < max(min_size, margin)):
        yield Tile(lo, hi, halo, core)
        return
    for dx in (0, 1):
        for dy in (0, 1):
            clo = lo + half * np.array([dx, dy])
            chi = clo + half
            sub = halo[in_box(xy[halo], clo - margin, chi + margin)]
            yield from _split(xy, clo, chi, sub, margin, max_voxels, min_size)
