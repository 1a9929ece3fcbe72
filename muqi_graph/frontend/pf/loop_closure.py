"""Online loop closure for the particle filter: a pose graph over the best particle's path.

A gmapping-class filter closes a loop only when one of its particles happens to carry the right
hypothesis; after a long drift network (the mine's 141 m main loop) none does, and the robot maps
the old drift a second time beside the first. This module adds what graph SLAM does on top of the
filter (the role of Cartographer's or slam_toolbox's loop closer), keeping the filter as the local
front end:

1. After a filter update, at most every ``nav.loop_check_every`` metres of odometry, the best
   particle's path is searched for *old* nodes (more than ``loop_min_travel`` of path ago) within
   ``loop_search_radius`` of the current pose.
2. The hits of the old nodes near the robot form a likelihood field (*submap*); the hits of the
   last ``loop_query_travel`` metres of path, in the current node's frame, are the *query*. A
   correlative search (every rotation and translation of a grid, :func:`correlative_search`) finds
   the query's pose in the submap; a finer search refines it.
3. The match is accepted when its score is high enough and it is unambiguous: no pose more than
   ``loop_ambiguity_distance`` away scores within ``loop_max_ambiguity`` of it (a straight drift
   matches itself shifted along its axis and is refused).
4. An accepted match whose correction exceeds ``loop_min_correction`` / ``..._deg`` becomes a loop
   edge; the path (consecutive relative poses as the filter measured them) and all loop edges are
   optimised with GTSAM (:func:`muqi_graph.solver.pose_graph.optimize_graph`), the map is rebuilt
   from the path's scans at the optimised poses and every particle restarts from the corrected pose
   with that map (:meth:`ParticleFilter.reset`).

Frames: everything is in the filter's ``map`` frame; node poses are base poses (x, y, yaw) in m,
m, rad. The path before the last reset is kept here (its poses corrected by each optimisation);
the path since is the filter's live best path.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.ndimage import distance_transform_edt

from muqi_graph import libm
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.grid import TileMaps
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.geometry import transform_planar as transform_points
from muqi_graph.io.g2o import Edge, PoseGraph
from muqi_graph.solver.pose_graph import optimize_graph

#: field resolution (m) and likelihood sigma (m) of the coarse and the fine search
COARSE_RES, COARSE_SIGMA = 0.10, 0.15
FINE_RES, FINE_SIGMA = 0.025, 0.05
#: the fine search, two levels: +- (half m, half rad) around the previous level's best, in steps
#: (m, rad)
FINE_LEVELS = (
    (0.10, 0.02, math.radians(1.0), math.radians(0.2)),
    (0.02, 0.005, math.radians(0.2), math.radians(0.05)),
)
#: query points are thinned to one per cell of this size (m)
QUERY_THIN = 0.10
#: sigmas of the path's edges: per node (m, rad) plus per metre travelled and per rad turned
PATH_SIGMA_XY, PATH_SIGMA_XY_PER_M = 0.01, 0.02
PATH_SIGMA_TH, PATH_SIGMA_TH_PER_M, PATH_SIGMA_TH_PER_RAD = 0.001, 0.005, 0.02
#: sigmas of a loop edge (m, rad); the edge also gets a Huber kernel
LOOP_SIGMA_XY, LOOP_SIGMA_TH = 0.05, math.radians(0.5)


@dataclass
class LikelihoodField:
    """exp(-d^2 / 2 sigma^2) of the distance d (m) to the nearest hit, on a grid ``field[row, col]``
    (rows = y) whose cell (0, 0) has its lower-left corner at (x0, y0) in the map frame."""

    field: np.ndarray
    x0: float
    y0: float
    res: float

    @classmethod
    def from_points(
        cls, pts: np.ndarray, res: float, sigma: float, margin: float
    ) -> LikelihoodField:
        """Field over the bounding box of ``pts`` (M, 2) (map frame, m) plus ``margin``."""
        x0 = float(pts[:, 0].min()) - margin
        y0 = float(pts[:, 1].min()) - margin
        W = int(math.ceil((float(pts[:, 0].max()) + margin - x0) / res)) + 1
        H = int(math.ceil((float(pts[:, 1].max()) + margin - y0) / res)) + 1
        occ = np.zeros((H, W), bool)
        occ[
            ((pts[:, 1] - y0) / res).astype(np.int64), ((pts[:, 0] - x0) / res).astype(np.int64)
        ] = True
        d = distance_transform_edt(~occ) * res
        return cls(libm.exp(-0.5 * (d / sigma) ** 2).astype(np.float32), x0, y0, res)


@njit(cache=True)
def correlative_search(field, x0, y0, res, px, py, cx, cy, th0, dth, n_rot, n_half):
    """Score (n_rot, 2 n_half + 1, 2 n_half + 1) of the query points (px, py) (M,) in the query
    frame placed at every pose (cx + (j - n_half) res, cy + (i - n_half) res,
    th0 + (r - (n_rot - 1) / 2) dth): the mean field value at the points (0 outside the field).
    Translations step by whole cells, so each point is looked up without interpolation."""
    H, W = field.shape
    M = px.shape[0]
    n = 2 * n_half + 1
    out = np.zeros((n_rot, n, n))
    for r in range(n_rot):
        th = th0 + (r - (n_rot - 1) / 2.0) * dth
        c = math.cos(th)
        s = math.sin(th)
        for m in range(M):
            fx = (cx + c * px[m] - s * py[m] - x0) / res
            fy = (cy + s * px[m] + c * py[m] - y0) / res
            ix = int(math.floor(fx)) - n_half
            iy = int(math.floor(fy)) - n_half
            for i in range(n):
                yy = iy + i
                if yy < 0 or yy >= H:
                    continue
                for j in range(n):
                    xx = ix + j
                    if 0 <= xx < W:
                        out[r, i, j] += field[yy, xx]
    return out / max(M, 1)


@njit(cache=True)
def _bilinear_scores(field, x0, y0, res, px, py, poses):
    """Mean bilinearly interpolated field value of the points at each pose (K, 3)."""
    H, W = field.shape
    M = px.shape[0]
    K = poses.shape[0]
    out = np.zeros(K)
    for k in range(K):
        c = math.cos(poses[k, 2])
        s = math.sin(poses[k, 2])
        acc = 0.0
        for m in range(M):
            fx = (poses[k, 0] + c * px[m] - s * py[m] - x0) / res - 0.5
            fy = (poses[k, 1] + s * px[m] + c * py[m] - y0) / res - 0.5
            ix = int(math.floor(fx))
            iy = int(math.floor(fy))
            if ix < 0 or iy < 0 or ix + 1 >= W or iy + 1 >= H:
                continue
            ax = fx - ix
            ay = fy - iy
            acc += (
                (1 - ax) * (1 - ay) * field[iy, ix]
                + ax * (1 - ay) * field[iy, ix + 1]
                + (1 - ax) * ay * field[iy + 1, ix]
                + ax * ay * field[iy + 1, ix + 1]
            )
        out[k] = acc / max(M, 1)
    return out


@dataclass
class MatchResult:
    """The query's pose in the submap (map frame) and how sure the search is of it."""

    pose: np.ndarray  # (3,) x, y, yaw of the current node
    score: float  # fine score: mean likelihood of the query points, 0..1
    coarse_score: float
    ambiguity: float  # best coarse score farther than the ambiguity distance / best
    correction: np.ndarray  # (3,) the match relative to the current estimate


