"""Loop closures between sweeps: candidates (pose proximity, Scan Context), then verification.

Candidates (:func:`find_candidates`), for every later sweep ``j`` and earlier sweep ``i`` at least
``cfg.min_travel`` apart along the estimated path: **proximity**, the estimated positions closer
than ``r(i, j) = cfg.search_radius + cfg.drift_fraction * travel(i, j)`` (KISS-ICP's error grows
with the distance driven), nearest first; **scan_context**, among the same pairs, the smallest
Scan Context distances (below ``cfg.scan_context_threshold``), taken alternately with the nearest.
The initial guess is ``poses[i]^-1 poses[j]``; at most ``cfg.max_candidates_per_sweep`` per ``j``.

Verification (:func:`verify_candidate`): submaps of ``2 * cfg.submap_sweeps + 1`` sweeps around
``i`` and ``j``, voxel filtered, registered source ``j`` -> target ``i`` coarse to fine (voxels
4x, 2x, 1x ``cfg.voxel_size``; correspondences 8x, 3x, 1x ``cfg.max_correspondence``) by
point-to-plane ICP (default) or generalized ICP (``cfg.registration``; GICP is biased on a
nodding lidar's sparse scan lines, docs/decisions/loop-registration.md). A loop is accepted only
if all of these hold (the first failure is the reason):

1. fitness (fraction of source points within ``max_correspondence``) >= ``cfg.min_fitness``;
2. inlier RMSE <= ``cfg.max_rmse``;
3. mutual overlap (min of the fractions of both submaps within ``max_correspondence`` of the
   other) >= ``cfg.min_overlap``;
4. correction ``||translation(guess^-1 T_ij)|| <= cfg.max_correction``;
5. a ground robot's loop is level: roll and pitch of ``T_ij`` <= ``MAX_TILT_DEG``;
6. not degenerate (``cfg.degenerate_axis``), judged on the translation constraint per
   correspondence after marginalising rotation
   (:func:`~muqi_graph.backend.constraint.marginal_eigen`): ``"loosen"`` (default) accepts up to
   ``cfg.max_weak_directions`` directions below ``cfg.weak_constraint``, each remapped to the
   initial guess along it (:func:`remap_along`) with ``WEAK_AXIS_SIGMA`` more covariance there,
   and refuses more; ``"refuse"`` refuses below ``MIN_TRANSLATION_CONSTRAINT``. Both refuse a
   rotation constraint (m^2) below ``MIN_ROTATION_CONSTRAINT``.

   Two weak directions are what a wide, low cave gives: floor and ceiling take most of the
   correspondences (the per-correspondence eigenvalues sum to at most 1), so both horizontal
   directions fall below ``cfg.weak_constraint`` even where rock walls fix them (loops within
   1-9 cm of the truth at 0.05-0.11 on a SubT cave). Loosened in both, such a loop still holds
   z, roll, pitch and, above all, the heading: the map's heading as placed.

Then (:func:`judge_loops`): the consistency gate against the trajectory estimate and the pairwise
consistency of the accepted loops (:mod:`~muqi_graph.backend.loop_consistency`), which catches
aliasing between places that look alike.

Information matrix, in g2o / GTSAM order (translation x, y, z, rotation x, y, z), for a right
perturbation ``T_ij exp(xi)`` in sweep j's frame: the point-to-plane normal equations
``sum J^T J``, ``J = [n^T, (p x n)^T]``, over the inlier correspondences whose target
neighbourhood is planar (``PLANAR_MAX_RATIO``), divided by their mean squared residual (floored at
``RESIDUAL_SIGMA_FLOOR``); a systematic floor covariance (``SIGMA_FLOOR_T`` m,
``SIGMA_FLOOR_R_DEG`` per axis) is added to its inverse. Open3D's point-to-point information
(:func:`open3d_information`) is for reference only: it is confident along a featureless drift.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from muqi_graph.backend import scan_context as sc
from muqi_graph.backend.constraint import MIN_RANGE, marginal_eigen, valid_points  # noqa: F401 (MIN_RANGE: loops.MIN_RANGE)
from muqi_graph.backend.settings import LoopConfig
from muqi_graph.backend.sweeps import Sweep
from muqi_graph.geometry import invert

# --- settings not (yet) in LoopConfig ---------------------------------------------------------
# heading disagreement always tolerated between estimate and loop, deg
HEADING_DRIFT_BASE_DEG = 10.0
HEADING_DRIFT_DEG_PER_M = 0.2  # and its growth with the travel between the two sweeps, deg/m
MAX_TILT_DEG = 5.0  # roll / pitch of a loop between two poses of a ground robot
# the earlier rule (degenerate_axis="refuse"): smallest marginal translation eigenvalue per
# correspondence below this refused. No threshold on this figure separates slid loops from good
# ones on repeated mine laps, hence "loosen" (docs/decisions/loop-acceptance.md)
MIN_TRANSLATION_CONSTRAINT = 0.07
MIN_ROTATION_CONSTRAINT = 0.05  # m^2, smallest marginal rotation eigenvalue per correspondence
# m: added std along a weak translation axis ("no information", still positive definite)
WEAK_AXIS_SIGMA = 10.0
RESIDUAL_SIGMA_FLOOR = 0.005  # m
SIGMA_FLOOR_T = 0.02  # m, per axis
SIGMA_FLOOR_R_DEG = 0.25  # deg, per axis
COARSE_LEVELS = ((4.0, 8.0), (2.0, 3.0), (1.0, 1.0))  # (voxel, max correspondence) multipliers
ICP_ITERATIONS = (20, 15, 15)
# a neighbourhood is a plane when its smallest / middle eigenvalue is below this
PLANAR_MAX_RATIO = 0.15
# m and rad: a registration's result is rounded to this (:func:`reproducible`)
REPRODUCIBLE_STEP = 1e-9
POINT_TO_PLANE_ITERATION_FACTOR = 2  # its iterations are cheaper and take smaller steps than GICP's
ICP_RELATIVE_CHANGE = 1e-4  # ICP stops when fitness and RMSE change less than this (relative)
SC_KEYS = 10  # ring-key neighbours compared with the full descriptor distance
SC_Z_MIN = 0.10  # m: the descriptor sees the vertical structure between floor and ...
SC_Z_MAX = 2.00  # ... this height (floor and ceiling would fill every bin alike)
SC_RING_BLUR = 2.0  # rings: Gaussian smoothing along the range axis (tolerates ~0.5 m offsets)
# submaps kept during verification (bounds memory; rebuilding one gives the same submap)
SUBMAP_CACHE = 16


@dataclass
class LoopCandidate:
    """A pair of sweeps that may see the same place. ``initial_guess`` is T_i_j (4, 4)."""

    i: int
    j: int
    source: str  # "proximity" | "scan_context"
    initial_guess: np.ndarray
    descriptor_distance: float | None = None


@dataclass
class LoopResult:
    """Verification of a candidate.

    Attributes:
        candidate: what was verified.
        accepted: whether the loop is safe to add to the graph.
        reason: "ok" or the first check that failed.
        T_ij: (4, 4) verified pose of sweep j in sweep i's frame (the ICP result even if refused).
        information: (6, 6) inverse covariance of T_ij, order (tx, ty, tz, rx, ry, rz) for a
            right perturbation T_ij exp(xi) (see the module docstring for the noise model).
        fitness: fraction of source (j) points within ``max_correspondence`` of the target.
        inlier_rmse: point-to-plane RMSE of those inliers whose target neighbourhood is a plane
            (``_planar``), m (independent of point density).
        overlap: min of the fractions of both submaps within ``max_correspondence`` of the other.
        details: further figures (correction_m, tilt_deg, translation_constraint,
            rotation_constraint, time_s).
        hessian: (6, 6) point-to-plane normal matrix per inlier correspondence, (t, r) order,
            tangent space in sweep j's frame (``Hn`` of :mod:`~muqi_graph.backend.constraint`);
            zeros when the registration failed.
        T_registered: (4, 4) what the registration returned (``T_ij`` before any remapping).
    """

    candidate: LoopCandidate
    accepted: bool
    reason: str
    T_ij: np.ndarray
    information: np.ndarray
    fitness: float
    inlier_rmse: float
    overlap: float
    details: dict[str, float] = field(default_factory=dict)
    hessian: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))
    T_registered: np.ndarray = field(default_factory=lambda: np.full((4, 4), np.nan))


# --- candidates -------------------------------------------------------------------------------


def path_lengths(poses: list[np.ndarray]) -> np.ndarray:
    """(n,) cumulative path length of the estimated positions, m."""
    p = np.array([np.asarray(T)[:3, 3] for T in poses]).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def search_radius(cfg: LoopConfig, travel: np.ndarray | float) -> np.ndarray | float:
    """Proximity radius (m) for two sweeps ``travel`` m apart along the path."""
    return cfg.search_radius + cfg.drift_fraction * np.asarray(travel)


def sweep_descriptor(sweep: Sweep) -> np.ndarray:
    """Scan Context of a sweep (vertical structure in the band SC_Z_MIN..SC_Z_MAX, ring blur)."""
    from scipy.ndimage import gaussian_filter1d

    p = valid_points(sweep)
    p = p[(p[:, 2] > SC_Z_MIN) & (p[:, 2] < SC_Z_MAX)]
    d = sc.descriptor(p)
    if SC_RING_BLUR > 0:
        d = gaussian_filter1d(d, SC_RING_BLUR, axis=0, mode="nearest")
    return d


def find_candidates(
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    cfg: LoopConfig,
    descriptors: list[np.ndarray] | None = None,
) -> list[LoopCandidate]:
    """Loop candidates (i < j) by pose proximity and Scan Context (rules in the module docstring).

    ``poses`` are the current estimates of T_world_sweep (4, 4), one per sweep; ``descriptors``
    (optional) the precomputed :func:`sweep_descriptor` of every sweep.
    """
    n = len(sweeps)
    if len(poses) != n:
        raise ValueError(f"{n} sweeps but {len(poses)} poses")
    if n < 2 or not cfg.enabled:
        return []
    P = np.array([np.asarray(T, dtype=np.float64) for T in poses])
    xyz = P[:, :3, 3]
    s = path_lengths(list(P))
    cache: dict[int, np.ndarray] = {} if descriptors is None else dict(enumerate(descriptors))

    # computed when first needed (one candidate per sweep needs few)
    def desc(k: int) -> np.ndarray:
        if k not in cache:
            cache[k] = sweep_descriptor(sweeps[k])
        return cache[k]

    out: list[LoopCandidate] = []
    for j in range(n):
        earlier = (s[j] - s[:j]) >= cfg.min_travel
        allowed = np.zeros(n, dtype=bool)
        allowed[:j] = earlier
        if not allowed.any():
            continue
        dist = np.linalg.norm(xyz[:j] - xyz[j], axis=1)
        radius = np.asarray(search_radius(cfg, s[j] - s[:j]))
        near = np.nonzero(earlier & (dist <= radius))[0]
        # proximity pairs nearest first: Scan Context cannot rank them in self-similar drifts
        # (descriptor distances < 0.01 for places 15 m apart in the mine world)
        prox = sorted((int(i) for i in near), key=lambda i: dist[i] / radius[i])
        sc_dist: dict[int, float] = {}  # i -> descriptor distance
        if cfg.use_scan_context:
            # ranking by descriptor needs every pair; otherwise only the nearest is reported
            ranked = prox if cfg.max_candidates_per_sweep > 1 else prox[:1]
            sc_dist = {i: sc.distance(desc(i), desc(j))[0] for i in ranked}
        # Scan Context ranks the same pairs by place similarity; a pair outside the radius is not
        # proposed, as it could never pass the consistency gate of :func:`_check_consistency`
        by_sc = sorted(
            (i for i in prox if sc_dist.get(i, np.inf) <= cfg.scan_context_threshold),
            key=lambda i: sc_dist[i],
        )
        chosen: dict[int, str] = {}
        for a, b in zip(prox, by_sc + [None] * len(prox)):
            for i, source in ((a, "proximity"), (b, "scan_context")):
                if i is not None and i not in chosen and len(chosen) < cfg.max_candidates_per_sweep:
                    chosen[i] = source
        for i, source in chosen.items():
            out.append(LoopCandidate(i, j, source, invert(P[i]) @ P[j], sc_dist.get(i)))
    return out


# --- verification -----------------------------------------------------------------------------


@dataclass
class _Submap:
    levels: list[o3d.geometry.PointCloud]  # coarse to fine, with normals and covariances
    fine_xyz: np.ndarray
    fine_normals: np.ndarray
    tree: cKDTree
    fine_planar: np.ndarray  # (N,) bool: the point's neighbourhood is a plane (:func:`_planar`)


def _cloud(xyz: np.ndarray, voxel: float) -> tuple[o3d.geometry.PointCloud, np.ndarray]:
    """Voxel-filtered cloud with the neighbourhood covariances GICP needs and the normals
    point-to-plane ICP needs (their smallest principal axes: one neighbourhood search and one
    eigendecomposition for both, sign irrelevant here), and which points are planar
    (:func:`_planar`)."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pc = pc.voxel_down_sample(voxel)
    pc.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=3.0 * voxel, max_nn=30))
    cov = np.asarray(pc.covariances)
    w, V = np.linalg.eigh(cov) if len(cov) else (np.zeros((0, 3)), np.zeros((0, 3, 3)))
    pc.normals = o3d.utility.Vector3dVector(V[:, :, 0])
    return pc, _planar(w)


