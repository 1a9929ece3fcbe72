"""The base's motion from the nodding lidar alone, for a mission without wheel odometry.

A half-nod lasts seconds (8.8 s on muqi), and the base moves a metre in it: a sweep placed as if
the base stood still is smeared by that metre, and KISS-ICP, which registers it with one pose,
stays where it started (docs/foreign-bags.md). Here each sweep is registered to a local map of the
sweeps before it with poses at knots every second of it (screw-linear in between, as CT-ICP does
with two), point to plane, with priors from the previous sweep: its last pose, its speed, and a
smooth correction. A warm-up pass over the first sweeps gives the speed the first one is placed
with. The poses are a stream that takes the wheel odometry's place for the deskew and KISS-ICP's
prior (backend/pipeline.py).

Hand-written rather than KISS-ICP or open3d's ICP: neither estimates the motion within a sweep
nor takes a prior on the pose.

Frames: the stream is ``T_start_base``: base_link at the first scan is the origin; metres.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from muqi_graph.backend.beams import interpolate_poses
from muqi_graph.backend.ingest import PoseStream
from muqi_graph.backend.settings import LidarMotionConfig
from muqi_graph.backend.sweeps import Sweep
from muqi_graph.geometry import invert, quats_from_matrices, se3_exp, se3_log

MIN_POINTS = 100
"""A sweep with fewer valid points is not registered: its poses are the prediction."""
LIDAR_GYRO = True
"""Without an IMU, the heading from the lidar's slices (backend/lidar_gyro.py) stands in for the
gyro's rotation."""
LIDAR_GYRO_RATE_SIGMA_DEG = 0.5
"""deg per knot: how fast the lidar gyro's rotation may need correcting (the IMU's:
``cfg.gyro_rate_sigma_deg``); its yaw is interpolated over the nod's blind ends."""


def voxel_keep(points: np.ndarray, voxel: float) -> np.ndarray:
    """Indices (sorted) of one point per ``voxel``-sized cell of ``points`` (N, 3): the first."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return np.sort(first)


def plane_normals(
    points: np.ndarray, tree: cKDTree, query: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (Q, 3) at ``query`` (Q, 3) from their ``k`` nearest of ``points`` (N, 3;
    ``tree`` over them), and whether each neighbourhood is planar (Q,): its smallest spread is
    under a tenth of the next."""
    _, nb = tree.query(query, k=k)
    q = points[nb] - points[nb].mean(axis=1, keepdims=True)
    evals, evecs = np.linalg.eigh(np.einsum("nki,nkj->nij", q, q) / k)
    return evecs[:, :, 0], evals[:, 0] < 0.1 * evals[:, 1]


class LocalMap:
    """Points (N, 3) in the stream's frame with unit normals, one per ``voxel``; only those within
    ``radius`` m of the last position are kept. Normals come from the 3D neighbourhood at
    insertion (a scan line alone has none); points whose neighbourhood is not planar are not
    targets."""

    def __init__(self, voxel: float, radius: float, neighbours: int = 10) -> None:
        self.voxel, self.radius, self.k = voxel, radius, neighbours
        self.points = np.zeros((0, 3))
        self.normals = np.zeros((0, 3))
        self.tree: cKDTree | None = None

    def add(self, points: np.ndarray, centre: np.ndarray) -> None:
        """Insert ``points`` (M, 3) and crop to ``radius`` around ``centre`` (3,)."""
        allp = np.concatenate([self.points, points])
        keep = voxel_keep(allp, self.voxel)
        keep = keep[np.linalg.norm(allp[keep] - centre, axis=1) < self.radius]
        n_old = len(self.points)
        old = keep[keep < n_old]
        new = keep[keep >= n_old]
        pts = allp[keep]
        tree = cKDTree(pts)
        new_pts = allp[new]
        normals = np.zeros((0, 3))
        planar = np.zeros(0, dtype=bool)
        if len(new_pts) and len(pts) >= self.k:
            normals, planar = plane_normals(pts, tree, new_pts, self.k)
        self.points = np.concatenate([self.points[old], new_pts[planar]])
        self.normals = np.concatenate([self.normals[old], normals[planar]])
        self.tree = cKDTree(self.points) if len(self.points) else None


