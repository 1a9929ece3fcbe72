"""Where a run's map lies in the world: placed by ``T_world_odom``, or aligned as a surveyor would.

``muqi process`` writes its cloud, mesh and trajectory in the odometry frame. The bag's
``mission_start`` event gives ``T_world_odom``, the odometry frame's place in the world, so a map
can be compared with the world mesh as it stands. A small heading error of the estimate then
grows with the distance from the start (1 deg is 1 m at the far end of a 60 m site) and dominates
cloud-to-mesh and completeness although the map itself is good. A surveyor ties a map to control
points instead; here the control is the ground-truth trajectory:

    T_world_fit = T_world_odom @ T_align

where ``T_align`` (4 x 4, odom frame) is the least-squares rigid fit (Umeyama 1991, no scale) of
the estimate's positions onto the ground truth's at the associated stamps, exactly as ``evo_ape -a``
computes it (:func:`muqi_graph.eval.ape_rpe.evaluate_trajectory`). Points ``p`` of the map in the
odom frame go to ``T_world_fit @ p`` in the world.

A fit of positions fixes the rotation only when the positions span two directions: a robot that
stands still, or drives along one line, leaves the rotation about that line free. The fit is
refused (:class:`~muqi_graph.errors.InputError`, with the spread) when the associated estimate's
spread across its main direction (the standard deviation along the second principal axis) is
under ``MIN_SPREAD_M``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from muqi_graph.errors import InputError
from muqi_graph.geometry import principal_spread

MIN_SPREAD_M = 0.2  # m, std of the associated positions along their second principal axis


@dataclass(frozen=True)
class MapAlignment:
    """``T_world_fit`` (4, 4): odom frame -> world, from the trajectory fit; ``T_align`` (4, 4) the
    fit in the odom frame (evo's); ``T_world_odom`` (4, 4) the bag's placement; ``spread_m`` (3,)
    the associated estimate's standard deviations along its principal axes, m; ``poses`` the
    number of associated poses used."""

    T_world_fit: np.ndarray
    T_align: np.ndarray
    T_world_odom: np.ndarray
    spread_m: np.ndarray
    poses: int

    def correction(self) -> np.ndarray:
        """(4, 4) world -> world: what the fit changes against the bag's placement."""
        return self.T_world_fit @ np.linalg.inv(self.T_world_odom)

    def to_dict(self) -> dict[str, Any]:
        """The alignment as JSON for metrics.json: method, matrices, spread and the correction."""
        C = self.correction()
        return {
            "method": "Umeyama SE(3) fit of the trajectory's positions onto the ground truth "
            "(evo_ape -a), applied to the cloud and mesh: T_world_fit = T_world_odom @ T_align",
            "T_world_fit": self.T_world_fit.tolist(),
            "T_align": self.T_align.tolist(),
            "associated_poses": self.poses,
            "spread_m": [float(s) for s in self.spread_m],
            "correction_rotation_deg": float(
                np.degrees(Rotation.from_matrix(C[:3, :3]).magnitude())
            ),
            "correction_yaw_deg": float(np.degrees(math.atan2(C[1, 0], C[0, 0]))),
            "correction_translation_m": float(np.linalg.norm(C[:3, 3])),
        }


def fit_alignment(
    T_align: np.ndarray,
    est_xyz: np.ndarray,
    T_world_odom: np.ndarray | None,
    min_spread: float = MIN_SPREAD_M,
) -> MapAlignment:
    """The map placement of a trajectory fit ``T_align`` (4, 4, odom frame) made on the associated
    estimate positions ``est_xyz`` (M, 3, odom frame, before alignment).

    Raises:
        InputError: the positions do not span two directions (see the module docstring).
    """
    spread = principal_spread(est_xyz)
    if len(est_xyz) < 3 or spread[1] < min_spread:
        raise InputError(
            f"the trajectory spans {spread[1]:.3f} m across its main direction ({len(est_xyz)} "
            f"associated poses; a rigid fit needs {min_spread:g} m to fix the rotation)"
        )
    M = np.eye(4) if T_world_odom is None else np.asarray(T_world_odom, dtype=np.float64)
    return MapAlignment(M @ T_align, np.asarray(T_align, dtype=np.float64), M, spread, len(est_xyz))


def trajectory_alignment(
    est: Any, gt_odom: Any, T_world_odom: np.ndarray | None, min_spread: float = MIN_SPREAD_M
) -> MapAlignment:
    """Fit estimate ``est`` onto ground truth ``gt_odom`` (both :class:`~.ape_rpe.Trajectory`, odom
    frame) with evo's association and Umeyama alignment.

    Raises:
        InputError: no stamps in common, or the positions do not span two directions.
    """
    from muqi_graph.eval.ape_rpe import associate
    from muqi_graph.geometry import umeyama_rigid

    r, e = associate(gt_odom, est)
    if len(e) < 3:
        raise InputError(f"only {len(e)} associated poses: need 3 to align")
    R, t = umeyama_rigid(e.xyz, r.xyz)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return fit_alignment(T, e.xyz, T_world_odom, min_spread)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (P, 3) moved by ``T`` (4, 4)."""
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