def _planar(eigenvalues: np.ndarray) -> np.ndarray:
    """(N,) bool of the neighbourhood covariances' ascending eigenvalues (N, 3): whether each is
    a plane, i.e. its smallest eigenvalue is below ``PLANAR_MAX_RATIO`` times the middle one. A
    nodding lidar's sparse scan lines leave many neighbourhoods nearly collinear: their "normal"
    is any direction across the line, and a point-to-plane residual or constraint along it
    measures nothing."""
    return eigenvalues[:, 0] < PLANAR_MAX_RATIO * eigenvalues[:, 1]


def build_submap(sweeps: list[Sweep], poses: list[np.ndarray], c: int, cfg: LoopConfig) -> _Submap:
    """Sweep ``c`` and ``cfg.submap_sweeps`` neighbours each side, in sweep c's frame."""
    T_c_inv = invert(np.asarray(poses[c]))
    parts = []
    for k in range(max(0, c - cfg.submap_sweeps), min(len(sweeps), c + cfg.submap_sweeps + 1)):
        T = T_c_inv @ np.asarray(poses[k])
        p = valid_points(sweeps[k])
        parts.append(p @ T[:3, :3].T + T[:3, 3])
    xyz = np.concatenate(parts) if parts else np.zeros((0, 3))
    levels = [_cloud(xyz, cfg.voxel_size * mult) for mult, _ in COARSE_LEVELS]
    fine, fine_planar = levels[-1]
    fx = np.asarray(fine.points)
    tree = cKDTree(fx) if len(fx) else cKDTree(np.full((1, 3), 1e9))
    return _Submap([pc for pc, _ in levels], fx, np.asarray(fine.normals), tree, fine_planar)