def match_query(
    sub_pts: np.ndarray,
    query: np.ndarray,
    guess: np.ndarray,
    radius: float,
    angle: float,
    ambiguity_distance: float,
) -> MatchResult:
    """Correlative scan-to-submap match of ``query`` (M, 2) (current node frame) against the hits
    ``sub_pts`` (K, 2) (map frame), searched within ``radius`` (m) and ``angle`` (rad) of ``guess``
    (3,), the current node's estimated pose."""
    coarse = LikelihoodField.from_points(sub_pts, COARSE_RES, COARSE_SIGMA, radius + 1.0)
    n_half = int(math.ceil(radius / COARSE_RES))
    dth = math.radians(1.0)
    n_rot = 2 * int(math.ceil(angle / dth)) + 1
    px = np.ascontiguousarray(query[:, 0])
    py = np.ascontiguousarray(query[:, 1])
    sc = correlative_search(
        coarse.field,
        coarse.x0,
        coarse.y0,
        coarse.res,
        px,
        py,
        float(guess[0]),
        float(guess[1]),
        float(guess[2]),
        dth,
        n_rot,
        n_half,
    )
    r, i, j = np.unravel_index(int(np.argmax(sc)), sc.shape)
    best = float(sc[r, i, j])
    per_t = sc.max(axis=0)
    ii, jj = np.mgrid[0 : per_t.shape[0], 0 : per_t.shape[1]]
    far = np.hypot(ii - i, jj - j) * COARSE_RES > ambiguity_distance
    second = float(per_t[far].max()) if far.any() else 0.0
    cx = guess[0] + (j - n_half) * COARSE_RES
    cy = guess[1] + (i - n_half) * COARSE_RES
    cth = guess[2] + (r - (n_rot - 1) / 2.0) * dth
    fine = LikelihoodField.from_points(sub_pts, FINE_RES, FINE_SIGMA, radius + 1.0)
    pose = np.array([cx, cy, cth])
    score = 0.0
    for half_m, step_m, half_rad, step_rad in FINE_LEVELS:
        ts = np.arange(-half_m, half_m + 1e-9, step_m)
        rs = np.arange(-half_rad, half_rad + 1e-9, step_rad)
        gx, gy, gt = np.meshgrid(pose[0] + ts, pose[1] + ts, pose[2] + rs, indexing="ij")
        cand = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
        fs = _bilinear_scores(fine.field, fine.x0, fine.y0, fine.res, px, py, cand)
        k = int(np.argmax(fs))
        pose, score = cand[k].copy(), float(fs[k])
    pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
    return MatchResult(
        pose=pose,
        score=score,
        coarse_score=best,
        ambiguity=second / best if best > 0 else 1.0,
        correction=relative(guess, pose),
    )


