"""int64 keys of integer voxel indices: one sortable number per voxel, for numpy's unique and
searchsorted."""

from __future__ import annotations

import numpy as np

from muqi_graph.errors import EstimationError

BITS = 21
OFFSET = 1 << (BITS - 1)
MASK = (1 << BITS) - 1


def pack_keys(ijk: np.ndarray) -> np.ndarray:
    """int64 keys of integer voxel indices (V, 3) (each within +-2^20).

    Raises:
        EstimationError: an index outside +-2^20 voxels about the grid origin (the map is too
            large for its voxel size, or a pose went astray).
    """
    ijk = np.asarray(ijk, dtype=np.int64)
    if ijk.size and (ijk.min() < -OFFSET or ijk.max() >= OFFSET):
        lo, hi = ijk.min(axis=0), ijk.max(axis=0)
        raise EstimationError(
            f"the map spans voxel indices {lo.tolist()} to {hi.tolist()} about the grid origin, "
            f"beyond the +-2^{BITS - 1} voxels that fit a key: the map is too large for its voxel "
            "size, or a pose went astray"
        )
    u = ijk + OFFSET
    return (u[:, 0] << (2 * BITS)) | (u[:, 1] << BITS) | u[:, 2]


def unpack_keys(keys: np.ndarray) -> np.ndarray:
    """Integer voxel indices (V, 3) of int64 keys."""
    keys = np.asarray(keys, dtype=np.int64)
    return (
        np.stack([(keys >> (2 * BITS)) & MASK, (keys >> BITS) & MASK, keys & MASK], axis=1) - OFFSET
    )