def _relative_tilt_deg(T: np.ndarray) -> float:
    z = T[:3, :3] @ np.array([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))


def _register(src: _Submap, tgt: _Submap, guess: np.ndarray, cfg: LoopConfig) -> np.ndarray:
    """Coarse-to-fine registration of ``src`` onto ``tgt`` from ``guess`` (T_tgt_src, (4, 4)):
    point-to-plane ICP (``cfg.registration``, default) or generalized ICP. NaNs if it diverges."""
    reg = o3d.pipelines.registration
    T = np.asarray(guess, dtype=np.float64).copy()
    levels = zip(COARSE_LEVELS, ICP_ITERATIONS, src.levels, tgt.levels)
    for (_, corr_mult), it, s_pc, t_pc in levels:
        if len(s_pc.points) < 10 or len(t_pc.points) < 10:
            continue
        max_corr = cfg.max_correspondence * corr_mult
        p2p = cfg.registration == "point_to_plane"
        crit = reg.ICPConvergenceCriteria(
            relative_fitness=ICP_RELATIVE_CHANGE,
            relative_rmse=ICP_RELATIVE_CHANGE,
            max_iteration=it * POINT_TO_PLANE_ITERATION_FACTOR if p2p else it,
        )
        if p2p:
            res = reg.registration_icp(
                s_pc, t_pc, max_corr, T, reg.TransformationEstimationPointToPlane(), crit
            )
        else:
            res = reg.registration_generalized_icp(
                s_pc, t_pc, max_corr, T, reg.TransformationEstimationForGeneralizedICP(), crit
            )
        T_new = np.asarray(res.transformation)
        if not np.isfinite(T_new).all():  # the solver breaks down on a degenerate problem
            return np.full((4, 4), np.nan)
        T = T_new.copy()
    return reproducible(T)


