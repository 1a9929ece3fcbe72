"""Trajectory accuracy against a ground truth: ATE with optional rigid alignment.

Conventions follow evo (``evo_ape``): the estimate is associated with the reference at the same
times (the reference is interpolated), optionally aligned by the least-squares rigid transform
(Umeyama, no scale); the error of a pose is the length of the translation of ``inv(T_ref) T_est``,
i.e. |p_est - p_ref|; ATE RMSE = sqrt(mean |p_est - p_ref|^2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.geometry import umeyama_rigid


@dataclass
class AteResult:
    """Absolute trajectory error (translation), m."""

    rmse: float
    mean: float
    median: float
    max: float
    count: int
    aligned: str

    def to_dict(self) -> dict[str, float | int | str]:
        """The result as JSON: the statistics (m), the pose count and the alignment used."""
        return {
            "rmse": self.rmse,
            "mean": self.mean,
            "median": self.median,
            "max": self.max,
            "count": self.count,
            "aligned": self.aligned,
        }


def ate(est_xyz: np.ndarray, ref_xyz: np.ndarray, align: str = "se3") -> AteResult:
    """ATE of positions ``est_xyz`` against ``ref_xyz`` (both (M, 3), m, already associated).

    Args:
        est_xyz: (M, 3) estimated positions, m.
        ref_xyz: (M, 3) reference positions at the same times, m.
        align: "se3" (best rigid fit, as ``evo_ape -a``), "se2" (rotation about z and x, y shift
            only: for planar robots), or "none" (both already in one frame).
    """
    est = np.asarray(est_xyz, dtype=np.float64)
    ref = np.asarray(ref_xyz, dtype=np.float64)
    if align == "se3" and len(est) >= 3:
        R, t = umeyama_rigid(est, ref)
        est = est @ R.T + t
    elif align == "se2" and len(est) >= 2:
        R2, t2 = umeyama_rigid(
            np.c_[est[:, :2], np.zeros(len(est))], np.c_[ref[:, :2], np.zeros(len(ref))]
        )
        est = est.copy()
        est[:, :2] = est[:, :2] @ R2[:2, :2].T + t2[:2]
        est[:, 2] += (ref[:, 2] - est[:, 2]).mean()
    e = np.linalg.norm(est - ref, axis=1)
    return AteResult(
        float(np.sqrt(np.mean(e * e))),
        float(e.mean()),
        float(np.median(e)),
        float(e.max()),
        len(e),
        align,
    )
