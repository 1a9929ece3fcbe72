"""M3C2 change in plan tiles, each with its own registration of B to A.

Two SLAM surveys of one mine agree globally but each map carries its own slow distortions: on the
built-in mine, after one rigid fit, the walls of one drift stood 1.5 cm apart between the two
surveys (one wall +1.6 cm, the other -1.3 cm), which adds to a 5 cm convergence. A tie to survey
control shares the same limit. So B is registered again to A in each ``tile_m`` square of the
plan, on A's and B's points within ``margin_m`` around it (robust ICP on the stable parts:
:func:`muqi_graph.survey.registration.align_surveys`), and the M3C2 of the tile's core points is
taken with that registration and its residual as the registration error. A change that covers a
tile's whole surface would be registered away; a wall or a face in a tile with floor, back and
the other wall is not (the robust passes drop it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.errors import EstimationError
from muqi_graph.recon.tiles import in_box
from muqi_graph.survey.change import ChangeResult, m3c2_change, voxel_downsample
from muqi_graph.survey.registration import align_surveys


@dataclass(frozen=True)
class TileRegistration:
    """One tile's registration of B to A: its lower-left corner (2,) m, the correction T (4, 4)
    applied after the global alignment, its residual RMS (m; NaN where it was not registered),
    inlier share, and the core points it holds."""

    corner: np.ndarray
    T: np.ndarray
    rms_m: float
    inlier_fraction: float
    core_points: int

    def to_dict(self) -> dict[str, object]:
        """JSON-ready: the corner, the correction's translation (m) and rotation (deg)."""
        angle = np.degrees(np.arccos(np.clip(0.5 * (np.trace(self.T[:3, :3]) - 1.0), -1, 1)))
        return {
            "corner_m": self.corner.tolist(),
            "translation_m": self.T[:3, 3].tolist(),
            "rotation_deg": float(angle),
            "rms_m": self.rms_m,
            "inlier_fraction": self.inlier_fraction,
            "core_points": self.core_points,
        }


def m3c2_change_tiled(
    cloud_a: np.ndarray,
    cloud_b_aligned: np.ndarray,
    *,
    tile_m: float = 10.0,
    margin_m: float = 3.0,
    core_voxel_m: float = 0.15,
    max_distance_m: float = 1.0,
    global_rms_m: float = 0.0,
    void_axis: np.ndarray | None = None,
    min_points: int = 2000,
    seed: int = 0,
) -> tuple[ChangeResult, list[TileRegistration]]:
    """M3C2 of B (already aligned to A as a whole, (M, 3) m) against A ((N, 3) m) tile by tile.

    Core points every ``core_voxel_m`` of A; a tile with fewer than ``min_points`` points of A or
    B in it and its margin, or whose registration fails, keeps the global alignment (its residual
    ``global_rms_m`` as the registration error). Returns the change at every core point, in the
    order of the tiles, and each tile's registration.
    """
    a = np.asarray(cloud_a, dtype=np.float64)
    b = np.asarray(cloud_b_aligned, dtype=np.float64)
    core_all = voxel_downsample(a, core_voxel_m)
    origin = np.floor(core_all[:, :2].min(axis=0))
    tile = np.floor((core_all[:, :2] - origin) / tile_m).astype(np.int64)
    keys, inverse = np.unique(tile, axis=0, return_inverse=True)
    parts: list[ChangeResult] = []
    tiles: list[TileRegistration] = []
    for i, key in enumerate(keys):
        core = core_all[inverse.ravel() == i]
        corner = origin + key * tile_m
        lo, hi = corner - margin_m, corner + tile_m + margin_m
        a_loc, b_loc = a[in_box(a, lo, hi)], b[in_box(b, lo, hi)]
        T, rms, inliers = np.eye(4), float("nan"), float("nan")
        if len(a_loc) >= min_points and len(b_loc) >= min_points:
            try:
                al = align_surveys(b_loc, a_loc, seed=seed)
                T, rms, inliers = al.T, al.rms_m, al.inlier_fraction
                b_loc = al.apply(b_loc)
            except EstimationError:
                pass  # too little overlap in this tile: the global alignment stands
        tiles.append(TileRegistration(corner, T, rms, inliers, len(core)))
        if len(b_loc) == 0:
            nan = np.full(len(core), np.nan)
            parts.append(ChangeResult(core, nan, nan.copy(), np.full((len(core), 3), np.nan)))
            continue
        parts.append(
            m3c2_change(
                a_loc,
                b_loc,
                core_points=core,
                max_distance_m=max_distance_m,
                registration_error_m=global_rms_m if np.isnan(rms) else rms,
                void_axis=void_axis,
            )
        )
    return (
        ChangeResult(
            np.concatenate([p.core for p in parts]),
            np.concatenate([p.distance for p in parts]),
            np.concatenate([p.uncertainty for p in parts]),
            np.concatenate([p.normals for p in parts]),
        ),
        tiles,
    )
