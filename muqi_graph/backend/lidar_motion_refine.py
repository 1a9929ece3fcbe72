"""All sweeps' knots at once, after the sweep-by-sweep chain of ``lidar_motion``.

The chain registers each sweep to the sweeps before it and holds its first knot at the previous
sweep's last: the knots at a nod's ends, where the scans are cross-sections that say little
about the motion along a corridor, are extrapolated from the sweep's middle, and the next sweep
starts from that guess (docs/foreign-bags.md). Here every knot of the mission is one continuous
trajectory: each sweep's points are registered to the sweeps around it (before and after, not
itself), and the motion prior is smooth across the sweeps' boundaries, so a nod's end lies
between two well-seen middles instead of beyond one. One banded Gauss-Newton system per step.

Frames: as ``lidar_motion``: knots are the corrections ``C`` (4, 4) of the placeholder, in the
stream's frame (base_link at the first beam); metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.linalg import solveh_banded
from scipy.spatial import cKDTree

from muqi_graph.backend.lidar_motion import plane_normals
from muqi_graph.backend.settings import LidarMotionConfig
from muqi_graph.backend.sweeps import Sweep
from muqi_graph.geometry import hat, invert, se3_exp

NORMAL_NEIGHBOURS = 10
"""Points of a sweep's own cloud that give each point's normal (a half-nod is a full 3D scan)."""
BAND = 17
"""Upper bandwidth of the normal equations: a second difference couples three knots (18 values)."""


def _add_block(ab: np.ndarray, first: int, block: np.ndarray) -> None:
    """Add the symmetric ``block`` (n, n), n <= BAND + 1, at variables ``first``.. of the upper
    banded matrix ``ab`` (BAND + 1, N)."""
    n = len(block)
    rows, cols = np.triu_indices(n)
    np.add.at(ab, (BAND + rows - cols, first + cols), block[rows, cols])


def _normals(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 3) of ``points`` (N, 3) from their own neighbourhood, and whether each
    neighbourhood is planar (N,)."""
    if len(points) < NORMAL_NEIGHBOURS:
        return np.zeros((len(points), 3)), np.zeros(len(points), dtype=bool)
    return plane_normals(points, cKDTree(points), points, NORMAL_NEIGHBOURS)