def reproducible(T: np.ndarray) -> np.ndarray:
    """``T`` (4, 4) rounded to ``REPRODUCIBLE_STEP`` in translation (m) and rotation vector (rad).

    Open3D's ICP sums its normal equations over threads in whatever order they finish, so the
    last bits of a registration vary from run to run (docs/hardening.md, "Determinism");
    everything after it (gates, information, the graph) is deterministic, so rounding here makes
    the same input give the same loops (tests/test_loops.py). A value within 1e-15 of a rounding
    boundary could still flip; at 1e-9 steps that is about one loop in a million."""
    out = np.eye(4)
    rv = (
        np.round(Rotation.from_matrix(T[:3, :3]).as_rotvec() / REPRODUCIBLE_STEP)
        * REPRODUCIBLE_STEP
    )
    out[:3, :3] = Rotation.from_rotvec(rv).as_matrix()
    out[:3, 3] = np.round(T[:3, 3] / REPRODUCIBLE_STEP) * REPRODUCIBLE_STEP
    return out


def _verify(sub_i: _Submap, sub_j: _Submap, cand: LoopCandidate, cfg: LoopConfig) -> LoopResult:
    """Register j's submap onto i's, measure the figures, then apply the checks (:func:`decide`)."""
    t0 = time.perf_counter()
    T = _register(sub_j, sub_i, cand.initial_guess, cfg)
    if not np.isfinite(T).all():
        guess = np.asarray(cand.initial_guess).copy()
        return LoopResult(
            cand,
            False,
            "degenerate: registration diverged",
            guess,
            np.zeros((6, 6)),
            0.0,
            float("inf"),
            0.0,
            {"time_s": time.perf_counter() - t0},
        )  # T_registered: NaN
    mc = cfg.max_correspondence
    src = sub_j.fine_xyz
    src_i = src @ T[:3, :3].T + T[:3, 3]
    d_st, idx = sub_i.tree.query(src_i, distance_upper_bound=mc, workers=-1)
    inl = np.isfinite(d_st)
    fitness = float(inl.mean()) if len(src) else 0.0
    # target -> source: target points in j's frame
    Ti = invert(T)
    tgt_j = sub_i.fine_xyz @ Ti[:3, :3].T + Ti[:3, 3]
    d_ts, _ = sub_j.tree.query(tgt_j, distance_upper_bound=mc, workers=-1)
    overlap = min(fitness, float(np.isfinite(d_ts).mean()) if len(tgt_j) else 0.0)
    # residuals and information only where the target is a plane (_planar): ``plane`` (M,) bool
    plane = inl.copy()
    plane[inl] = sub_i.fine_planar[idx[inl]]
    normals = sub_i.fine_normals[idx[plane]]
    resid = np.einsum("ij,ij->i", src_i[plane] - sub_i.fine_xyz[idx[plane]], normals)
    # point-to-plane RMSE: independent of the sampling density (point-to-point NN distances
    # include the point spacing); this is the ``inlier_rmse`` compared with ``cfg.max_rmse``
    rmse = float(np.sqrt(np.mean(resid**2))) if plane.any() else float("inf")
    n_src = normals @ T[:3, :3]  # target normals in the source frame (rows: R^T n)
    J = np.hstack([n_src, np.cross(src[plane], n_src)])
    Hn = J.T @ J / max(len(J), 1)
    details = {"inliers": float(plane.sum()), "time_s": time.perf_counter() - t0}
    res = LoopResult(
        cand, False, "", T, np.zeros((6, 6)), fitness, rmse, overlap, details, Hn, T.copy()
    )
    return decide(res, cfg)


