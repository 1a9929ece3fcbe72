"""Align a resurvey (run B) onto an earlier survey (run A) of the same workings.

Both clouds are (N, 3) float64 points in metres, each in the frame its run was written in
(``metrics.json`` "frame": ``"odom"`` or the grid frame of survey control). When both runs are
in one grid frame, control already ties them: the transform is the identity and is reported as
such (``method="control"``). Otherwise :func:`align_surveys` fits a rigid transform by robust
point-to-plane ICP (open3d), coarse to fine, and then refits on the stable part only, so that
what changed between the surveys (a wall that converged, a face that advanced) does not pull the
fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.errors import EstimationError, InputError

ODOM_FRAME = "odom"
MIN_POINTS = 100  # below this a cloud cannot constrain six degrees of freedom reliably
SIGMA_FLOOR_M = 0.001  # the robust scale never goes below 1 mm (noise-free synthetic clouds)


@dataclass(frozen=True)
class Alignment:
    """A rigid transform of run B into run A, and how well it fits.

    Attributes:
        T: (4, 4) float64, maps B points into A's frame: ``p_a = T[:3, :3] @ p_b + T[:3, 3]``.
        rms_m: RMS of the point-to-plane residuals of the inlier (stable) correspondences, m,
            on the ``voxel_m`` downsampled clouds; the registration error fed to M3C2.
        inlier_fraction: share of B's downsampled points that are stable inliers (0..1).
        method: ``"control"`` (both runs in one grid frame: identity) or ``"robust-icp"``.
        sigma_m: robust (MAD) scale of the residuals that set the inlier gate of 3 sigma, m.
    """

    T: np.ndarray
    rms_m: float
    inlier_fraction: float
    method: str
    sigma_m: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points of B -> (N, 3) in A's frame."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.T[:3, :3].T + self.T[:3, 3]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready summary (T as nested lists)."""
        return {
            "T": self.T.tolist(),
            "rms_m": self.rms_m,
            "inlier_fraction": self.inlier_fraction,
            "method": self.method,
            "sigma_m": self.sigma_m,
        }


def _check_cloud(points: np.ndarray, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name}: expected (N, 3) points, got shape {p.shape}")
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) < MIN_POINTS:
        raise InputError(f"{name}: {len(p)} finite points, at least {MIN_POINTS} needed to align")
    return p


def _pcd(points: np.ndarray, voxel_m: float, normal_radius_m: float | None = None):  # noqa: ANN202
    """open3d cloud, voxel-downsampled (mean per voxel); with normals (PCA of a ball of
    ``normal_radius_m``) unless None (an ICP source needs none)."""
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd = pcd.voxel_down_sample(voxel_m)
    if normal_radius_m is not None:
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius_m, max_nn=30)
        pcd.estimate_normals(param)
    return pcd


def _residuals(
    src: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, tree, T: np.ndarray, max_corr: float
) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """Point-to-plane residuals (m) of ``src`` moved by ``T`` against the nearest ``tgt`` point.

    Returns (residual (S,) with NaN where no target point lies within ``max_corr``, index (S,) of
    the source points).
    """
    p = src @ T[:3, :3].T + T[:3, 3]
    d, j = tree.query(p, k=1, distance_upper_bound=max_corr)
    ok = np.isfinite(d)
    r = np.full(len(p), np.nan)
    r[ok] = np.einsum("ij,ij->i", p[ok] - tgt[j[ok]], tgt_n[j[ok]])
    return r, np.arange(len(p))


def _icp(source, target, max_corr: float, init: np.ndarray, k_m: float, max_iter: int):  # noqa: ANN001, ANN202
    import open3d as o3d

    reg = o3d.pipelines.registration
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=k_m))
    crit = reg.ICPConvergenceCriteria(
        relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=max_iter
    )
    return reg.registration_icp(source, target, max_corr, init, est, crit)