def _segments(knot_t: np.ndarray, t: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The points at times ``t`` (N,) by the knot segment they fall in: (segment j between knots
    j and j + 1, their indices, their fraction u (n,) of the way from knot j)."""
    seg = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, len(knot_t) - 2)
    u = np.clip((t - knot_t[seg]) / np.maximum(knot_t[seg + 1] - knot_t[seg], 1e-9), 0.0, 1.0)
    return [(int(j), np.flatnonzero(seg == j), u[seg == j]) for j in np.unique(seg)]


def _placed(chain: _Knots, j: int, points: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``points`` (n, 3) of segment ``j`` placed between its two knots at fractions ``u`` (n,).

    The two knots' placements blended linearly, not slerped: knots a second apart differ by
    hundredths of a degree (the gyro turns the points before), which leaves microns."""
    A, B = chain.T[j], chain.T[j + 1]
    return (1.0 - u)[:, None] * (points @ A[:3, :3].T + A[:3, 3]) + u[:, None] * (
        points @ B[:3, :3].T + B[:3, 3]
    )


def _pairs(
    placed: np.ndarray,
    points: np.ndarray,
    segments: list[tuple[int, np.ndarray, np.ndarray]],
    target: tuple[cKDTree, np.ndarray, np.ndarray],
    radius: float,
) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """A sweep's ``points`` (N, 3; ``placed`` (N, 3) where the knots put them) paired with their
    nearest map point within ``radius`` m (``target``: tree, points (M, 3), normals (M, 3)), by
    segment: (segment j, its paired points, their fractions, map points, map normals) for each
    segment with at least three pairs."""
    tree, map_pts, map_nrm = target
    dist, idx = tree.query(placed, k=1, distance_upper_bound=radius)
    out = []
    for j, sel, u in segments:
        ok = np.isfinite(dist[sel])
        if ok.sum() >= 3:
            m = idx[sel][ok]
            out.append((j, points[sel][ok], u[ok], map_pts[m], map_nrm[m]))
    return out


def _add_pairs(
    ab: np.ndarray,
    g: np.ndarray,
    chain: _Knots,
    pairs: tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    cfg: LidarMotionConfig,
) -> None:
    """Add the point-to-plane terms of one segment's :func:`_pairs` to the normal equations."""
    j, points, u, map_pts, nn = pairs
    q = _placed(chain, j, points, u)
    r = np.einsum("ij,ij->i", nn, q - map_pts)
    J6 = np.hstack([nn, np.cross(q, nn)])
    w = 1.0 / (1.0 + (r / cfg.kernel_m) ** 2) / cfg.point_sigma_m**2
    J = np.hstack([J6 * (1.0 - u)[:, None], J6 * u[:, None]])
    _add_block(ab, 6 * j, J.T @ (J * w[:, None]))
    g[6 * j : 6 * j + 12] += J.T @ (w * r)


class _Knots:
    """The mission's knots as one trajectory: sweeps that meet share their boundary knot."""

    def __init__(self, sweeps: list[Sweep], knots: list[list[np.ndarray]]) -> None:
        first: list[int] = []
        times: list[float] = []
        poses: list[np.ndarray] = []
        for k, (sw, kn) in enumerate(zip(sweeps, knots)):
            t = np.linspace(sw.t_start, sw.t_end, len(kn))
            shared = k > 0 and abs(t[0] - times[-1]) < 1e-6
            first.append(len(times) - 1 if shared else len(times))
            start = 1 if shared else 0
            times.extend(t[start:].tolist())
            poses.extend(T.copy() for T in kn[start:])
        self.first = first
        self.counts = [len(kn) for kn in knots]
        self.t = np.asarray(times)
        self.T = np.asarray(poses)

    def per_sweep(self) -> list[list[np.ndarray]]:
        return [[self.T[f + j].copy() for j in range(n)] for f, n in zip(self.first, self.counts)]


def _prior_system(
    knots: _Knots, offset: np.ndarray, cfg: LidarMotionConfig
) -> tuple[np.ndarray, np.ndarray]:
    """The priors' normal equations (banded ``ab``, gradient ``g``) about the current knots:
    each knot loosely near where this pass started (``offset``: the steps taken in the pass,
    (6 K,); a damping of each pass, not a pull back to the chain: the first knot is anchored to
    the chain's after the passes),
    the translation's second differences small (the base's acceleration), and, with a gyro, the
    rotation's correction smooth and slow."""
    K = len(knots.t)
    ab = np.zeros((BAND + 1, 6 * K))
    g = np.zeros(6 * K)
    loose = np.diag(
        [1.0 / cfg.motion_sigma_m**2] * 3 + [1.0 / np.deg2rad(cfg.motion_sigma_deg) ** 2] * 3
    )
    for j in range(K):
        _add_block(ab, 6 * j, loose)
        g[6 * j : 6 * j + 6] += loose @ offset[6 * j : 6 * j + 6]
    rotvecs = [_rotvec(T[:3, :3]) for T in knots.T]  # each knot's, once
    w_t = 1.0 / cfg.refine_smooth_sigma_m**2
    w_r = 1.0 / np.deg2rad(cfg.smooth_sigma_deg) ** 2
    for j in range(1, K - 1):
        h1 = knots.t[j] - knots.t[j - 1]
        h2 = knots.t[j + 1] - knots.t[j]
        if h1 <= 0 or h2 <= 0:
            continue
        # (x_{j-1} - 2 x_j + x_{j+1}) for even spacing: the change of velocity times the spacing
        c = np.array([1.0 / h1, -(1.0 / h1 + 1.0 / h2), 1.0 / h2]) * 0.5 * (h1 + h2)
        tr = [knots.T[j + d, :3, 3] for d in (-1, 0, 1)]
        rv = rotvecs[j - 1 : j + 2]
        r_t = sum(ci * ti for ci, ti in zip(c, tr))
        r_r = sum(ci * ri for ci, ri in zip(c, rv))
        J = np.zeros((6, 18))
        for d in range(3):  # left perturbation: t <- t + d_rho + d_theta x t, log R <- + d_theta
            J[:3, 6 * d : 6 * d + 3] = c[d] * np.eye(3)
            J[:3, 6 * d + 3 : 6 * d + 6] = -c[d] * hat(tr[d])
            J[3:, 6 * d + 3 : 6 * d + 6] = c[d] * np.eye(3)
        W = np.diag([w_t] * 3 + [w_r] * 3)
        _add_block(ab, 6 * (j - 1), J.T @ W @ J)
        g[6 * (j - 1) : 6 * (j + 2)] += J.T @ (W @ np.concatenate([r_t, r_r]))
    if cfg.rotation_rate_sigma_deg is not None:
        w = 1.0 / np.deg2rad(cfg.rotation_rate_sigma_deg) ** 2
        for j in range(K - 1):
            r = rotvecs[j + 1] - rotvecs[j]
            J = np.zeros((3, 12))
            J[:, 3:6] = -np.eye(3)
            J[:, 9:12] = np.eye(3)
            _add_block(ab, 6 * j, w * J.T @ J)
            g[6 * j : 6 * j + 12] += w * J.T @ r
    return ab, g


def _rotvec(R: np.ndarray) -> np.ndarray:
    """The rotation vector (3,) of a rotation matrix (3, 3) (small corrections: no wrap)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    a = np.arccos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * (0.5 if a < 1e-9 else a / (2.0 * np.sin(a)))


def refine_knots(
    sweeps: list[Sweep],
    inputs: list[tuple[np.ndarray, np.ndarray]],
    knots: list[list[np.ndarray]],
    cfg: LidarMotionConfig,
    progress: Callable[[int, int], None] | None = None,
) -> list[list[np.ndarray]]:
    """The chain's ``knots`` (per sweep, (4, 4) each, evenly spread over it) optimised all at
    once (module docstring); ``inputs``: each sweep's points (N, 3) and their ``s`` (N,) as the
    chain registered them. ``cfg.refine_passes`` passes, each with the neighbours' map placed on
    the knots so far. Returns the knots in the same layout."""
    chain = _Knots(sweeps, knots)
    first = chain.T[0].copy()
    n = len(sweeps)
    t_pts = [sw.t_start + s * (sw.t_end - sw.t_start) for sw, (_, s) in zip(sweeps, inputs)]
    segments = [_segments(chain.t, t) for t in t_pts]
    normals: list[tuple[np.ndarray, np.ndarray]] = []
    for p in range(cfg.refine_passes):
        placed = []
        for (pts, _), segs in zip(inputs, segments):
            q = np.empty_like(pts)
            for j, sel, u in segs:
                q[sel] = _placed(chain, j, pts[sel], u)
            placed.append(q)
        if not normals:  # a pass moves a sweep by centimetres and turns it by hundredths of a
            # degree: its normals stay those of the chain's placement
            normals = [_normals(q) for q in placed]
        flat = [placed[j][normals[j][1]] for j in range(n)]  # the planar points of each sweep
        flat_n = [normals[j][0][normals[j][1]] for j in range(n)]
        maps: list[tuple[cKDTree, np.ndarray, np.ndarray] | None] = []
        for k in range(n):
            lo, hi = max(0, k - cfg.refine_window_sweeps), min(n, k + cfg.refine_window_sweeps + 1)
            near = [j for j in range(lo, hi) if j != k]
            if sum(len(flat[j]) for j in near) < 12:
                maps.append(None)
                continue
            pts_m = np.concatenate([flat[j] for j in near])
            nrm_m = np.concatenate([flat_n[j] for j in near])
            # built every pass and queried once: an unbalanced tree builds in a third of the time
            tree = cKDTree(pts_m, balanced_tree=False, compact_nodes=False)
            maps.append((tree, pts_m, nrm_m))
        # paired once a pass: the map stands still within it, and a pass moves the points by
        # centimetres against a plane's extent of decimetres
        paired = []
        for k in range(n):
            target = maps[k]
            if target is None:
                continue
            paired += _pairs(
                placed[k], inputs[k][0], segments[k], target, cfg.refine_correspondence_m
            )
        offset = np.zeros(6 * len(chain.t))
        for _ in range(cfg.refine_iterations):
            ab, g = _prior_system(chain, offset, cfg)
            for pr in paired:
                _add_pairs(ab, g, chain, pr, cfg)
            step = -solveh_banded(ab, g)
            for j in range(len(chain.t)):
                chain.T[j] = se3_exp(step[6 * j : 6 * j + 6]) @ chain.T[j]
            offset += step
            if np.abs(step).max() < 1e-6:
                break
        moved = np.linalg.norm(offset.reshape(-1, 6)[:, :3], axis=1)
        if progress is not None:
            progress(p + 1, cfg.refine_passes)
        if np.percentile(moved, 95) < cfg.refine_stop_m:
            break
    # the stream's origin is base_link at the first beam (the bag's T_world_odom places the
    # cloud by it): the whole trajectory moved back so that the first knot is the chain's
    anchor = first @ invert(chain.T[0])
    chain.T = np.einsum("ij,njk->nik", anchor, chain.T)
    return chain.per_sweep()
