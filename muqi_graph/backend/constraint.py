"""How well a registration between two sweeps constrains each direction of their relative pose.

A point-to-plane registration of source points ``p`` (in the source sweep's frame) onto a target
surface with normals ``n`` has the normal equations ``H = sum J^T J`` with ``J = [n^T, (p x n)^T]``
(translation first, then rotation; tangent space in the source frame, right perturbation). Per
correspondence, ``Hn = H / N``: its translation block marginalised over rotation (Schur
complement) has eigenvalues that sum to at most 1; they are all about 1/3 for normals spread
evenly (a room) and one of them falls toward 0 along a featureless drift, where the registration
cannot tell how far the robot moved.

Counting every correspondence as an independent measurement would make even that weak direction
look certain (thousands of points: millimetres); the residuals of a rough, resampled surface are
far from independent. So the graph uses the eigenvalues only as *relative* strength: a KISS-ICP
between-sweep factor keeps its configured sigma along well-constrained directions and gets
``sigma * (WELL_CONSTRAINED / lambda)`` along a direction with a smaller eigenvalue ``lambda``
(capped at ``MAX_SIGMA_SCALE``), so that wheel odometry decides how far the robot drove along a
drift. (KISS-ICP itself returns no covariance; this is why it is computed here.)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from muqi_graph.backend.sweeps import Sweep
from muqi_graph.geometry import invert

WELL_CONSTRAINED = 0.12  # per-correspondence eigenvalue of a well-constrained direction
MAX_SIGMA_SCALE = 20.0  # a direction is never trusted less than 1/20 of the configured sigma
VOXEL = 0.10  # m, sampling of both sweeps for the analysis
MAX_CORRESPONDENCE = 0.20  # m
NORMAL_NEIGHBOURS = 12
MIN_RANGE = 0.35  # m from the laser: drops the robot's own body and mast (no constraint)


def voxel_sample(points: np.ndarray, voxel: float) -> np.ndarray:
    """(M, 3) one point (the first) per occupied voxel of (N, 3) points."""
    if len(points) == 0:
        return points.reshape(0, 3)
    from muqi_graph.voxel_keys import pack_keys

    ijk = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    _, first = np.unique(
        pack_keys(ijk), return_index=True
    )  # 1-D keys: far faster than unique(axis=0)
    return points[np.sort(first)]


def valid_points(sweep: Sweep) -> np.ndarray:
    """(N, 3) finite points of a sweep (its own frame) at least ``MIN_RANGE`` from their origin."""
    pts = np.asarray(sweep.points, dtype=np.float64)
    r = np.linalg.norm(pts - np.asarray(sweep.origins), axis=1)
    return pts[(r >= MIN_RANGE) & np.isfinite(pts).all(axis=1)]


def sweep_points(sweep: Sweep) -> np.ndarray:
    """(M, 3) valid points of a sweep in its own frame, voxel sampled."""
    return voxel_sample(valid_points(sweep), VOXEL)


def normals(points: np.ndarray, tree: cKDTree) -> np.ndarray:
    """(M, 3) unit normals of (M, 3) points from the smallest principal axis of their neighbours."""
    k = min(NORMAL_NEIGHBOURS, len(points))
    _, idx = tree.query(points, k=k, workers=-1)
    nb = points[idx]  # (M, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", centred, centred)
    _, vec = np.linalg.eigh(cov)
    return vec[:, :, 0]


def per_correspondence_hessian(
    src: np.ndarray,
    tgt: np.ndarray,
    tgt_normals: np.ndarray,
    tgt_tree: cKDTree,
    T_tgt_src: np.ndarray,
) -> tuple[np.ndarray, int]:
    """(Hn (6, 6) per correspondence in (t, r) order, number of correspondences) of ``src``
    (in its own frame) placed by ``T_tgt_src`` against the target."""
    R, t = T_tgt_src[:3, :3], T_tgt_src[:3, 3]
    moved = src @ R.T + t
    d, idx = tgt_tree.query(moved, distance_upper_bound=MAX_CORRESPONDENCE, workers=-1)
    ok = np.isfinite(d)
    if ok.sum() < 6:
        return np.zeros((6, 6)), int(ok.sum())
    n_src = tgt_normals[idx[ok]] @ R  # target normals in the source frame
    J = np.hstack([n_src, np.cross(src[ok], n_src)])
    return J.T @ J / len(J), int(ok.sum())


def marginal_eigen(Hn: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues/vectors of the translation block marginalised over rotation and of the rotation
    block marginalised over translation: (w_t (3,), V_t (3, 3), w_r (3,), V_r (3, 3)), ascending."""
    Htt, Htr, Hrr = Hn[:3, :3], Hn[:3, 3:], Hn[3:, 3:]
    try:
        St = Htt - Htr @ np.linalg.solve(Hrr, Htr.T)
        Sr = Hrr - Htr.T @ np.linalg.solve(Htt, Htr)
    except np.linalg.LinAlgError:
        return np.zeros(3), np.eye(3), np.zeros(3), np.eye(3)
    wt, vt = np.linalg.eigh(0.5 * (St + St.T))
    wr, vr = np.linalg.eigh(0.5 * (Sr + Sr.T))
    return wt, vt, wr, vr


def scaled_information(Hn: np.ndarray, sigma_t: float, sigma_r: float) -> np.ndarray:
    """(6, 6) information (g2o order) of a between factor whose sigma is ``sigma_t`` (m) /
    ``sigma_r`` (rad) along well-constrained directions and larger along weak ones (module doc)."""
    wt, vt, wr, vr = marginal_eigen(Hn)
    scale_t = np.clip(WELL_CONSTRAINED / np.maximum(wt, 1e-9), 1.0, MAX_SIGMA_SCALE)
    scale_r = np.clip(WELL_CONSTRAINED / np.maximum(wr, 1e-9), 1.0, MAX_SIGMA_SCALE)
    info = np.zeros((6, 6))
    info[:3, :3] = vt @ np.diag(1.0 / (sigma_t * scale_t) ** 2) @ vt.T
    info[3:, 3:] = vr @ np.diag(1.0 / (sigma_r * scale_r) ** 2) @ vr.T
    return 0.5 * (info + info.T)


def consecutive_hessians(sweeps: list[Sweep], poses: list[np.ndarray]) -> list[np.ndarray]:
    """Hn (6, 6) of each consecutive pair (k, k+1): sweep k+1 placed on sweep k by ``poses``
    (T_world_sweep estimates, e.g. KISS-ICP's). Length ``len(sweeps) - 1``.

    Walks the sweeps in order, holding the sampled points of two at a time."""
    out = []
    tgt = sweep_points(sweeps[0]) if len(sweeps) else np.zeros((0, 3))
    for k in range(len(sweeps) - 1):
        src = sweep_points(sweeps[k + 1])
        tree = cKDTree(tgt) if len(tgt) else None
        if tree is None or len(tgt) < NORMAL_NEIGHBOURS or len(src) < 6:
            out.append(np.zeros((6, 6)))
        else:
            T = invert(np.asarray(poses[k])) @ np.asarray(poses[k + 1])
            Hn, _ = per_correspondence_hessian(src, tgt, normals(tgt, tree), tree, T)
            out.append(Hn)
        tgt = src
    return out
