"""The particle filter run online, one scan at a time, from robot readings.

:class:`OnlineSlam` takes the readings of a :class:`~muqi_graph.hardware.interface.RobotInterface`
(odometry, tilt, scans) as they come, turns every lidar revolution into a virtual horizontal scan
(:mod:`.virtual_scan`), and feeds it to the same Rao-Blackwellized filter that ``muqi slam2d``
runs on CARMEN logs (:class:`.filter.ParticleFilter`). Its beams are the virtual scan's endpoints,
a different number per scan, cast from the base origin. Each scan given to the filter merges the
last ``nav.merge_revolutions`` revolutions (moved into the newest base frame by odometry), and in
band mode only revolutions with median |tilt| <= ``nav.match_max_tilt_deg`` may trigger a filter
update (see :class:`~muqi_graph.frontend.nav.settings.NavConfig`); scans between updates take the
last update's pose composed with odometry unless ``nav.pf_match_between_updates``.

Frames: the PF's ``map`` frame is the odom frame at the first scan (odometry starts at 0, so it is
the robot's start pose). ``T_map_odom`` is the best particle's pose composed with the inverse of
the odometry at the latest scan; the pose at any later instant is ``T_map_odom * odom(t)``.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from muqi_graph import libm
from muqi_graph.config import MuqiConfig
from muqi_graph.frontend.nav.grid_plan import PlanGrid, build_plan_grid, merge_traversability
from muqi_graph.frontend.nav.traversability import TerrainLimits, TraversabilityGrid
from muqi_graph.frontend.pf.filter import ParticleFilter
from muqi_graph.frontend.pf.loop_closure import LoopCloser, LoopEvent
from muqi_graph.frontend.pf.virtual_scan import (
    RevolutionBeams,
    VirtualScan,
    revolution_beams,
    virtual_scan,
)
from muqi_graph.geometry import compose_planar as compose
from muqi_graph.geometry import interpolate_planar
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.geometry import transform_planar as transform_points
from muqi_graph.hardware.interface import OdomReading, Reading, ScanReading, TiltReading

#: longest gap (s) after the newest odometry reading that a revolution's last beams are
#: extrapolated over
MAX_EXTRAPOLATION_S = 0.05


class ScanStore:
    """Growing store of virtual scans in the shape :class:`ParticleFilter` indexes: ``t[i]``,
    ``odom_pose[i]`` (x, y, yaw of the base at the scan's reference time) and ``points[i]``."""

    def __init__(self) -> None:
        self._t = np.zeros(1024)
        self._odom = np.zeros((1024, 3))
        self.points: list[np.ndarray] = []
        self.free: list[np.ndarray] = []
        self.w_occ: list[np.ndarray | None] = []
        self.trace_frac: list[np.ndarray | None] = []
        self.is_hit: list[np.ndarray | None] = []
        self.matchable: list[bool] = []

    def __len__(self) -> int:
        return len(self.points)

    @property
    def t(self) -> np.ndarray:
        """Reference times (N,) of the stored scans (their last beams), s."""
        return self._t[: len(self)]

    @property
    def odom_pose(self) -> np.ndarray:
        """Odometry poses (N, 3) (x m, y m, yaw rad) of the base at the scans' reference times."""
        return self._odom[: len(self)]

    def append(
        self,
        t: float,
        odom: np.ndarray,
        points: np.ndarray,
        free: np.ndarray | None = None,
        matchable: bool = True,
        w_occ: np.ndarray | None = None,
        trace_frac: np.ndarray | None = None,
        is_hit: np.ndarray | None = None,
    ) -> int:
        """Add one scan; ``is_hit`` (M,) bool: the point is a return (False: the free end of a ray
        without a return, traced but neither inserted as a hit nor matched); None: all are
        returns."""
        n = len(self)
        if n == len(self._t):
            self._t = np.concatenate([self._t, np.zeros(n)])
            self._odom = np.concatenate([self._odom, np.zeros((n, 3))])
        self._t[n] = t
        self._odom[n] = odom
        self.points.append(points)
        self.free.append(np.ones(len(points), bool) if free is None else free)
        self.w_occ.append(w_occ)
        self.trace_frac.append(trace_frac)
        self.is_hit.append(is_hit)
        self.matchable.append(matchable)
        return n

    # what ParticleFilter.__init__ asks of a scan source: the beams start at the base origin
    def laser_offset(self, i: int = 0) -> np.ndarray:
        """Pose (3,) of the beams' origin in the base frame: zero (points are base-frame)."""
        return np.zeros(3)

    def angles(self, i: int = 0) -> np.ndarray:
        """No fixed bearings (empty): a virtual scan's beams are its endpoints."""
        return np.zeros(0)


class OnlineParticleFilter(ParticleFilter):
    """:class:`ParticleFilter` whose beams are endpoints (x, y) in the base frame; scans marked
    not matchable are neither updates nor matched between updates."""

    scans: ScanStore

    def _triggered(self, i: int) -> bool:
        return self.scans.matchable[i] and super()._triggered(i)

    def _match_between(self, i: int) -> None:
        if self.scans.matchable[i]:
            super()._match_between(i)

    def _beams(self, i: int) -> dict:
        cfg = self.cfg
        p = self.scans.points[i]
        bx = np.ascontiguousarray(p[:, 0], dtype=np.float64)
        by = np.ascontiguousarray(p[:, 1], dtype=np.float64)
        r = np.hypot(bx, by)
        ca = bx / np.maximum(r, 1e-9)
        sa = by / np.maximum(r, 1e-9)
        valid = r > cfg.match_min_range
        is_hit = self.scans.is_hit[i]
        ret = valid if is_hit is None else valid & is_hit
        hit = ret & (r < cfg.max_range_used)
        trace = hit & self.scans.free[i] & (np.arange(r.size) % cfg.free_beam_step == 0)
        if is_hit is not None:
            trace |= (
                valid & ~is_hit & (r < cfg.max_range_used)
            )  # free ends of rays without a return
        idx = np.nonzero(ret & (r < cfg.match_max_range))[0]
        fine = idx[:: cfg.match_beam_step]
        coarse = idx[:: 2 * cfg.match_beam_step]

        def sel(k):
            return (
                np.ascontiguousarray(bx[k]),
                np.ascontiguousarray(by[k]),
                np.ascontiguousarray(ca[k]),
                np.ascontiguousarray(sa[k]),
            )

        def opt(name):
            v = getattr(self.scans, name)[i] if hasattr(self.scans, name) else None
            return None if v is None else np.ascontiguousarray(v, dtype=np.float64)

        return dict(
            bx=bx,
            by=by,
            hit=hit,
            trace=trace,
            fine=sel(fine),
            coarse=sel(coarse),
            n_fine=len(fine),
            w_occ=opt("w_occ"),
            trace_frac=opt("trace_frac"),
        )


def range_sigma(ranges: np.ndarray, lidar) -> np.ndarray:
    """The lidar's range noise std (M,) at measured ranges (M,), m: ``range_noise_near * r`` up to
    ``range_noise_knee``, ``range_noise_far * r`` beyond (``lidar``: a LidarConfig)."""
    r = np.asarray(ranges, np.float64)
    return np.where(r <= lidar.range_noise_knee, lidar.range_noise_near, lidar.range_noise_far) * r


def trace_fractions(points: np.ndarray, sigma: np.ndarray, margin: float) -> np.ndarray | None:
    """Fraction (M,) of each beam (endpoints (M, 2) from the base origin) along which free space is
    traced: up to ``margin`` stds short of the endpoint; None when ``margin`` is 0."""
    if margin <= 0:
        return None
    rh = np.hypot(points[:, 0], points[:, 1])
    return np.clip((rh - margin * sigma) / np.maximum(rh, 1e-9), 0.0, 1.0)


def hit_weights(ranges: np.ndarray, lidar, sigma_ref: float) -> np.ndarray | None:
    """Weights (M,) of the hits' log-odds: ``min(1, sigma_ref / sigma(r))`` with the lidar's range
    noise std ``sigma(r) = range_noise_near * r`` up to ``range_noise_knee``,
    ``range_noise_far * r`` beyond (``lidar``: a :class:`~muqi_graph.config.LidarConfig`); None
    when ``sigma_ref`` is 0.

    A return with std sigma lands in any one of about 2 sigma / cell cells around the wall; full
    weight for each would mark them all occupied, so a wall seen only from far would be several
    cells thick. With the weight, a cell needs about sigma / sigma_ref such hits instead of one."""
    if sigma_ref <= 0:
        return None
    return np.minimum(1.0, sigma_ref / np.maximum(range_sigma(ranges, lidar), 1e-12))


class OnlineSlam:
    """PF SLAM fed by robot readings.

    Args:
        config: the resolved configuration (``pf``, ``nav`` for the virtual scan, ``tilt`` for
            the mount).
        min_points: revolutions whose virtual scan has fewer endpoints are not given to the filter.
    """

    def __init__(self, config: MuqiConfig, min_points: int = 30) -> None:
        self.config = config
        over: dict[str, object] = {
            "match_between_updates": config.nav.pf_match_between_updates,
            "match_prior": config.nav.pf_match_prior,
            "stationary_start_every": config.nav.pf_stationary_start_every,
        }
        if config.nav.pf_odometry_alphas is not None:
            over.update(
                zip(("alpha1", "alpha2", "alpha3", "alpha4"), config.nav.pf_odometry_alphas)
            )
        if config.nav.pf_min_motion_std is not None:
            over.update(zip(("min_trans_std", "min_rot_std"), config.nav.pf_min_motion_std))
        over["estimate"] = config.nav.pf_estimate
        over["particles"] = config.nav.pf_particles
        over["proposal_covariance"] = config.nav.pf_proposal_covariance
        self.cfg = config.pf.model_copy(update=over)
        self.nav = config.nav
        self.store = ScanStore()
        self.pf = OnlineParticleFilter(self.cfg, self.store)
        self.min_points = min_points
        self._odom: deque[tuple[float, float, float, float]] = deque(maxlen=400)
        self._tilt_t: deque[float] = deque(maxlen=2000)
        self._tilt: deque[float] = deque(maxlen=2000)
        self.T_map_odom = np.zeros(3)  # (x, y, yaw)
        self.last_scan: VirtualScan | None = None  # the latest revolution's obstacle (band) scan
        self.pending_scan: ScanReading | None = (
            None  # a revolution waiting for the odometry of its end
        )
        self._obstacle_nav = config.nav.model_copy(
            update={"scan_mode": "band", "min_horizontal_range": config.nav.obstacle_min_range}
        )
        self.last_scan_t = -math.inf  # receipt time of the last revolution, s
        self.last_used = False  # whether the last revolution reached the filter
        self.scans_used = 0
        self.scans_skipped = 0
        self.updates = 0
        # (odometry, points, free flags, hit weights, traced fractions, free ends of open rays)
        self._recent: deque[
            tuple[
                np.ndarray,
                np.ndarray,
                np.ndarray | None,
                np.ndarray | None,
                np.ndarray | None,
                np.ndarray,
            ]
        ] = deque(maxlen=config.nav.merge_revolutions)
        # band endpoints of the last revolutions, for obstacles: a steeply tilted revolution alone
        # sees only what lies along the tilt axis
        self._obstacles: deque[tuple[np.ndarray, np.ndarray]] = deque(
            maxlen=config.nav.obstacle_revolutions
        )
        # ... and the near ones for longer, for the watchdog (a nod cycle can leave a close wall
        # unseen for seconds)
        self._near: deque[tuple[np.ndarray, np.ndarray]] = deque(
            maxlen=config.nav.watchdog_revolutions
        )
        self._grid: PlanGrid | None = None
        self._grid_t = -math.inf
        self._grid_rev = 0
        self._dense_key: tuple | None = None
        self._dense: tuple[np.ndarray, float, float] | None = None
        self.loops = LoopCloser(config.nav) if config.nav.loop_closure else None
        self.trav: TraversabilityGrid | None = None
        if config.nav.traversability:
            self.trav = TraversabilityGrid(config.nav.trav_cell, terrain_limits(config))
        self._trav_rev = 0  # the map revision the traversability grid was built in
        self.floor_offset = 0.0  # the height band's shift: the floor near the robot, m

    # -- readings ----------------------------------------------------------------------------
    def feed(self, reading: Reading) -> bool:
        """Take one reading; returns True when a lidar revolution was processed (``last_used``:
        whether it reached the filter).

        A revolution is complete at its last beam, but the odometry reading that covers that
        instant comes up to one odometry period later (20 ms at 50 Hz): the revolution waits for
        it (``pending_scan``) and is processed by the odometry reading that reaches its end, so
        its last beams and its reference pose get measured odometry, not an extrapolation. A
        revolution still waiting when the next one arrives (odometry late or lost) is processed
        first, extrapolating (:func:`extend_odometry`)."""
        if isinstance(reading, OdomReading):
            self._odom.append((reading.t, reading.x, reading.y, reading.yaw))
            if self.pending_scan is not None and self._odometry_covers(self.pending_scan):
                return self._process_pending()
        elif isinstance(reading, TiltReading):
            self._tilt_t.append(reading.t)
            self._tilt.append(reading.position)
        elif isinstance(reading, ScanReading):
            flushed = self._process_pending() if self.pending_scan is not None else False
            self.pending_scan = reading
            if self._odometry_covers(reading):
                return self._process_pending()
            return flushed
        return False

    def _odometry_covers(self, scan: ScanReading) -> bool:
        """Whether the newest odometry reading is at or after the revolution's last beam."""
        return bool(self._odom) and self._odom[-1][0] >= scan.t + scan.scan_time

    def _process_pending(self) -> bool:
        scan, self.pending_scan = self.pending_scan, None
        assert scan is not None  # called only with a revolution pending
        self.last_used = self._scan(scan)
        return True

    def _tilt_at(self, t: np.ndarray) -> np.ndarray:
        if not self._tilt_t:
            return np.zeros_like(t)
        tt = np.fromiter(self._tilt_t, float)
        vv = np.fromiter(self._tilt, float)
        i = (
            np.searchsorted(tt, t, side="right") - 1
        )  # zero-order hold: a stepper holds between steps
        return vv[np.clip(i, 0, len(vv) - 1)]

    def _scan(self, s: ScanReading) -> bool:
        if not self._odom:
            return False
        od = extend_odometry(np.array(self._odom), s.t + s.scan_time)
        tilt = self.config.tilt
        tilt_at = self._tilt_at if tilt.enabled else (lambda t: np.zeros_like(t))
        args = (
            s.ranges,
            s.t,
            s.angle_min,
            s.angle_increment,
            s.time_increment,
            s.range_min,
            s.range_max,
            tilt_at,
            od[:, 0],
            od[:, 1:],
            (*tilt.motor_offset,),
            tilt.laser_offset,
        )
        # obstacles: always the height band, whatever feeds the PF; the field's from
        # min_horizontal_range as the PF's, the watchdog's down to obstacle_min_range (it stops
        # closer than that)
        beams = revolution_beams(*args)  # placed once for the grid and every virtual scan
        if self.trav is not None:
            self._add_terrain(od, beams)
        ob_nav, pf_nav = self._obstacle_nav, self.nav
        if self.floor_offset != 0.0:  # the band follows the floor near the robot
            ob_nav, pf_nav = (
                c.model_copy(
                    update={
                        k: getattr(c, k) + self.floor_offset
                        for k in ("band_min", "band_max", "free_band_max")
                    }
                )
                for c in (ob_nav, pf_nav)
            )
        vb = virtual_scan(*args, ob_nav, beams)
        field = vb.beyond(self.nav.min_horizontal_range)
        vs = field if self.nav.scan_mode == "band" else virtual_scan(*args, pf_nav, beams)
        self.last_scan = vb
        self.last_scan_t = s.t + s.scan_time
        od_vb = _odom_at(od, vb.t)
        self._obstacles.append((od_vb, field.points))
        self._near.append(
            (
                od_vb,
                vb.points[
                    np.hypot(vb.points[:, 0], vb.points[:, 1]) < self.nav.watchdog_memory_radius
                ],
            )
        )
        if len(vs.points) < self.min_points:
            self.scans_skipped += 1
            return False
        odom_ref = _odom_at(od, vs.t)
        rng = vs.ranges if vs.ranges is not None else np.hypot(vs.points[:, 0], vs.points[:, 1])
        w = hit_weights(rng, self.config.lidar, self.nav.hit_sigma_ref)
        frac = trace_fractions(
            vs.points, range_sigma(rng, self.config.lidar), self.nav.free_noise_margin
        )
        op = vs.open_points if vs.open_points is not None else np.zeros((0, 2))
        self._recent.append((odom_ref, vs.points, vs.free, w, frac, op))
        pts, free, w_occ, trace_frac, is_hit = self._merged(odom_ref)
        matchable = self.nav.scan_mode != "band" or vs.median_abs_tilt <= math.radians(
            self.nav.match_max_tilt_deg
        )
        i = self.store.append(vs.t, odom_ref, pts, free, matchable, w_occ, trace_frac, is_hit)
        if self.pf.step(i):
            self.updates += 1
            if self.loops is not None:
                self.loops.after_update(self.pf, self.store)
        self.scans_used += 1
        pose = self._pose_of(i)
        self.T_map_odom = relative_inverse(pose, odom_ref)
        return True

    def _add_terrain(self, od: np.ndarray, beams: RevolutionBeams) -> None:
        """This revolution's rays into the traversability grid (map frame by the current
        ``T_map_odom``); the floor near the robot sets the height band's shift."""
        assert self.trav is not None  # called only with the grid on
        if self._trav_rev != self.map_revision:
            # a loop closure moved the map: the grid's cells were placed with the old poses
            self.trav = TraversabilityGrid(self.nav.trav_cell, terrain_limits(self.config))
            self._trav_rev = self.map_revision
        o_b, e_b, hit = beams.rays()
        if not len(e_b):
            return
        pose = compose(self.T_map_odom, _odom_at(od, beams.t_ref))
        c, s_ = math.cos(pose[2]), math.sin(pose[2])
        R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        t3 = np.array([pose[0], pose[1], 0.0])
        floor = self.floor_offset
        self.trav.add(o_b @ R.T + t3, e_b @ R.T + t3, hit, (pose[0], pose[1]), floor)
        self.trav.mark_driven(pose[0], pose[1], self.config.robot.body_radius)
        f = self.trav.floor_near(pose[0], pose[1], 0.6)
        dead = self.nav.trav_floor_deadband
        self.floor_offset = f if f is not None and abs(f) > dead else 0.0

    def terrain_obstacles_map(
        self, x: float, y: float, radius: float, grid: PlanGrid | None = None
    ) -> np.ndarray:
        """Points (M, 2), map frame, m, of the traversability grid's obstacle and drop cells
        within ``radius`` m of (x, y): each cell's centre and corners (a cell's edge is half a
        cell nearer than its centre). Obstacle cells within ``nav.trav_wall_margin`` of an
        occupied cell of ``grid`` are left out (the occupancy map has them); drops never."""
        if self.trav is None:
            return np.zeros((0, 2))
        pts, drop = self.trav.blocked_near(x, y, radius)
        if len(pts) and grid is not None and self.nav.trav_wall_margin > 0:
            r = np.floor((pts[:, 1] - grid.y0) / grid.cell).astype(int)
            c = np.floor((pts[:, 0] - grid.x0) / grid.cell).astype(int)
            H, W = grid.shape
            ok = (r >= 0) & (r < H) & (c >= 0) & (c < W)
            clear = np.full(len(pts), np.inf)
            clear[ok] = grid.clearance[r[ok], c[ok]]
            pts = pts[drop | (clear > self.nav.trav_wall_margin)]
        if not len(pts):
            return pts
        h = 0.5 * self.trav.cell
        offs = np.array([[0.0, 0.0], [-h, -h], [-h, h], [h, -h], [h, h]])
        return (pts[:, None, :] + offs[None]).reshape(-1, 2)

    def _merged(
        self, odom_ref: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """The points of the last ``merge_revolutions`` revolutions in the base frame at
        ``odom_ref`` (returns, then the free ends of rays without a return), their free-space
        flags, hit weights and traced fractions (None when off), and which are returns (None when
        all are)."""
        pts, free, ws, fs, hits = [], [], [], [], []
        for od, p, f, w, fr, op in self._recent:
            rel = relative(odom_ref, od)  # older base frame in the newest one
            pts.append(transform_points(rel, np.vstack([p, op])))
            free.append(np.concatenate([f, np.ones(len(op), bool)]))
            ws.append(np.concatenate([np.ones(len(p)) if w is None else w, np.ones(len(op))]))
            # an older revolution's beams start where the base was then, not at the newest origin:
            # the fraction is kept (the origins differ by the short motion of a few revolutions)
            fs.append(np.concatenate([np.ones(len(p)) if fr is None else fr, np.ones(len(op))]))
            hits.append(np.concatenate([np.ones(len(p), bool), np.zeros(len(op), bool)]))
        w_occ = None if self.nav.hit_sigma_ref <= 0 else np.concatenate(ws)
        trace_frac = None if self.nav.free_noise_margin <= 0 else np.concatenate(fs)
        is_hit = np.concatenate(hits)
        return (
            np.vstack(pts),
            np.concatenate(free),
            w_occ,
            trace_frac,
            (None if is_hit.all() else is_hit),
        )

    def _pose_of(self, i: int) -> np.ndarray:
        pf = self.pf
        b = pf.best()
        j = pf.last_update
        if i == j:
            return pf.poses[b].copy()
        delta = pf.between.get(i)
        if delta is None:
            delta = relative(self.store.odom_pose[j], self.store.odom_pose[i])
        return compose(pf.poses[b], delta)

    # -- estimates ---------------------------------------------------------------------------
    @property
    def map_revision(self) -> int:
        """Grows when a loop closure rebuilt the map and moved the pose (the closures so far)."""
        return len(self.loops.events) if self.loops is not None else 0

    @property
    def last_loop(self) -> LoopEvent | None:
        """The latest online loop closure, or None when there was none (or loops are off)."""
        return self.loops.events[-1] if self.loops is not None and self.loops.events else None

    def pose(self) -> tuple[float, float, float]:
        """Best estimate of the base pose in the map frame now (latest odometry), (x, y, yaw)."""
        if not self._odom:
            return (0.0, 0.0, 0.0)
        _, x, y, yaw = self._odom[-1]
        p = compose(self.T_map_odom, np.array([x, y, yaw]))
        return float(p[0]), float(p[1]), float(p[2])

    def covariance(self) -> np.ndarray:
        """Weighted covariance (3, 3) of the particles' poses (x, y, yaw) after the last update."""
        w = libm.exp(self.pf.logw - self.pf.logw.max())
        w /= w.sum()
        p = self.pf.poses.copy()
        b = self.pf.best()
        p[:, 2] = p[b, 2] + libm.wrap(p[:, 2] - p[b, 2])
        mu = (w[:, None] * p).sum(axis=0)
        d = p - mu
        return (w[:, None, None] * np.einsum("ni,nj->nij", d, d)).sum(axis=0)

    def dense_map(self) -> tuple[np.ndarray, float, float]:
        """The best particle's log-odds grid (rows = y), with the (x, y) of its lower-left corner.

        Built once per scan given to the filter (the maps change only then) and shared by its
        callers (planning grid, known area, /map): treat the array as read-only."""
        key = (self.scans_used, len(self.store), self.pf.best(), self.map_revision)
        if self._dense_key != key:
            lo, _, x0, y0 = self.pf.maps.dense(self.pf.best())
            self._dense = (lo, x0, y0)
            self._dense_key = key
        assert self._dense is not None  # set with its key
        return self._dense

    def floor_plan_grid(self, t: float) -> PlanGrid:
        """The planning grid with the traversability grid's known floor as free space as well
        (:func:`merge_traversability`): for a space whose walls the height band does not reach."""
        grid = self.plan_grid(t, 0.0)
        if self.trav is None:
            return grid
        return merge_traversability(
            grid, self.trav, self.nav.inflation, self.nav.trav_wall_margin, floor_free=True
        )

    def plan_grid(self, t: float, max_age: float = 1.0) -> PlanGrid:
        """The planning grid of the current map, rebuilt when older than ``max_age`` s; the
        traversability grid's obstacles and drops are occupied cells in it."""
        if self._grid is None or t - self._grid_t >= max_age or self._grid_rev != self.map_revision:
            lo, x0, y0 = self.dense_map()
            n = self.nav
            self._grid = build_plan_grid(
                lo,
                x0,
                y0,
                self.cfg.cell,
                n.plan_cell,
                n.inflation,
                self.cfg.occupied_threshold,
                n.plan_free_threshold,
            )
            if self.trav is not None and self._trav_rev == self.map_revision:
                self._grid = merge_traversability(
                    self._grid, self.trav, n.inflation, n.trav_wall_margin, floor_free=False
                )
            self._grid_t = t
            self._grid_rev = self.map_revision
        return self._grid

    def scan_points_map(self) -> np.ndarray:
        """Band endpoints (M, 2) of the last ``nav.obstacle_revolutions`` revolutions, map frame."""
        return self._points_map(self._obstacles)

    def near_points_map(self) -> np.ndarray:
        """Band endpoints within ``nav.watchdog_memory_radius`` of the robot of the last
        ``nav.watchdog_revolutions`` revolutions, in the map frame (M, 2): what the watchdog
        checks."""
        return self._points_map(self._near)

    def _points_map(self, revolutions) -> np.ndarray:
        pts = []
        for odom, p in revolutions:
            if not len(p):
                continue
            pts.append(transform_points(compose(self.T_map_odom, odom), p))
        return np.vstack(pts) if pts else np.zeros((0, 2))


def terrain_limits(config: MuqiConfig) -> TerrainLimits:
    """The traversability grid's limits from the robot (``config.robot``) and ``config.nav``."""
    n, rb = config.nav, config.robot
    return TerrainLimits(
        max_step=n.trav_max_step,
        max_slope=math.radians(n.trav_max_slope_deg),
        max_roughness=n.trav_max_roughness,
        min_points=n.trav_min_points,
        robot_height=rb.collision_max_height,
        drop_range=n.trav_drop_range,
        min_range=rb.body_radius + 0.12,
        max_range=n.trav_max_range,
        # obstacles reaching 0.1 m into the height band are surely in the occupancy map
        tall=n.band_min + 0.10,
    )


def extend_odometry(od: np.ndarray, t_end: float) -> np.ndarray:
    """The odometry samples ``od`` (K, 4) = (t s, x m, y m, yaw rad), with one more sample at
    ``t_end`` when the newest is older, extrapolated at the velocity of the two newest samples
    (for at most ``MAX_EXTRAPOLATION_S``; an older gap is held, as interpolation clamps).

    A revolution is complete at its last beam, up to one odometry period (20 ms at 50 Hz) after
    the newest odometry reading; holding the pose there misplaces the last beams and the
    revolution's reference pose by that period times the turn rate: 2 deg at 100 deg/s, the
    rate of the explorer's turns in place (the mine diagnosis: docs/exploration.md)."""
    gap = t_end - od[-1, 0]
    if gap <= 0.0 or len(od) < 2:
        return od
    span = od[-1, 0] - od[-2, 0]
    if span <= 0.0:
        return od
    rate = (od[-1, 1:] - od[-2, 1:]) / span
    rate[2] = math.remainder(od[-1, 3] - od[-2, 3], 2.0 * math.pi) / span
    step = min(gap, MAX_EXTRAPOLATION_S)
    return np.vstack([od, np.r_[od[-1, 0] + step, od[-1, 1:] + rate * step]])


def _odom_at(od: np.ndarray, t: float) -> np.ndarray:
    """Planar odometry pose (3,) = (x, y, yaw in (-pi, pi]) at time ``t`` from samples ``od`` (K, 4)
    (t, x, y, yaw): :func:`muqi_graph.geometry.interpolate_planar`, clamped at the ends."""
    pose = interpolate_planar(od[:, 0], od[:, 1:], np.array([t]))[0]
    pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
    return pose


def relative_inverse(pose_map: np.ndarray, pose_odom: np.ndarray) -> np.ndarray:
    """T_map_odom = pose_map * pose_odom^-1 as (x, y, yaw)."""
    c, s = math.cos(pose_odom[2]), math.sin(pose_odom[2])
    inv = np.array(
        [
            -(c * pose_odom[0] + s * pose_odom[1]),
            -(-s * pose_odom[0] + c * pose_odom[1]),
            -pose_odom[2],
        ]
    )
    return compose(pose_map, inv)