def align_surveys(
    cloud_b: np.ndarray,
    cloud_a: np.ndarray,
    *,
    frames: tuple[str, str] = (ODOM_FRAME, ODOM_FRAME),
    init: np.ndarray | None = None,
    voxel_m: float = 0.1,
    max_iter: int = 60,
    seed: int = 0,
    stable_passes: int = 2,
    max_points: int = 60_000,
) -> Alignment:
    """Rigid transform taking run B's cloud into run A's frame.

    Args:
        cloud_b: (N, 3) float64 points of the resurvey, m, in B's frame.
        cloud_a: (M, 3) float64 points of the reference survey, m, in A's frame.
        frames: (frame of B, frame of A), as ``metrics.json`` "frame" names them. Two equal
            frames other than ``"odom"`` are one grid frame: the identity is returned,
            ``method="control"`` (its residuals still measured).
        init: (4, 4) initial guess B -> A; default the identity (two runs of one robot start at
            the same place, so their odom frames nearly coincide).
        voxel_m: finest voxel, m; the coarse level uses 4x this.
        max_iter: ICP iterations per level.
        seed: seeds the random subset of B's points (at most ``max_points``) that ICP fits.
        max_points: ICP fits at most this many of B's downsampled points per level (six
            parameters need far fewer; this bounds the time on a whole mine); the residuals,
            rms and inlier fraction are measured on all of them.
        stable_passes: refits on the stable part (correspondences within 3 sigma).

    Returns:
        The :class:`Alignment`. rms over the inliers is the registration error.

    Raises:
        InputError: a cloud is not (N, 3) or has fewer than ``MIN_POINTS`` finite points, or
            ``init`` is not a 4x4 rigid transform.
        EstimationError: no correspondences (the clouds do not overlap under ``init``).
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    b = _check_cloud(cloud_b, "cloud of run B")
    a = _check_cloud(cloud_a, "cloud of run A")
    T0 = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    if T0.shape != (4, 4) or not np.allclose(T0[:3, :3] @ T0[:3, :3].T, np.eye(3), atol=1e-6):
        raise InputError(f"init: expected a 4x4 rigid transform, got {T0.tolist()}")
    if voxel_m <= 0:
        raise InputError(f"voxel_m: must be > 0, got {voxel_m}")

    control = frames[0] == frames[1] and frames[0] != ODOM_FRAME
    rng = np.random.default_rng(seed)

    def subset(pcd, n: int):  # noqa: ANN001, ANN202
        pts = np.asarray(pcd.points)
        if len(pts) <= n:
            return pcd
        pick = np.sort(rng.choice(len(pts), n, replace=False))
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[pick]))

    fine_src = _pcd(b, voxel_m)
    fine_tgt = _pcd(a, voxel_m, 3.0 * voxel_m)
    src = np.asarray(fine_src.points)
    tgt = np.asarray(fine_tgt.points)
    tgt_n = np.asarray(fine_tgt.normals)
    tree = cKDTree(tgt)
    fine_corr = 3.0 * voxel_m

    if control:
        T = np.eye(4)
    else:
        coarse = 4.0 * voxel_m
        c_src = _pcd(b, coarse)
        c_tgt = _pcd(a, coarse, 3.0 * coarse)
        res = _icp(subset(c_src, max_points), c_tgt, 3.0 * coarse, T0, coarse, max_iter)
        if len(res.correspondence_set) < 3:
            raise EstimationError(
                "survey alignment: no overlap between the clouds of runs A and B at the initial "
                "guess (is init right? are they of the same workings?)"
            )
        res = _icp(
            subset(fine_src, max_points), fine_tgt, fine_corr, res.transformation, voxel_m, max_iter
        )
        T = np.asarray(res.transformation)
        # stable-part passes: the robust kernel alone still feels a changed region that is a
        # large share of the overlap, so refit on the correspondences within 3 robust sigma
        for _ in range(stable_passes):
            r, _ = _residuals(src, tgt, tgt_n, tree, T, fine_corr)
            sigma = max(1.4826 * float(np.nanmedian(np.abs(r))), SIGMA_FLOOR_M)
            keep = np.abs(np.nan_to_num(r, nan=np.inf)) < 3.0 * sigma
            if keep.sum() < MIN_POINTS:
                break
            sub = subset(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src[keep])), max_points)
            res = _icp(sub, fine_tgt, min(fine_corr, 6.0 * sigma + voxel_m), T, 3 * sigma, max_iter)
            T = np.asarray(res.transformation)

    r, _ = _residuals(src, tgt, tgt_n, tree, T, fine_corr)
    if not np.isfinite(r).any():
        raise EstimationError("survey alignment: no correspondences between runs A and B")
    sigma = max(1.4826 * float(np.nanmedian(np.abs(r))), SIGMA_FLOOR_M)
    inl = np.abs(np.nan_to_num(r, nan=np.inf)) < 3.0 * sigma
    rms = float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else float("nan")
    return Alignment(
        T=np.array(T, dtype=np.float64),
        rms_m=rms,
        inlier_fraction=float(inl.mean()),
        method="control" if control else "robust-icp",
        sigma_m=sigma,
    )