def loop_information(
    Hn: np.ndarray, inliers: int, rmse: float, weak_axis: np.ndarray | None = None
) -> np.ndarray:
    """(6, 6) information of a loop, (t, r) order (module docstring), from its per-correspondence
    normal matrix ``Hn``, its number of inliers and their point-to-plane RMSE (m).

    ``weak_axis`` (3,) or (k, 3): translation directions (unit, sweep j's frame) the
    registration does not constrain; the covariance gets ``WEAK_AXIS_SIGMA**2`` more along each,
    so the loop says nothing there (not zero information: GTSAM's Gaussian model needs a
    positive definite matrix)."""
    sigma2 = max(rmse**2 if np.isfinite(rmse) else 0.0, RESIDUAL_SIGMA_FLOOR**2)
    info_raw = Hn * max(inliers, 1) / sigma2
    floor = np.diag([SIGMA_FLOOR_T**2] * 3 + [np.radians(SIGMA_FLOOR_R_DEG) ** 2] * 3)
    try:
        cov = np.linalg.inv(info_raw + 1e-9 * np.eye(6)) + floor
        if weak_axis is not None:
            for a in np.asarray(weak_axis, dtype=float).reshape(-1, 3):
                v = np.concatenate([a, np.zeros(3)])
                cov = cov + WEAK_AXIS_SIGMA**2 * np.outer(v, v)
        info = np.linalg.inv(cov)
    except np.linalg.LinAlgError:
        info = np.zeros((6, 6))
    return 0.5 * (info + info.T)


