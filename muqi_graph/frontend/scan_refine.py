"""Sub-cell scan matching for the 2D graph back end: point-to-line ICP against a local point map.

The particle filter's poses come from a grid-resolution match (5 cm cells); the relations a 2D log
is scored on are mostly between nearby poses, so their error is that local imprecision. A scan's
end points matched against the neighbouring keyframes' end points by point-to-line ICP (Censi's
PL-ICP without its closed form: Gauss-Newton on the point-to-line distances, a Huber weight) fix
the pose to a few mm, with no grid. The reference's line directions come from the principal axis
of each reference point's nearest neighbours.

Why hand-written: the pinned libraries have no 2D point-to-line ICP with a Hessian out (Open3D's
registration is 3D point-to-plane, not installed here); the nearest neighbours are scipy's cKDTree.

Poses are (x, y, theta) in m, m, rad; points (M, 2) in m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from muqi_graph import libm

Array = npt.NDArray[np.float64]


def line_normals(
    pts: Array, neighbours: int = 5, max_spread: float = 0.3, max_gap: float = 1.0
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """Unit normals (K, 2) of one scan's end points (K, 2) and which of them lie on a line (K,):
    the normal is the minor axis of the point's ``neighbours`` nearest points in the same scan (in
    another scan's points of the same wall they would be a blob, not a line); a point is on a line
    when the minor axis' std is below ``max_spread`` times the major one's and its neighbours lie
    within ``max_gap`` m."""
    k = min(neighbours, len(pts))
    if k < 3:
        return np.zeros((len(pts), 2)), np.zeros(len(pts), bool)
    d, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx]
    c = nb - nb.mean(axis=1, keepdims=True)
    sxx = np.mean(c[..., 0] ** 2, axis=1)
    syy = np.mean(c[..., 1] ** 2, axis=1)
    sxy = np.mean(c[..., 0] * c[..., 1], axis=1)
    # closed-form eigen-decomposition of the 2 x 2 covariance: the major axis' angle
    phi = 0.5 * libm.atan2(2 * sxy, sxx - syy)
    tr, det = sxx + syy, sxx * syy - sxy**2
    root = np.sqrt(np.maximum(0.25 * tr**2 - det, 0.0))
    major, minor = 0.5 * tr + root, np.maximum(0.5 * tr - root, 0.0)
    normals = np.column_stack([-np.sin(phi), np.cos(phi)])
    good = (np.sqrt(minor) < max_spread * np.sqrt(major)) & (d[:, -1] < max_gap)
    return normals, good


@dataclass
class LineMap:
    """Reference points (K, 2), their unit normals (K, 2) and a tree over them, in one frame;
    ``good`` (K,) marks the points whose scan neighbours lie on a line (corners and clutter have
    none)."""

    points: Array
    normals: Array
    good: npt.NDArray[np.bool_]
    tree: cKDTree

    @classmethod
    def of(
        cls, scans: list[Array], parts: list[tuple[Array, npt.NDArray[np.bool_]]] | None = None
    ) -> LineMap:
        """The map of reference scans' end points (each (K_i, 2), all in the map's frame), each
        scan's normals from its own points (:func:`line_normals`; ``parts``: those normals and
        flags, already computed and in the map's frame)."""
        if parts is None:
            parts = [line_normals(p) for p in scans]
        pts = np.concatenate(scans) if scans else np.zeros((0, 2))
        normals = np.concatenate([n for n, _ in parts]) if parts else np.zeros((0, 2))
        good = np.concatenate([g for _, g in parts]) if parts else np.zeros(0, bool)
        return cls(pts, normals, good, cKDTree(pts))


@dataclass
class Match:
    """An ICP result: the pose (3,) of the query frame in the map's frame, the Gauss-Newton
    information (3, 3) of (x, y, theta) at it (J^T W J / sigma^2, in the map's frame), the share of
    the query points that found a line within the final gate, and their RMS distance (m)."""

    pose: Array
    information: Array
    inliers: float
    rms: float


def icp(
    lines: LineMap,
    query: Array,
    guess: Array,
    iterations: int = 12,
    gate: float = 0.3,
    final_gate: float = 0.1,
    huber: float = 0.02,
    sigma: float = 0.02,
    prior: tuple[float, float] = (0.1, 0.05),
) -> Match:
    """Point-to-line ICP of query points (M, 2) onto ``lines`` from ``guess`` (3,): each iteration
    pairs every query point with its nearest ``good`` reference point within the gate (shrinking
    linearly from ``gate`` to ``final_gate``, m), and takes one Gauss-Newton step on the distances
    along the reference normals, Huber-weighted at ``huber`` m, with a prior on the move from the
    guess (std ``prior``: m, rad) so that a direction the lines do not fix (a corridor's axis)
    stays at the guess. The information is the last step's J^T W J / ``sigma``^2, without the
    prior."""
    g0 = np.asarray(guess, np.float64)
    p_inv = np.diag([prior[0] ** -2, prior[0] ** -2, prior[1] ** -2])
    pose = g0.copy()
    info = np.zeros((3, 3))
    inl, rms = 0.0, math.inf
    m = len(query)
    for it in range(iterations):
        g = gate + (final_gate - gate) * min(1.0, it / max(1, iterations // 2))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        px = c * query[:, 0] - s * query[:, 1]
        py = s * query[:, 0] + c * query[:, 1]
        w_pts = np.column_stack([px + pose[0], py + pose[1]])
        d, j = lines.tree.query(w_pts, k=1, distance_upper_bound=g)
        ok = np.isfinite(d)
        j = np.where(ok, j, 0)
        ok &= lines.good[j]
        if ok.sum() < 10:
            return Match(pose, np.zeros((3, 3)), 0.0, math.inf)
        n = lines.normals[j[ok]]
        r = np.sum(n * (w_pts[ok] - lines.points[j[ok]]), axis=1)
        # d(R p)/d theta = (-py, px) for the rotated point (px, py)
        jac = np.column_stack([n[:, 0], n[:, 1], -n[:, 0] * py[ok] + n[:, 1] * px[ok]])
        a = np.abs(r)
        w = np.where(a <= huber, 1.0, huber / np.maximum(a, 1e-12))
        h = (jac * w[:, None]).T @ jac / sigma**2
        b = (jac * w[:, None]).T @ r / sigma**2 + p_inv @ (pose - g0)
        try:
            step = -np.linalg.solve(h + p_inv, b)
        except np.linalg.LinAlgError:
            return Match(pose, np.zeros((3, 3)), 0.0, math.inf)
        pose += step
        info = h
        inl = float(ok.sum()) / m
        rms = float(np.sqrt(np.mean(r**2)))
        if it >= iterations // 2 and abs(step[0]) + abs(step[1]) < 1e-5 and abs(step[2]) < 1e-6:
            break
    return Match(pose, info, inl, rms)