def _knot_stream(knots: list[np.ndarray]) -> PoseStream:
    """Knots (4, 4) evenly spread over s in [0, 1] as a stream."""
    arr = np.asarray(knots)
    return PoseStream(
        np.linspace(0.0, 1.0, len(knots)),
        arr[:, :3, 3].copy(),
        quats_from_matrices(arr[:, :3, :3]),
        "",
    )


def _placed(points: np.ndarray, s: np.ndarray, knots: list[np.ndarray]) -> np.ndarray:
    """``points`` (N, 3) moved by the knots' motion at their ``s`` (N,): (N, 3)."""
    R, t = interpolate_poses(_knot_stream(knots), s)
    return np.einsum("nij,nj->ni", R, points) + t


def _information(sigma_m: float, sigma_deg: float) -> np.ndarray:
    return np.array([1.0 / sigma_m**2] * 3 + [1.0 / np.deg2rad(sigma_deg) ** 2] * 3)


def register_sweep(
    points: np.ndarray,
    s: np.ndarray,
    local: LocalMap,
    knots: list[np.ndarray],
    cfg: LidarMotionConfig,
    hold: int = 0,
) -> list[np.ndarray]:
    """The poses (4, 4) at a sweep's knots (evenly spread in time over it, the motion between
    two screw-linear) that place its ``points`` (N, 3, each in base_link at its own beam time,
    ``s`` (N,) in [0, 1] from first to last beam) on ``local``.

    Gauss-Newton, point to plane with a Cauchy kernel. Priors: knot ``hold`` stays where it is
    given (the previous sweep's end) and the motion next to it stays the guess's (without it, an
    up-nod moving at v and the next down-nod at -v place every beam alike); every knot loosely
    near its guess (the constant-velocity prediction); the corrections change smoothly from knot
    to knot (second differences).
    """
    assert local.tree is not None
    m = len(knots) - 1
    size = 6 * (m + 1)
    P = np.zeros((size, size))
    loose = np.diag(_information(cfg.motion_sigma_m, cfg.motion_sigma_deg))
    for j in range(m + 1):
        P[6 * j : 6 * j + 6, 6 * j : 6 * j + 6] += loose
    h = 6 * hold
    P[h : h + 6, h : h + 6] += np.diag(_information(cfg.hold_sigma_m, cfg.hold_sigma_deg))
    smooth = np.diag(_information(cfg.smooth_sigma_m, cfg.smooth_sigma_deg))
    for j in range(1, m):  # (x_{j-1} - 2 x_j + x_{j+1}) ~ 0
        D = np.zeros((6, size))
        D[:, 6 * (j - 1) : 6 * j] = np.eye(6)
        D[:, 6 * j : 6 * j + 6] = -2.0 * np.eye(6)
        D[:, 6 * (j + 1) : 6 * (j + 2)] = np.eye(6)
        P += D.T @ smooth @ D
    if m >= 1:  # the speed carries over from the guess at the held end (the previous sweep's)
        nxt = hold + 1 if hold < m else hold - 1
        D = np.zeros((6, size))
        D[:, 6 * hold : 6 * hold + 6] = -np.eye(6)
        D[:, 6 * nxt : 6 * nxt + 6] = np.eye(6)
        P += D.T @ smooth @ D
    if cfg.rotation_rate_sigma_deg is not None:  # a gyro: the rotation's correction barely moves
        rate = np.diag([0.0] * 3 + [1.0 / np.deg2rad(cfg.rotation_rate_sigma_deg) ** 2] * 3)
        for j in range(m):
            D = np.zeros((6, size))
            D[:, 6 * j : 6 * j + 6] = -np.eye(6)
            D[:, 6 * (j + 1) : 6 * (j + 2)] = np.eye(6)
            P += D.T @ rate @ D
    T = [k.copy() for k in knots]
    offset = np.zeros(size)
    seg = np.minimum((s * m).astype(np.int64), m - 1)
    u = s * m - seg
    for it in range(cfg.iterations):
        radius = cfg.max_correspondence_m * (1.0 if it < cfg.iterations // 2 else 0.5)
        p = _placed(points, s, T)
        dist, idx = local.tree.query(p, k=1, distance_upper_bound=radius)
        ok = np.isfinite(dist)
        A = P.copy()
        g = P @ offset
        if ok.sum() >= 12:
            pp, n = p[ok], local.normals[idx[ok]]
            r = np.einsum("ij,ij->i", n, pp - local.points[idx[ok]])
            J6 = np.hstack([n, np.cross(pp, n)])
            w = 1.0 / (1.0 + (r / cfg.kernel_m) ** 2) / cfg.point_sigma_m**2
            so, uo = seg[ok], u[ok]
            for j in range(m):  # the points of segment j pull on knots j and j + 1
                sel = so == j
                if not sel.any():
                    continue
                Jj = np.hstack([J6[sel] * (1.0 - uo[sel])[:, None], J6[sel] * uo[sel][:, None]])
                wj = w[sel]
                b = slice(6 * j, 6 * j + 12)
                A[b, b] += Jj.T @ (Jj * wj[:, None])
                g[b] += Jj.T @ (wj * r[sel])
        step = -np.linalg.solve(A, g)
        T = [se3_exp(step[6 * j : 6 * j + 6]) @ T[j] for j in range(m + 1)]
        offset = offset + step
        if np.linalg.norm(step) < 1e-5:
            break
    return T


def _sweep_input(sweep: Sweep, cfg: LidarMotionConfig) -> tuple[np.ndarray, np.ndarray]:
    """A standing sweep's points (N, 3, in the placeholder's frame: base_link at beam time
    rotated by the gyro where there is one) in the range window, thinned to
    ``cfg.source_voxel_m``, and their ``s`` (N,) in [0, 1] over the sweep."""
    T = sweep.T_odom_ref
    pts = np.asarray(sweep.points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    t = np.asarray(sweep.times, dtype=np.float64) + sweep.t_ref
    r = np.linalg.norm(pts, axis=1)
    keep = np.isfinite(r) & (r > cfg.min_range_m) & (r < cfg.max_range_m)
    pts, t = pts[keep], t[keep]
    sel = voxel_keep(pts, cfg.source_voxel_m)
    span = max(sweep.t_end - sweep.t_start, 1e-9)
    return pts[sel], np.clip((t[sel] - sweep.t_start) / span, 0.0, 1.0)


def _rotated(
    points: np.ndarray, s: np.ndarray, sweep: Sweep, rotation: PoseStream
) -> tuple[np.ndarray, np.ndarray]:
    """A standing sweep's input (:func:`_sweep_input`) turned by ``rotation`` at each beam's
    time: the placeholder the gyro would have given."""
    R, _ = interpolate_poses(rotation, sweep.t_start + s * (sweep.t_end - sweep.t_start))
    return np.einsum("nij,nj->ni", R, points), s


def _knot_count(sweep: Sweep, cfg: LidarMotionConfig) -> int:
    """Segments of a sweep: one per ``cfg.knot_s`` of its duration, at least one."""
    return max(1, int(round((sweep.t_end - sweep.t_start) / cfg.knot_s)))


def _turned(rotation: PoseStream, t0: float, t1: float) -> np.ndarray:
    """The integral (3, 3, s) of the placeholder's rotation over [t0, t1] s: what a velocity in
    base_link (3,) m/s becomes as a displacement, before the correction's rotation."""
    n = max(2, int(np.ceil(abs(t1 - t0) / 0.05)) + 1)
    tau = np.linspace(t0, t1, n)
    R, _ = interpolate_poses(rotation, tau)
    return np.einsum("n,nij->ij", np.diff(tau), 0.5 * (R[1:] + R[:-1]))


def _predict(
    start: np.ndarray,
    velocity: np.ndarray,
    sweep: Sweep,
    m: int,
    rotation: PoseStream | None = None,
) -> list[np.ndarray]:
    """``m + 1`` knots over ``sweep`` from ``start`` (4, 4) at ``velocity`` (6,) per s: the
    correction's body twist; with a ``rotation`` (a gyro's) the translation part is the base's
    velocity in base_link instead, turned as the gyro turns (the base drives forward through a
    turn; a world-frame speed carried over a turn had it drive on the old heading)."""
    span = sweep.t_end - sweep.t_start
    if rotation is None:
        return [start @ se3_exp(velocity * span * j / m) for j in range(m + 1)]
    out = []
    for j in range(m + 1):
        T = start @ se3_exp(np.r_[0.0, 0.0, 0.0, velocity[3:] * span * j / m])
        T[:3, 3] = (
            start[:3, 3]
            + start[:3, :3]
            @ _turned(rotation, sweep.t_start, sweep.t_start + span * j / m)
            @ velocity[:3]
        )
        out.append(T)
    return out


def _velocity(
    knots: list[np.ndarray], sweep: Sweep, rotation: PoseStream | None = None
) -> np.ndarray:
    """The velocity (6,) per s of a sweep as :func:`_predict` takes it, between its inner knots
    where it has them: the first and last knot are held by the few scans at the nod's ends."""
    m = len(knots) - 1
    a, b = (1, m - 1) if m >= 4 else (0, m)
    span = max((sweep.t_end - sweep.t_start) * (b - a) / m, 1e-9)
    twist = se3_log(invert(knots[a]) @ knots[b]) / span
    if rotation is None:
        return twist
    ta = sweep.t_start + (sweep.t_end - sweep.t_start) * a / m
    M = knots[a][:3, :3] @ _turned(rotation, ta, ta + span)
    sv = np.linalg.svd(M, compute_uv=False)
    step = knots[b][:3, 3] - knots[a][:3, 3]
    # the in-plane singular values are span * sinc(turn / 2): below 0.2 past about 300 deg of
    # turn in between, where the mean heading says little and the heading at the end decides
    if sv[-1] < 0.2 * span:
        Rb = knots[b][:3, :3] @ interpolate_poses(rotation, np.array([ta + span]))[0][0]
        return np.r_[Rb.T @ step / span, twist[3:]]
    return np.r_[np.linalg.solve(M, step), twist[3:]]


def _chain(
    sweeps: list[Sweep],
    inputs: list[tuple[np.ndarray, np.ndarray]],
    start_velocity: np.ndarray,
    cfg: LidarMotionConfig,
    progress: Callable[[int, int], None] | None = None,
    rotation: PoseStream | None = None,
    score: bool = False,
) -> tuple[list[list[np.ndarray]], np.ndarray, float]:
    """Every sweep registered to the map of those before it, the first placed at
    ``start_velocity`` (6,: :func:`_predict`'s) from the origin. Returns (the knots of every
    sweep, the last sweep's velocity, with ``score`` the mean share of the registered sweeps'
    points that lie on the map before them (:func:`_on_map`), else 0)."""
    first = sweeps[0]
    knots = [_predict(np.eye(4), start_velocity, first, _knot_count(first, cfg), rotation)]
    knots += [[np.eye(4)] * (_knot_count(sw, cfg) + 1) for sw in sweeps[1:]]
    local = LocalMap(cfg.map_voxel_m, cfg.map_radius_m)
    local.add(_placed(*inputs[0], knots[0]), knots[0][-1][:3, 3])
    velocity = start_velocity
    fits = []
    for k in range(1, len(sweeps)):
        pts, s = inputs[k]
        guess = _predict(knots[k - 1][-1], velocity, sweeps[k], len(knots[k]) - 1, rotation)
        knots[k] = guess
        registered = len(pts) >= MIN_POINTS and local.tree is not None
        if registered:
            knots[k] = register_sweep(pts, s, local, guess, cfg)
        placed = _placed(pts, s, knots[k])
        if registered and score:
            fits.append(_on_map(placed, local))
        local.add(placed, knots[k][-1][:3, 3])
        velocity = _velocity(knots[k], sweeps[k], rotation)
        if progress is not None:
            progress(k, len(sweeps) - 1)
    return knots, velocity, float(np.mean(fits)) if fits else 0.0


ON_MAP_M = 0.05
"""m: a placed point this close to the plane of its nearest map point (within 0.3 m) is on it."""
WARMUP_SPEEDS_M_S = (0.0, 0.1, 0.2, 0.4, 0.8)
"""m/s forward (base_link's x): the speeds the warm-up starts from; the one whose sweeps lie
best on their map is kept (from rest alone, a base at 0.3 m/s was placed 1.6 m short after the
first sweep, docs/foreign-bags.md)."""


def _on_map(points: np.ndarray, local: LocalMap) -> float:
    """The share of ``points`` (N, 3) within ``ON_MAP_M`` of ``local``'s planes."""
    assert local.tree is not None
    dist, idx = local.tree.query(points, k=1, distance_upper_bound=0.3)
    ok = np.isfinite(dist)
    r = np.einsum("ij,ij->i", local.normals[idx[ok]], points[ok] - local.points[idx[ok]])
    return float(np.count_nonzero(np.abs(r) < ON_MAP_M)) / max(len(points), 1)


def lidar_motion_stream(
    standing: list[Sweep],
    cfg: LidarMotionConfig,
    frame: str,
    rotation: PoseStream | None = None,
    progress: Callable[[int, int], None] | None = None,
    refine_progress: Callable[[int, int], None] | None = None,
) -> PoseStream:
    """The base's poses from the lidar alone (and a gyro's rotation where there is one).

    ``standing``: the sweeps placed on a placeholder that stands still: the identity, or
    ``rotation`` (the gyro's integrated rotation, zero translation), in time order. What is
    estimated is the correction ``C`` of the placeholder at knots every ``cfg.knot_s`` of each
    sweep (screw-linear in between); the pose is ``C(t) @ rotation(t)``. ``progress`` gets
    (done, total) of the chain's sweeps, ``refine_progress`` of the refinement's passes (at most
    ``cfg.refine_passes``: it stops when the knots settle).

    Returns:
        ``T_start_base`` at the knots ((M,) times, s), or with ``rotation`` at its times (thinned
        to ``cfg.output_step_s``); base_link at the first beam is the origin.
    """
    inputs = [_sweep_input(sw, cfg) for sw in standing]
    if rotation is None and LIDAR_GYRO:
        from muqi_graph.backend.lidar_gyro import lidar_heading

        heading = lidar_heading(standing)
        if heading.sighted.sum() >= 2:
            rotation = heading.rotation(frame)
            inputs = [_rotated(pts, s, sw, rotation) for (pts, s), sw in zip(inputs, standing)]
            cfg = cfg.model_copy(update={"gyro_rate_sigma_deg": LIDAR_GYRO_RATE_SIGMA_DEG})
    if rotation is not None:
        cfg = cfg.model_copy(
            update={
                "motion_sigma_deg": cfg.gyro_motion_sigma_deg,
                "smooth_sigma_deg": cfg.gyro_smooth_sigma_deg,
                "rotation_rate_sigma_deg": cfg.gyro_rate_sigma_deg,
            }
        )
    n = len(standing)
    # a warm-up over the first sweeps gives the speed the first sweep is placed with: taken as
    # standing, a sweep the base drove through smears the map that the next ones register to
    warm = min(n, cfg.warmup_sweeps)
    warmups = [
        _chain(
            standing[:warm],
            inputs[:warm],
            np.r_[v, 0.0, 0.0, 0.0, 0.0, 0.0],
            cfg,
            None,
            rotation,
            score=True,
        )
        for v in WARMUP_SPEEDS_M_S
    ]
    velocity = max(warmups, key=lambda w: w[2])[1]
    knots, _, _ = _chain(standing, inputs, velocity, cfg, progress, rotation)
    if rotation is not None and cfg.refine_passes > 0:
        # the refinement's smoothness and rate priors are on the correction of the rotation,
        # small only where a gyro (or the lidar's heading) gives it
        from muqi_graph.backend.lidar_motion_refine import refine_knots

        knots = refine_knots(standing, inputs, knots, cfg, refine_progress)
    times = np.concatenate(
        [np.linspace(sw.t_start, sw.t_end, len(kn)) for sw, kn in zip(standing, knots)]
    )
    arr = np.asarray([T for kn in knots for T in kn])
    keep = np.concatenate([[True], np.diff(times) > 0])
    stream = PoseStream(
        times[keep], arr[keep, :3, 3].copy(), quats_from_matrices(arr[keep, :3, :3]), frame
    )
    if rotation is None:
        return stream
    inside = (rotation.t >= stream.t[0]) & (rotation.t <= stream.t[-1])
    t = rotation.t[inside]
    t = t[voxel_keep(t[:, None], cfg.output_step_s)]
    t = np.unique(np.concatenate([t, stream.t]))
    Rc, pc = interpolate_poses(stream, t)
    Rg, pg = interpolate_poses(rotation, t)
    R = np.einsum("nij,njk->nik", Rc, Rg)
    p = np.einsum("nij,nj->ni", Rc, pg) + pc
    return PoseStream(t, p, quats_from_matrices(R), frame)


STAND_FITNESS = 0.5
"""A sweep whose rigid fit onto the standing map leaves fewer than this share of its points within
the correspondence distance cannot tell standing from a large motion: the rig is not taken as
standing."""
STAND_MIN_NORMAL_SPREAD = 0.05
"""The map's unit normals must spread over every direction at least this much (the smallest
eigenvalue of their mean outer product; 1/3 each in a box-shaped room): along a direction no
surface faces (a 2D lidar's scan plane, a featureless drift's axis) a fit cannot move, and
standing cannot be told from driving."""


def stood_still(standing: list[Sweep], cfg: LidarMotionConfig) -> tuple[bool, float, float]:
    """(whether the rig stood, the largest translation (m) and rotation (deg) by which any sweep
    fits better onto the sweeps before it as they stand).

    Every sweep from the third, placed on the standing placeholder (``standing``: the identity),
    is fitted rigidly onto the map of the sweeps before it at the identity (point-to-plane ICP,
    open3d, from the identity; the first sweep usually covers only part of a nod, and a fit onto
    it alone can slide along a drift). The rig stood when at least one sweep was fitted and none
    moved more than ``cfg.standing_radius_m`` or turned more than ``cfg.standing_angle_deg`` (a
    standing rig's fits move millimetres, a driving robot's most of a metre,
    docs/foreign-bags.md). Stops at the first sweep that moved.
    """
    import open3d as o3d

    from muqi_graph.backend.loops import reproducible, rotation_angle_deg

    reg = o3d.pipelines.registration
    if cfg.standing_radius_m <= 0:
        return False, float("nan"), float("nan")
    normals = o3d.geometry.KDTreeSearchParamHybrid(radius=3 * cfg.map_voxel_m, max_nn=20)
    target = o3d.geometry.PointCloud()
    reach = turn = 0.0
    fitted = 0
    for k, sweep in enumerate(standing):
        pts, _ = _sweep_input(sweep, cfg)
        if len(pts) < MIN_POINTS:
            continue
        if k >= 2 and len(target.points) >= MIN_POINTS:
            n = np.asarray(target.normals)
            if np.linalg.eigvalsh(n.T @ n / len(n))[0] < STAND_MIN_NORMAL_SPREAD:
                return False, reach, turn
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
            fit = reg.registration_icp(
                source,
                target,
                cfg.max_correspondence_m,
                np.eye(4),
                reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=30),
            )
            T = reproducible(np.asarray(fit.transformation))  # open3d's threads: last bits vary
            reach = max(reach, float(np.linalg.norm(T[:3, 3])))
            turn = max(turn, rotation_angle_deg(T))
            fitted += 1
            if (
                fit.fitness < STAND_FITNESS
                or reach > cfg.standing_radius_m
                or turn > cfg.standing_angle_deg
            ):
                return False, reach, turn
        target += o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        target = target.voxel_down_sample(cfg.map_voxel_m)
        target.estimate_normals(normals)
    return fitted > 0, reach, turn


def estimate_spread(stream: PoseStream) -> tuple[float, float]:
    """(the farthest the estimate ``stream`` gets from its mean position, m; the largest angle it
    turns from its first pose, deg)."""
    from scipy.spatial.transform import Rotation

    reach = float(np.linalg.norm(stream.xyz - stream.xyz.mean(axis=0), axis=1).max())
    r = Rotation.from_quat(stream.quat[0]).inv() * Rotation.from_quat(stream.quat)
    return reach, float(np.degrees(r.magnitude().max()))