def remap_along(T_reg: np.ndarray, guess: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``T_reg`` (4, 4, T_i_j) with its translation along ``axis`` (3,, unit, sweep j's frame)
    replaced by the initial guess's: the solution remapping of Zhang, Kaess & Singh (ICRA 2016,
    "On degeneracy of optimization-based state estimation problems"): along a direction the
    registration cannot observe, its answer is where the optimiser slid to, not a measurement,
    so the prior (the trajectory estimate the guess came from) is kept there."""
    a = T_reg[:3, :3] @ axis  # the axis in sweep i's frame
    T = np.asarray(T_reg, dtype=np.float64).copy()
    T[:3, 3] += float((np.asarray(guess)[:3, 3] - T_reg[:3, 3]) @ a) * a
    return T


def decide(res: LoopResult, cfg: LoopConfig) -> LoopResult:
    """Apply the acceptance checks (module docstring) to a measured registration, in place.

    Sets ``accepted``, ``reason``, ``T_ij`` (``T_registered``, remapped along a weak axis) and
    ``information`` from ``T_registered``, ``hessian`` and the figures, so the same
    registration can be judged again with another ``cfg``."""
    cand, T = res.candidate, res.T_registered
    if not np.isfinite(T).all():  # the registration diverged: nothing to judge
        return res
    inliers = int(res.details.get("inliers", 0))
    if inliers >= 6:
        wt, vt, wr, _ = marginal_eigen(res.hessian)
    else:
        wt, vt, wr = np.zeros(3), np.eye(3), np.zeros(3)
    lam3 = np.asarray(wt, dtype=float)
    lam_t, lam_t2, axis_t, lam_r = float(wt[0]), float(wt[1]), vt[:, 0], float(wr[0])
    weak = np.zeros((0, 3))
    if cfg.degenerate_axis == "loosen":
        n_weak = int(np.sum(lam3 < cfg.weak_constraint))
        if 1 <= n_weak <= cfg.max_weak_directions:
            weak = vt[:, :n_weak].T
            for axis in weak:  # orthogonal axes: each remapping keeps the others' components
                T = remap_along(T, cand.initial_guess, axis)
    corr = invert(cand.initial_guess) @ T
    correction = float(np.linalg.norm(corr[:3, 3]))
    tilt = _relative_tilt_deg(T)
    ax = T[:3, :3] @ axis_t  # in sweep i's frame, for the messages
    axis_txt = f"({ax[0]:+.2f}, {ax[1]:+.2f}, {ax[2]:+.2f})"

    reason = "ok"
    if res.fitness < cfg.min_fitness:
        reason = f"fitness {res.fitness:.2f} < {cfg.min_fitness}"
    elif res.inlier_rmse > cfg.max_rmse:
        reason = f"rmse {res.inlier_rmse:.3f} m > {cfg.max_rmse} m"
    elif res.overlap < cfg.min_overlap:
        reason = f"overlap {res.overlap:.2f} < {cfg.min_overlap}"
    elif correction > cfg.max_correction:
        reason = f"correction {correction:.1f} m > {cfg.max_correction} m"
    elif tilt > MAX_TILT_DEG:
        reason = f"tilt {tilt:.1f} deg > {MAX_TILT_DEG} deg"
    elif cfg.degenerate_axis == "refuse" and lam_t < MIN_TRANSLATION_CONSTRAINT:
        reason = (
            f"degenerate: translation along {axis_txt} "
            f"constraint {lam_t:.3f} < {MIN_TRANSLATION_CONSTRAINT}"
        )
    elif cfg.degenerate_axis == "loosen" and lam3[cfg.max_weak_directions] < cfg.weak_constraint:
        k = cfg.max_weak_directions + 1
        reason = (
            f"degenerate: {k} translation directions constraint "
            + ", ".join(f"{v:.3f}" for v in lam3[:k])
            + f" < {cfg.weak_constraint}"
        )
    elif lam_r < MIN_ROTATION_CONSTRAINT:
        reason = f"degenerate: rotation constraint {lam_r:.3f} m^2 < {MIN_ROTATION_CONSTRAINT}"
    res.accepted, res.reason, res.T_ij = reason == "ok", reason, T
    res.information = loop_information(
        res.hessian, inliers, res.inlier_rmse, weak if len(weak) else None
    )
    res.details.update(
        {
            "correction_m": correction,
            "tilt_deg": tilt,
            "translation_constraint": lam_t,
            "translation_constraint_2": lam_t2,
            "rotation_constraint": lam_r,
            "translation_constraint_3": float(lam3[2]),
            "weak_axis": float(len(weak)),  # how many directions were loosened (0, 1, 2)
        }
    )
    return res


def _check_consistency(
    result: LoopResult, poses: list[np.ndarray], travel: float, cfg: LoopConfig
) -> LoopResult:
    """Refuse an accepted loop that contradicts the trajectory estimate by more than its drift.

    The estimate (odometry or KISS-ICP) drifts by at most ``search_radius(travel)`` in position
    and ``HEADING_DRIFT_BASE_DEG + HEADING_DRIFT_DEG_PER_M * travel`` in heading between the two
    sweeps; a registration that lands outside that (e.g. a 180 deg flip in a symmetric room, found
    from a Scan Context guess) is a wrong place, however good its fit.
    """
    if not result.accepted:
        return result
    c = result.candidate
    E = invert(invert(poses[c.i]) @ poses[c.j]) @ result.T_ij
    dt = float(np.linalg.norm(E[:3, 3]))
    dr = rotation_angle_deg(E)
    max_t = float(search_radius(cfg, travel))
    max_r = HEADING_DRIFT_BASE_DEG + HEADING_DRIFT_DEG_PER_M * travel
    result.details.update({"estimate_disagreement_m": dt, "estimate_disagreement_deg": dr})
    if dt > max_t or dr > max_r:
        result.accepted = False
        result.reason = (
            f"inconsistent with the trajectory estimate: {dt:.2f} m / {dr:.1f} deg "
            f"> {max_t:.2f} m / {max_r:.1f} deg allowed after {travel:.1f} m"
        )
    return result


def verify_candidate(
    sweeps: list[Sweep], poses: list[np.ndarray], cand: LoopCandidate, cfg: LoopConfig
) -> LoopResult:
    """Register the submap around ``cand.j`` to the one around ``cand.i`` and check the result."""
    sub_i = build_submap(sweeps, poses, cand.i, cfg)
    sub_j = build_submap(sweeps, poses, cand.j, cfg)
    return _verify(sub_i, sub_j, cand, cfg)


def open3d_information(
    sweeps: list[Sweep], poses: list[np.ndarray], result: LoopResult, cfg: LoopConfig
) -> np.ndarray:
    """Open3D's point-to-point information of a result in (t, r) order, unit noise (reference)."""
    sub_i = build_submap(sweeps, poses, result.candidate.i, cfg)
    sub_j = build_submap(sweeps, poses, result.candidate.j, cfg)
    info = np.asarray(
        o3d.pipelines.registration.get_information_matrix_from_point_clouds(
            sub_j.levels[-1], sub_i.levels[-1], cfg.max_correspondence, result.T_ij
        )
    )
    order = [3, 4, 5, 0, 1, 2]
    return info[np.ix_(order, order)]


def detect_loops(
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    cfg: LoopConfig,
    progress: Callable[[int, int], None] | None = None,
    step_covariances: list[np.ndarray] | None = None,
    doubtful: set[int] | None = None,
) -> list[LoopResult]:
    """Candidates, then verification of each (submaps cached), then the consistency gate of each
    accepted loop against ``poses`` (the trajectory estimate); ``progress(done, total)``.

    With ``step_covariances`` ((n - 1) covariances (6, 6, g2o order) of the odometry between
    consecutive sweeps) and ``cfg.pairwise_consistency``, only the largest set of accepted loops
    that agree pair by pair with each other and the odometry stays accepted
    (:mod:`~muqi_graph.backend.loop_consistency`). ``doubtful``: sweeps whose points are in doubt
    (see :func:`judge_loops`)."""
    if not cfg.enabled:
        return []
    results = register_pairs(sweeps, poses, find_candidates(sweeps, poses, cfg), cfg, progress)
    return judge_loops(results, poses, cfg, step_covariances, doubtful)


def register_pairs(
    sweeps: list[Sweep],
    poses: list[np.ndarray],
    cands: list[LoopCandidate],
    cfg: LoopConfig,
    progress: Callable[[int, int], None] | None = None,
) -> list[LoopResult]:
    """Verification of each candidate (:func:`verify_candidate`, submaps built once while they
    are cached, from ``poses``), in order; ``progress(done, total)``."""
    # least recently used submaps are dropped: candidates come in order of j, so j's submap is
    # reused while the i's vary; a submap is a few MB (three voxel levels with covariances)
    cache: OrderedDict[int, _Submap] = OrderedDict()

    def sub(c: int) -> _Submap:
        if c in cache:
            cache.move_to_end(c)
        else:
            cache[c] = build_submap(sweeps, poses, c, cfg)
            if len(cache) > SUBMAP_CACHE:
                cache.popitem(last=False)
        return cache[c]

    results = []
    for k, cand in enumerate(cands):
        results.append(_verify(sub(cand.i), sub(cand.j), cand, cfg))
        if progress is not None:
            progress(k + 1, len(cands))
    return results


def judge_loops(
    results: list[LoopResult],
    poses: list[np.ndarray],
    cfg: LoopConfig,
    step_covariances: list[np.ndarray] | None = None,
    doubtful: set[int] | None = None,
) -> list[LoopResult]:
    """Judge registrations (from :func:`detect_loops`, possibly made under another config) with
    ``cfg``: :func:`decide`, the consistency gate against ``poses``, then the pairwise
    consistency (see :func:`detect_loops`). Returns new results; the inputs are not modified.

    ``doubtful``: indices of sweeps in a degraded segment (``backend/health.py``
    :func:`~muqi_graph.backend.health.doubtful_sweeps`): a loop touching one is refused, as the
    sweep's points are in doubt (deskewed by slipping wheels, placed with a lagging tilt)."""
    import copy

    from muqi_graph.backend.loop_consistency import OdometryCovariance, reject_inconsistent

    travel = path_lengths(poses)
    out = []
    for res in results:
        r = decide(copy.deepcopy(res), cfg)
        c = r.candidate
        r = _check_consistency(r, poses, float(travel[c.j] - travel[c.i]), cfg)
        if r.accepted and doubtful and (c.i in doubtful or c.j in doubtful):
            r.accepted = False
            r.reason = (
                f"sweep {c.i if c.i in doubtful else c.j} is in a degraded segment "
                "(metrics.json health)"
            )
        out.append(r)
    if cfg.pairwise_consistency and step_covariances is not None:
        reject_inconsistent(
            out, OdometryCovariance(poses, step_covariances), cfg.pairwise_confidence
        )
    return out


def rotation_angle_deg(T: np.ndarray) -> float:
    """Angle of the rotation part of a (4, 4) transform, deg."""
    return float(np.degrees(Rotation.from_matrix(np.asarray(T)[:3, :3]).magnitude()))


#: the check a refusal's ``reason`` comes from, by the reason's first words (:func:`decide`,
#: :func:`_check_consistency`, :func:`judge_loops`, ``loop_consistency.reject_inconsistent``)
REJECTION_KINDS = (
    ("fitness", "fitness"),
    ("rmse", "rmse"),
    ("overlap", "overlap"),
    ("correction", "correction"),
    ("tilt", "tilt"),
    ("degenerate: registration diverged", "diverged"),
    ("degenerate: rotation", "degenerate rotation"),
    ("degenerate", "degenerate translation"),
    ("inconsistent with the trajectory estimate", "inconsistent with the estimate"),
    ("pairwise inconsistent", "pairwise inconsistent"),
    ("sweep", "degraded segment"),
)


def rejection_kind(reason: str) -> str:
    """The check (a short key of :data:`REJECTION_KINDS`) that refused a loop with ``reason``;
    "other" for a reason none of them writes."""
    for prefix, kind in REJECTION_KINDS:
        if reason.startswith(prefix):
            return kind
    return "other"


def rejection_counts(results: list[LoopResult]) -> dict[str, int]:
    """How many refused loops each check refused (:func:`rejection_kind`), most first; the
    accepted ones are not counted."""
    counts: dict[str, int] = {}
    for r in results:
        if not r.accepted:
            kind = rejection_kind(r.reason)
            counts[kind] = counts.get(kind, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))
