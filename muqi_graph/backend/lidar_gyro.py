"""A "lidar gyro": the base's heading from the nodding lidar alone, for a rig without an IMU.

Each 2D scan (0.1 s) is a slice of the walls at its tilt. Projected onto the base plane, the
walls are lines, whatever the tilt, as long as the slice crosses them at some height; the floor
and the ceiling are dropped (they are not fixed lines in the plane). Each slice is registered
in 2D (x, y, yaw) to a map of the slices before it: a correlative search (a likelihood grid of
the map, a grid of yaws and translations around the prediction) and then point-to-line
Gauss-Newton. Near the nod's ends (+-88 deg) a slice sees only the side walls, floor and
ceiling: its yaw is not observed. A slice whose yaw is not pinned by its walls (the marginal yaw
sigma of its registration) is a blind one; the first sighted slice after a blind stretch is
searched over a wide yaw range (a turn of the base may fall inside the stretch), and the turn is
spread over the stretch linearly. The sweep registration of ``lidar_motion`` refines the
rotation within each sweep, as it does the IMU's.

The result is a rotation stream like the IMU's integrated gyro (``ImuStream.rotation``): yaw
only, zero translation.

Frames: the stream is ``R_start_base``: base_link at the first slice is the origin; rad, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial import cKDTree

from muqi_graph.backend.ingest import PoseStream
from muqi_graph.backend.sweeps import Sweep

SLICE_S = 0.1
"""s: a slice of the beams registered at once (one scan of muqi's RPLidar)."""
MIN_RANGE_M, MAX_RANGE_M = 0.35, 12.0
"""m: the beams used (the robot's own body, far noisy hits dropped)."""
FLOOR_MARGIN_M = 0.15
"""m: beams this close to a sweep's floor or ceiling height (2nd / 98th percentile of z) are
dropped: horizontal surfaces are not lines in the base plane."""
MIN_SLICE_POINTS = 30
BLIND_TILT_DEG = 65.0
"""deg: a slice whose plane is steeper than this is blind: it sees the side walls end-on."""
"""A slice with fewer wall points is blind."""
POINT_SIGMA_M = 0.02
"""m: point-to-line residual's sigma."""
KERNEL_M = 0.05
"""m: Cauchy kernel width."""
YAW_SIGMA_DEG = 1.0
"""deg: a slice whose registration pins the yaw to this (marginal sigma) or better is sighted."""
MIN_INLIER_FRACTION = 0.3
"""A sighted slice has at least this fraction of its points within 10 cm of the map."""
MIN_INLIER_FRACTION_FAR = 0.3
"""Likewise for the first slice after a blind stretch (searched over a wide range of yaws)."""
MAP_SLICES = 80
"""Sighted slices kept in the map (about a half-nod)."""
MAP_REBUILD = 3
"""The map's tree and likelihood grid are rebuilt every this many sighted slices."""
GRID_M = 0.05
"""m: the likelihood grid's cell."""
SEARCH_NEAR = (np.deg2rad(15.0), np.deg2rad(1.0), 0.1, 0.05)
"""(yaw half-range rad, yaw step rad, translation half-range m, step m) of the search after a
sighted slice."""
SEARCH_MID = (np.deg2rad(20.0), np.deg2rad(1.0), 0.15, 0.05)
"""Likewise after a short blind stretch."""
SEARCH_FAR = (np.deg2rad(120.0), np.deg2rad(1.5), 0.3, 0.05)
"""Likewise after a blind stretch longer than ``FAR_AFTER_S``: a turn may be inside it."""
FAR_AFTER_S = 0.5
RATE_SIGMA_DEG = 20.0
TRANSLATION_SIGMA_M = 0.05
"""m: a slice's position near where the search put it (walls seen end-on leave it open)."""
SPEED_SMOOTHING = 0.1
"""The base's velocity is smoothed, per slice, with this weight on the newest difference."""
"""deg/s: a slice's yaw rate near the previous (a prior; the data tell it from the smear)."""


@dataclass
class LidarHeading:
    """The slices' poses in the base plane: ``t`` (K,) s (slice centres), ``pose`` (K, 3)
    (x m, y m, yaw rad; base_link at the first slice is the origin), ``sighted`` (K,) bool (the
    slice's own walls pinned its yaw; the others are interpolated), ``yaw_sigma`` (K,) rad."""

    t: np.ndarray
    pose: np.ndarray
    sighted: np.ndarray
    yaw_sigma: np.ndarray
    fit: np.ndarray | None = None

    def rotation(self, frame: str) -> PoseStream:
        """Yaw as a rotation stream (zero translation), like ``ImuStream.rotation``."""
        yaw = self.pose[:, 2]
        q = np.zeros((len(yaw), 4))
        q[:, 2], q[:, 3] = np.sin(yaw / 2.0), np.cos(yaw / 2.0)
        return PoseStream(self.t.copy(), np.zeros((len(yaw), 3)), q, frame)


def wall_points(sweeps: list[Sweep]) -> tuple[np.ndarray, np.ndarray]:
    """The beams of ``sweeps`` (placed on a standing placeholder) that hit walls: times (N,) s
    and (N, 3) x, y, z in base_link at the beam's time, m; in time order."""
    ts, xys = [], []
    for sw in sweeps:
        T = sw.T_odom_ref
        p = np.asarray(sw.points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
        t = np.asarray(sw.times, dtype=np.float64) + sw.t_ref
        r = np.linalg.norm(p, axis=1)
        ok = np.isfinite(r) & (r > MIN_RANGE_M) & (r < MAX_RANGE_M)
        p, t = p[ok], t[ok]
        if len(p) < MIN_SLICE_POINTS:
            continue
        lo, hi = np.percentile(p[:, 2], [2.0, 98.0])
        wall = (p[:, 2] > lo + FLOOR_MARGIN_M) & (p[:, 2] < hi - FLOOR_MARGIN_M)
        ts.append(t[wall])
        xys.append(p[wall])
    if not ts:
        return np.zeros(0), np.zeros((0, 3))
    t_all, xy = np.concatenate(ts), np.concatenate(xys)
    order = np.argsort(t_all, kind="stable")
    return t_all[order], xy[order]


def scan_tilt(p: np.ndarray) -> float:
    """The angle (rad) between the plane of one slice's points ``p`` (N, 3, base_link) and the
    base plane: the lidar's tilt; pi / 2 where the points do not span a plane."""
    if len(p) < 3:
        return np.pi / 2
    sv, vec = np.linalg.eigh(np.cov((p - p.mean(axis=0)).T))
    if sv[1] < 0.05 * sv[2]:  # a line: one wall only
        return np.pi / 2
    return float(np.arccos(min(1.0, abs(vec[2, 0]))))


def _rot(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _place(x: np.ndarray, vel: np.ndarray, q: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Slice points ``q`` (N, 2, base at beam time) in the map frame with the slice at pose ``x``
    (3,) at its centre moving at ``vel`` (3,) (map frame, per s); ``dt`` (N,) beam time -
    centre, s."""
    yaw = x[2] + vel[2] * dt
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            x[0] + vel[0] * dt + c * q[:, 0] - s * q[:, 1],
            x[1] + vel[1] * dt + s * q[:, 0] + c * q[:, 1],
        ],
        axis=1,
    )


class Map2D:
    """The recent sighted slices' points (M, 2, map frame, m): a tree with line normals for the
    registration and a likelihood grid (exp of minus the squared distance to the nearest point,
    ``GRID_M`` cells) for the search."""

    def __init__(self) -> None:
        self.slices: list[np.ndarray] = []
        self.pending = 0
        self.points = np.zeros((0, 2))
        self.tree: cKDTree | None = None

    def add(self, pts: np.ndarray) -> None:
        """Append one slice's placed points ``pts`` (M, 2); rebuilt every ``MAP_REBUILD``."""
        self.slices = (self.slices + [pts])[-MAP_SLICES:]
        self.pending += 1
        if self.tree is None or self.pending >= MAP_REBUILD:
            self.build()

    def build(self) -> None:
        """The tree of line points with their normals and the likelihood grid, from the slices."""
        self.pending = 0
        pts = np.concatenate(self.slices)
        keys = np.floor(pts / 0.02).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        pts = pts[np.sort(first)]
        self.points = pts
        self.tree = cKDTree(pts)
        k = min(8, len(pts))
        _, nb = self.tree.query(pts, k=k)
        d = pts[nb] - pts[nb].mean(axis=1, keepdims=True)
        evals, evecs = np.linalg.eigh(np.einsum("nki,nkj->nij", d, d))
        linear = evals[:, 0] < 0.05 * evals[:, 1]
        self.line_points = pts[linear]
        self.normals = evecs[linear, :, 0]
        self.line_tree = cKDTree(self.line_points) if linear.any() else None
        self.origin = pts.min(axis=0) - 1.0
        shape = np.ceil((pts.max(axis=0) + 1.0 - self.origin) / GRID_M).astype(int) + 1
        occupied = np.ones(shape, dtype=bool)
        cells = np.floor((pts - self.origin) / GRID_M).astype(int)
        occupied[cells[:, 0], cells[:, 1]] = False
        dist = distance_transform_edt(occupied) * GRID_M
        self.grid = np.exp(-0.5 * (dist / 0.05) ** 2)
        self.grid[[0, -1], :] = 0.0
        self.grid[:, [0, -1]] = 0.0

    def score(self, p: np.ndarray) -> np.ndarray:
        """Likelihood of points ``p`` (..., 2): (...,); zero off the grid."""
        c = np.floor((p - self.origin) / GRID_M).astype(int)
        inside = (c[..., 0] >= 0) & (c[..., 1] >= 0)
        inside &= (c[..., 0] < self.grid.shape[0]) & (c[..., 1] < self.grid.shape[1])
        out = np.zeros(p.shape[:-1])
        out[inside] = self.grid[c[..., 0][inside], c[..., 1][inside]]
        return out


def search(
    local: Map2D,
    q: np.ndarray,
    dt: np.ndarray,
    x0: np.ndarray,
    rate: float,
    window: tuple[float, float, float, float],
) -> np.ndarray:
    """The pose (3,) on a grid of yaws and translations around ``x0`` (3,) that places ``q``
    (N, 2; beam times - the slice's centre ``dt`` (N,) s, turning at ``rate`` rad/s) best on
    ``local``'s likelihood grid; ``window``: (yaw half-range rad, yaw step rad, translation
    half-range m, step m)."""
    yr, ys, tr, tstep = window
    pick = slice(None, None, max(1, len(q) // 150))
    sub, sdt = q[pick], dt[pick]
    yaws = x0[2] + np.arange(-yr, yr + 1e-9, ys)
    k = np.round(np.arange(-tr, tr + 1e-9, tstep) / GRID_M).astype(int)
    ang = yaws[:, None] + rate * sdt[None, :]  # (Y, N)
    c, s = np.cos(ang), np.sin(ang)
    px = x0[0] + c * sub[:, 0] - s * sub[:, 1]
    py = x0[1] + s * sub[:, 0] + c * sub[:, 1]
    ci = np.floor((px - local.origin[0]) / GRID_M).astype(int)  # (Y, N)
    cj = np.floor((py - local.origin[1]) / GRID_M).astype(int)
    ni, nj = local.grid.shape
    ii = np.clip(ci[:, None, None, :] + k[None, :, None, None], 0, ni - 1)
    jj = np.clip(cj[:, None, None, :] + k[None, None, :, None], 0, nj - 1)
    tot = local.grid[ii, jj].sum(axis=3)  # (Y, A, B); the grid's border is zero
    y, a, b = np.unravel_index(np.argmax(tot), tot.shape)
    return np.array([x0[0] + k[a] * GRID_M, x0[1] + k[b] * GRID_M, yaws[y]])


def register(
    local: Map2D,
    q: np.ndarray,
    dt: np.ndarray,
    x0: np.ndarray,
    vel: np.ndarray,
    iterations: int = 10,
) -> tuple[np.ndarray, float, np.ndarray, float]:
    """Point-to-line Gauss-Newton of slice ``q`` (N, 2; beam time - the slice's centre ``dt``
    (N,) s) from ``x0`` (3,) and its velocity ``vel`` (3,: map frame, per s) on ``local``; the
    yaw rate is estimated with the pose (the slice is smeared by a fast turn), near
    ``vel[2]`` (``RATE_SIGMA_DEG``). Returns (pose (3,), yaw rate rad/s, Hessian (4, 4) of the
    points (x, y, yaw, rate), fraction of points within 0.1 m of a map line)."""
    tree = local.line_tree
    if tree is None:
        return x0.copy(), float(vel[2]), np.zeros((4, 4)), 0.0
    x = np.array([x0[0], x0[1], x0[2], vel[2]])
    prior = np.diag(
        [1.0 / TRANSLATION_SIGMA_M**2] * 2 + [0.0, 1.0 / np.deg2rad(RATE_SIGMA_DEG) ** 2]
    )
    H = np.zeros((4, 4))
    frac = 0.0
    for it in range(iterations):
        v = np.array([vel[0], vel[1], x[3]])
        p = _place(x[:3], v, q, dt)
        dist, j = tree.query(p, distance_upper_bound=0.3 if it < iterations // 2 else 0.1)
        ok = np.isfinite(dist)
        frac = float(ok.mean())
        if ok.sum() < 3:
            return x[:3], float(x[3]), np.zeros((4, 4)), frac
        n = local.normals[j[ok]]
        r = np.einsum("ij,ij->i", n, p[ok] - local.line_points[j[ok]])
        lever = p[ok] - x[:2] - np.outer(dt[ok], vel[:2])
        jy = n[:, 1] * lever[:, 0] - n[:, 0] * lever[:, 1]
        J = np.stack([n[:, 0], n[:, 1], jy, jy * dt[ok]], axis=1)
        w = 1.0 / (1.0 + (r / KERNEL_M) ** 2) / POINT_SIGMA_M**2
        H = J.T @ (J * w[:, None])
        g = J.T @ (w * r) + prior @ (x - np.r_[x0, vel[2]])
        step = -np.linalg.solve(H + prior + 1e-6 * np.eye(4), g)
        x = x + step
        if np.abs(step).max() < 1e-6:
            break
    return x[:3], float(x[3]), H + prior, frac


def _yaw_sigma(H: np.ndarray) -> float:
    try:
        cov = np.linalg.inv(H + 1e-9 * np.eye(len(H)))
    except np.linalg.LinAlgError:
        return float("inf")
    return float(np.sqrt(max(cov[2, 2], 0.0))) if np.all(np.isfinite(cov)) else float("inf")


def lidar_heading(sweeps: list[Sweep]) -> LidarHeading:
    """The slices' poses in the base plane from the walls of ``sweeps`` (placed on a standing
    placeholder, in time order)."""
    t, xyz = wall_points(sweeps)
    xy = xyz[:, :2]
    if len(t) == 0:
        z = np.zeros(0)
        return LidarHeading(z, np.zeros((0, 3)), z.astype(bool), z)
    edges = np.arange(t[0], t[-1] + SLICE_S, SLICE_S)
    idx = np.searchsorted(t, edges)
    local = Map2D()
    k_n = len(edges) - 1
    poses = np.zeros((k_n, 3))
    sighted = np.zeros(k_n, dtype=bool)
    sigma = np.full(k_n, np.inf)
    fit = np.zeros(k_n)
    centres = 0.5 * (edges[:-1] + edges[1:])
    x = np.zeros(3)
    vel = np.zeros(3)
    last = -1  # the last sighted slice
    for k in range(k_n):
        q = xy[idx[k] : idx[k + 1]]
        dt = t[idx[k] : idx[k + 1]] - centres[k]
        if last >= 0:  # the rate is held for one slice only: held through a stretch, it overshoots
            hold = vel if k - last == 1 else np.array([vel[0], vel[1], 0.0])
            pred = poses[last] + hold * (centres[k] - centres[last])
        else:
            pred = x
        poses[k] = pred
        if len(q) < MIN_SLICE_POINTS:
            continue
        if scan_tilt(xyz[idx[k] : idx[k + 1]]) > np.deg2rad(BLIND_TILT_DEG):
            continue
        if local.tree is None:
            xk, ok, s, rate = pred, True, 0.0, 0.0
        else:
            gap = (k - last) * SLICE_S if last >= 0 else 0.0
            window = SEARCH_NEAR if gap < 0.15 else SEARCH_MID if gap <= FAR_AFTER_S else SEARCH_FAR
            rate = float(vel[2]) if gap < 0.15 else 0.0
            start = search(local, q, dt, pred, rate, window)
            xk, rate, H, frac = register(local, q, dt, start, np.array([vel[0], vel[1], rate]))
            s = _yaw_sigma(H)
            need = MIN_INLIER_FRACTION if gap <= FAR_AFTER_S else MIN_INLIER_FRACTION_FAR
            ok = s < np.deg2rad(YAW_SIGMA_DEG) and frac >= need
            sigma[k], fit[k] = s, frac
            if not ok:
                poses[k] = xk
        if not ok:
            continue
        poses[k], sighted[k], sigma[k] = xk, True, s
        if last >= 0:
            gap_n = k - last
            for i in range(last + 1, k):
                f = (i - last) / gap_n
                poses[i] = poses[last] + f * (xk - poses[last])
            v = (xk - poses[last]) / (centres[k] - centres[last])
            a = min(1.0, SPEED_SMOOTHING * gap_n)
            vel = np.array([(1 - a) * vel[0] + a * v[0], (1 - a) * vel[1] + a * v[1], 0.0])
            if gap_n == 1:
                vel[2] = 0.5 * (rate + v[2])
        last = k
        local.add(_place(xk, np.array([vel[0], vel[1], rate]), q, dt))
    return LidarHeading(centres, poses, sighted, sigma, fit)