def thin(points: np.ndarray, cell: float) -> np.ndarray:
    """One point (the first) per occupied cell of size ``cell`` (m), (M, 2) -> (K, 2)."""
    if not len(points):
        return points
    key = np.floor(points / cell).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return points[np.sort(first)]


@dataclass
class LoopEvent:
    """One accepted loop closure (for the mission log and the benches)."""

    scan: int  # the current node's scan index
    old_scan: int  # the old node the edge goes to
    score: float
    ambiguity: float
    correction: np.ndarray  # (3,) m, m, rad
    nodes: int  # nodes in the optimised path


@dataclass
class LoopCloser:
    """Detects loops on the best particle's path and re-optimises it (see the module docstring).

    ``nav``: the :class:`~muqi_graph.frontend.nav.settings.NavConfig` (its ``loop_*`` fields)."""

    nav: NavConfig
    hist_scans: list[int] = field(default_factory=list)
    hist_poses: list[np.ndarray] = field(default_factory=list)
    hist_meas: list[np.ndarray] = field(default_factory=list)
    loops: list[tuple[int, int, np.ndarray]] = field(
        default_factory=list
    )  # (node a, node b, b in a)
    events: list[LoopEvent] = field(default_factory=list)
    checks: int = 0
    refused_score: int = 0
    refused_ambiguous: int = 0
    consistent: int = 0
    check_seconds: list[float] = field(default_factory=list)  # wall time of each search, s
    closure_seconds: list[float] = field(
        default_factory=list
    )  # ... of each optimisation + map rebuild, s
    _last_check_odom: np.ndarray | None = None

    # -- the path ------------------------------------------------------------------------------
    def path(self, pf: ParticleFilter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(scan indices (N,), poses (N, 3), measured relative poses (N, 3), the first zero) of the
        whole path: the committed part, then the live best path after the last reset."""
        scans, poses = pf.path_of(pf.best())
        meas = [np.zeros(3)] + [relative(poses[k - 1], poses[k]) for k in range(1, len(poses))]
        if self.hist_scans:
            # the live path starts at the reset node, the committed path's last
            scans, poses, meas = scans[1:], poses[1:], meas[1:]
            scans = np.concatenate([np.array(self.hist_scans, np.int64), scans])
            poses = np.vstack([np.array(self.hist_poses)] + ([poses] if len(poses) else []))
            meas = self.hist_meas + meas
        return np.asarray(scans, np.int64), np.asarray(poses, float), np.array(meas)

    @staticmethod
    def hits_of(store, i: int) -> np.ndarray:
        """The returns (M, 2) of scan i in its base frame."""
        p = store.points[i]
        h = store.is_hit[i]
        return p if h is None else p[h]

    # -- one check -------------------------------------------------------------------------------
    def after_update(self, pf: ParticleFilter, store) -> LoopEvent | None:
        """Look for a loop at the newest update; close it when found. Returns the event or None."""
        n = self.nav
        # cheap gate first (the path is a walk over the particle tree): the odometry moved
        # loop_check_every since the last look
        o = store.odom_pose[pf.last_update]
        if (
            self._last_check_odom is not None
            and math.hypot(o[0] - self._last_check_odom[0], o[1] - self._last_check_odom[1])
            < n.loop_check_every
        ):
            return None
        self._last_check_odom = o.copy()
        scans, poses, meas = self.path(pf)
        travel = np.concatenate([[0.0], np.cumsum(np.hypot(meas[1:, 0], meas[1:, 1]))])
        cur = len(scans) - 1
        old = travel < travel[cur] - n.loop_min_travel
        if not old.any():
            return None
        dist = np.hypot(poses[:, 0] - poses[cur, 0], poses[:, 1] - poses[cur, 1])
        if not (old & (dist < n.loop_search_radius)).any():
            return None
        self.checks += 1
        t0 = time.perf_counter()
        try:
            return self._search(pf, store, scans, poses, meas, travel, old, dist, cur)
        finally:
            self.check_seconds.append(time.perf_counter() - t0)

    def _search(
        self,
        pf: ParticleFilter,
        store,
        scans: np.ndarray,
        poses: np.ndarray,
        meas: np.ndarray,
        travel: np.ndarray,
        old: np.ndarray,
        dist: np.ndarray,
        cur: int,
    ) -> LoopEvent | None:
        n = self.nav
        sub = np.flatnonzero(old & (dist < n.loop_submap_radius))
        sub_pts = thin(
            np.vstack(
                [transform_points(poses[k], self.hits_of(store, int(scans[k]))) for k in sub]
            ),
            0.5 * FINE_RES,
        )
        recent = np.flatnonzero(travel >= travel[cur] - n.loop_query_travel)
        query = thin(
            np.vstack(
                [
                    transform_points(
                        relative(poses[cur], poses[k]), self.hits_of(store, int(scans[k]))
                    )
                    for k in recent
                ]
            ),
            QUERY_THIN,
        )
        # what the match sees: the query within loop_match_range of the robot, the submap within
        # that plus the search window (smaller fields to build)
        query = query[np.hypot(query[:, 0], query[:, 1]) < n.loop_match_range]
        reach = n.loop_match_range + n.loop_search_radius + 0.5
        sub_pts = sub_pts[
            np.hypot(sub_pts[:, 0] - poses[cur, 0], sub_pts[:, 1] - poses[cur, 1]) < reach
        ]
        if len(sub_pts) < 50 or len(query) < 50:
            return None
        m = match_query(
            sub_pts,
            query,
            poses[cur],
            n.loop_search_radius,
            math.radians(n.loop_search_angle_deg),
            n.loop_ambiguity_distance,
        )
        if m.score < n.loop_min_score:
            self.refused_score += 1
            return None
        if m.ambiguity > n.loop_max_ambiguity:
            self.refused_ambiguous += 1
            return None
        if math.hypot(m.correction[0], m.correction[1]) < n.loop_min_correction and abs(
            m.correction[2]
        ) < math.radians(n.loop_min_correction_deg):
            self.consistent += 1
            return None
        # the edge goes to the old node nearest the matched pose
        k_old = int(sub[np.argmin(np.hypot(poses[sub, 0] - m.pose[0], poses[sub, 1] - m.pose[1]))])
        self.loops.append((k_old, cur, relative(poses[k_old], m.pose)))
        t0 = time.perf_counter()
        new_poses = self._optimise(poses, meas)
        self._commit(pf, store, scans, new_poses, meas)
        self.closure_seconds.append(time.perf_counter() - t0)
        ev = LoopEvent(
            scan=int(scans[cur]),
            old_scan=int(scans[k_old]),
            score=m.score,
            ambiguity=m.ambiguity,
            correction=m.correction,
            nodes=len(scans),
        )
        self.events.append(ev)
        return ev

    def _optimise(self, poses: np.ndarray, meas: np.ndarray) -> np.ndarray:
        edges = []
        for k in range(1, len(poses)):
            d = float(math.hypot(meas[k, 0], meas[k, 1]))
            sxy = PATH_SIGMA_XY + PATH_SIGMA_XY_PER_M * d
            sth = (
                PATH_SIGMA_TH
                + PATH_SIGMA_TH_PER_M * d
                + PATH_SIGMA_TH_PER_RAD * abs(float(meas[k, 2]))
            )
            edges.append(Edge(k - 1, k, meas[k].copy(), np.diag([sxy**-2, sxy**-2, sth**-2])))
        loop_info = np.diag([LOOP_SIGMA_XY**-2, LOOP_SIGMA_XY**-2, LOOP_SIGMA_TH**-2])
        for a, b, rel in self.loops:
            edges.append(Edge(a, b, rel.copy(), loop_info, robust=True))
        graph = PoseGraph("SE2", {k: poses[k].copy() for k in range(len(poses))}, edges, fixed={0})
        res = optimize_graph(graph)
        return np.array([res.poses[k] for k in range(len(poses))])

    def _commit(
        self, pf: ParticleFilter, store, scans: np.ndarray, poses: np.ndarray, meas: np.ndarray
    ) -> None:
        """The whole path becomes the committed one at ``poses``; the map is rebuilt from its scans
        and every particle restarts at its last pose."""
        self.hist_scans = [int(s) for s in scans]
        self.hist_poses = [p.copy() for p in poses]
        self.hist_meas = [m.copy() for m in meas]
        maps = TileMaps(pf.P, pf.cfg.cell)
        for s, p in zip(scans, poses):
            pf.insert_one(maps, int(s), p)
        maps.share_from(0)
        pf.reset(poses[-1], maps)

    def summary(self) -> dict:
        """Counts, and the wall time of the searches and of the closures (median, max; s)."""

        def ms(v: list[float]) -> tuple[float, float]:
            return (float(np.median(v)), float(np.max(v))) if v else (0.0, 0.0)

        return {
            "loop_checks": self.checks,
            "loop_closures": len(self.events),
            "loop_refused_score": self.refused_score,
            "loop_refused_ambiguous": self.refused_ambiguous,
            "loop_consistent": self.consistent,
            "loop_check_s_median_max": ms(self.check_seconds),
            "loop_closure_s_median_max": ms(self.closure_seconds),
        }
