"""Rao-Blackwellized particle filter SLAM in 2D, in the spirit of gmapping (Grisetti et al. 2007).

Each particle is a robot pose, a path (a node of a shared ancestry tree) and an occupancy grid
(tiles shared copy-on-write, :mod:`.grid`). An update, triggered when the odometry moved
``linear_update`` / turned ``angular_update`` / ``temporal_update`` passed since the last one:

1. every particle scan-matches the odometry prediction against its own map and draws its new
   pose from the improved proposal around the match (:mod:`.matcher`); its log-weight grows by
   log eta (the normalizer of the proposal) times ``weight_gain`` on the likelihood part;
2. N_eff = 1 / sum(w^2) of the normalized weights; below ``resample_threshold * particles`` the
   particles are resampled (low-variance / systematic resampling, Thrun table 4.4) and the
   weights reset; maps are shared by reference;
3. the scan is inserted into every particle's map at its new pose.

The first scan is inserted once and shared by all particles; so is every
``stationary_start_every``-th scan until the robot first moves (its pose is exactly the start
pose). Scans between updates are not used by the filter. The trajectory is the best particle's
path: at an update scan its scan match (``trajectory_pose: match``, the proposal's mode, free of
the draw's noise; its sample where the match was refused) or its sampled pose, and at a scan in
between that pose composed with the odometry since (or its single match,
``match_between_updates``), with ``between_odometry: bridged`` corrected to end at the next
update's pose (the odometry's drift over the interval spread over its scans). The best
particle is the one with the highest weight after the last update; on ties (all weights are
equal after resampling) the one whose path has the highest log-weight summed over all updates
(gmapping's ``weightSum``), not an arbitrary copy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, cast

import numpy as np

from muqi_graph import libm
from muqi_graph.frontend.pf.grid import TileMaps
from muqi_graph.frontend.pf.matcher import match_one, propose
from muqi_graph.frontend.pf.settings import PFConfig
from muqi_graph.geometry import compose_planar as compose
from muqi_graph.geometry import relative_planar as relative
from muqi_graph.geometry import wrap_angle
from muqi_graph.io.carmen import LaserScans


class ScanSource(Protocol):
    """What the filter reads of its scans outside :meth:`ParticleFilter._beams`: a CARMEN log's
    :class:`LaserScans`, or the online side's store of virtual scans."""

    @property
    def t(self) -> np.ndarray:
        """Timestamps (N,) of the scans, s."""

    @property
    def odom_pose(self) -> np.ndarray:
        """Odometry poses (N, 3) (x m, y m, yaw rad) of the robot at the scans."""

    def __len__(self) -> int: ...

    def laser_offset(self, i: int = 0) -> np.ndarray:
        """Pose (3,) (x m, y m, yaw rad) of the laser in the base frame at scan i."""

    def angles(self, i: int = 0) -> np.ndarray:
        """Beam bearings (B,) of scan i in the laser frame, rad."""


def beam_step(spacing_deg: float, resolution: float) -> int:
    """Every how many beams of a scan with ``resolution`` (rad between beams) lie ``spacing_deg``
    (deg) apart in bearing: at least 1."""
    return max(1, round(math.radians(spacing_deg) / max(abs(float(resolution)), 1e-9)))


def scan_beams(
    scans: LaserScans, i: int, cfg: PFConfig, laser_offset: tuple[float, float, float]
) -> dict[str, np.ndarray]:
    """Scan ``i``'s beams as the filter inserts them, with the laser at ``laser_offset`` (x m,
    y m, yaw rad) on the base: ranges ``r`` (B,), bearings' cos ``ca`` and sin ``sa`` in the base
    frame, ``valid`` (a return within the scan's range limits), ``hit`` (valid and shorter than
    ``max_range_used``), ``trace`` (the hits ``free_beam_spacing_deg`` apart) and end points
    ``bx``, ``by`` (m, base frame; a beam without a reading ends at the laser)."""
    lox, loy, lot = laser_offset
    r = scans.ranges[i].astype(np.float64)
    a = scans.start_angle[i] + scans.resolution[i] * np.arange(r.size) + lot
    ca, sa = np.cos(a), np.sin(a)
    valid = np.isfinite(r) & (r > cfg.match_min_range) & (r < scans.max_range[i])
    hit = valid & (r < cfg.max_range_used)
    step = beam_step(cfg.free_beam_spacing_deg, scans.resolution[i])
    trace = hit & (np.arange(r.size) % step == 0)
    reach = np.where(np.isnan(r), 0.0, r)  # a NaN (no reading, from a bag) must not reach the map
    bx = lox + reach * ca
    by = loy + reach * sa
    return {
        "r": r,
        "ca": ca,
        "sa": sa,
        "valid": valid,
        "hit": hit,
        "trace": trace,
        "bx": bx,
        "by": by,
    }


def low_variance_resample(w: np.ndarray, u0: float) -> np.ndarray:
    """Thrun table 4.4: indices drawn with one uniform u0 in [0, 1)."""
    n = len(w)
    c = np.cumsum(w / w.sum())
    c[-1] = 1.0
    u = (u0 + np.arange(n)) / n
    return np.minimum(np.searchsorted(c, u, side="right"), n - 1).astype(np.int64)


@dataclass
class PFResult:
    """A finished run: the trajectory of every scan, the updates, and the particles' maps."""

    t: np.ndarray  # (N,) scan timestamps
    poses: np.ndarray  # (N, 3) best particle's pose at every scan
    update_scans: np.ndarray  # indices of the scans that were filter updates
    best: int
    maps: TileMaps
    stats: dict = field(default_factory=dict)


class ParticleFilter:
    """The filter over a log's ``scans`` (see module doc); :meth:`step` takes them one by one."""

    def __init__(self, cfg: PFConfig, scans: ScanSource) -> None:
        self.cfg = cfg
        self.scans = scans
        self.P = cfg.particles
        self.rng = np.random.default_rng(cfg.seed)
        self.maps = TileMaps(self.P, cfg.cell)
        self.poses = np.zeros((self.P, 3))
        self.logw = np.zeros(self.P)
        self._medoid_key: bytes | None = (
            None  # poses and weights the cached medoid was computed from
        )
        self._medoid = 0
        # log-weight summed over all updates, carried through resampling (gmapping's weightSum):
        # picks the best particle when resampling made the weights equal
        self.logw_total = np.zeros(self.P)
        # ancestry tree of the paths: node -> (scan index, pose, parent)
        self._node_pose: list[np.ndarray] = []
        self._node_out: list[np.ndarray] = []  # the scan matches (pf.trajectory_pose: match)
        self._node_parent: list[np.ndarray] = []
        self._node_scan: list[int] = []
        self.node = np.zeros(self.P, np.int64)
        self._n_nodes = 0
        self.last_update: int | None = None
        self._stationary_scans = 0
        self.updates: list[int] = []
        self.resamplings = 0
        self.update_seconds: list[float] = []
        self.neff: list[float] = []
        self.matched_fraction: list[float] = []
        self.beams_on_walls: list[float] = []  # per update: the favoured particle's match
        self.between: dict[int, np.ndarray] = {}  # scan -> pose relative to the last update's pose
        off = scans.laser_offset(0)
        self.lox, self.loy, self.lot = float(off[0]), float(off[1]), float(off[2])
        self.angles = scans.angles(0)

    # -- beams -------------------------------------------------------------------------------
    def _beams(self, i: int) -> dict:
        cfg = self.cfg
        scans = cast(LaserScans, self.scans)  # the beams of a log; subclasses read other sources
        b = scan_beams(scans, i, cfg, (self.lox, self.loy, self.lot))
        r, ca, sa, valid, bx, by = b["r"], b["ca"], b["sa"], b["valid"], b["bx"], b["by"]
        m = valid & (r < cfg.match_max_range)
        idx = np.nonzero(m)[0]
        step = beam_step(cfg.match_beam_spacing_deg, scans.resolution[i])
        fine = idx[::step]
        coarse = idx[:: 2 * step]

        def sel(k):
            return (
                np.ascontiguousarray(bx[k]),
                np.ascontiguousarray(by[k]),
                np.ascontiguousarray(ca[k]),
                np.ascontiguousarray(sa[k]),
            )

        return dict(
            bx=bx,
            by=by,
            hit=b["hit"],
            trace=b["trace"],
            fine=sel(fine),
            coarse=sel(coarse),
            n_fine=len(fine),
        )

    # -- tree ----------------------------------------------------------------------------------
    def _add_nodes(
        self, scan: int, poses: np.ndarray, parents: np.ndarray, out: np.ndarray | None = None
    ) -> None:
        self._node_pose.append(poses.copy())
        self._node_out.append(poses.copy() if out is None else out.copy())
        self._node_parent.append(parents.copy())
        self._node_scan.append(scan)
        base = self._n_nodes
        self._n_nodes += self.P
        self.node = np.arange(base, base + self.P, dtype=np.int64)

    def path_of(self, p: int, reported: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(update scan indices, poses (K, 3)) of particle p's path, oldest first: its sampled
        poses, or with ``reported`` its scan matches (the sample where a match was refused)."""
        nodes = self._node_out if reported else self._node_pose
        poses = []
        scans = []
        n = int(self.node[p])
        while n >= 0:
            level, k = divmod(n, self.P)
            poses.append(nodes[level][k])
            scans.append(self._node_scan[level])
            n = int(self._node_parent[level][k])
        return np.array(scans[::-1]), np.array(poses[::-1])

    # -- filter --------------------------------------------------------------------------------
    def _insert(self, i: int, beams: dict) -> None:
        c = self.cfg
        self.maps.integrate(
            self.poses,
            self.lox,
            self.loy,
            beams["bx"],
            beams["by"],
            beams["hit"],
            beams["trace"],
            c.l_occ,
            c.l_free,
            c.l_min,
            c.l_max,
            beams.get("w_occ"),
            beams.get("trace_frac"),
        )

    def _stationary(self, i: int) -> bool:
        """Odometry at scan i is where it was at the first scan (within 1 mm, 1 mrad)."""
        o0 = self.scans.odom_pose[self.updates[0]]
        o1 = self.scans.odom_pose[i]
        return (
            math.hypot(o1[0] - o0[0], o1[1] - o0[1]) < 1e-3
            and abs(math.atan2(math.sin(o1[2] - o0[2]), math.cos(o1[2] - o0[2]))) < 1e-3
        )

    def _triggered(self, i: int) -> bool:
        c = self.cfg
        o0 = self.scans.odom_pose[self.last_update]
        o1 = self.scans.odom_pose[i]
        if math.hypot(o1[0] - o0[0], o1[1] - o0[1]) >= c.linear_update and c.linear_update >= 0:
            return True
        if abs(math.atan2(math.sin(o1[2] - o0[2]), math.cos(o1[2] - o0[2]))) >= c.angular_update:
            return True
        if (
            c.temporal_update > 0
            and self.scans.t[i] - self.scans.t[self.last_update] >= c.temporal_update
        ):
            return True
        return False

    def step(self, i: int) -> bool:
        """Process scan i; returns True when it was a filter update."""
        c = self.cfg
        if self.last_update is None:
            self.poses[:] = self.scans.odom_pose[i]
            beams = self._beams(i)
            self._insert_first(beams)
            self._add_nodes(i, self.poses, np.full(self.P, -1, np.int64))
            self.last_update = i
            self.updates.append(i)
            return True
        if c.stationary_start_every > 0 and len(self.updates) == 1 and self._stationary(i):
            # the robot has not moved since the first scan: its pose is still exactly the start
            # pose, shared by all particles; every k-th such scan goes into the shared first map
            self._stationary_scans += 1
            if self._stationary_scans % c.stationary_start_every == 0:
                self._insert_first(self._beams(i))
            return False
        if not self._triggered(i):
            if self.cfg.match_between_updates:
                self._match_between(i)
            return False
        t0 = time.perf_counter()
        beams = self._beams(i)
        bx, by, ux, uy = beams["fine"]
        bxc, byc, uxc, uyc = beams["coarse"]
        z = self.rng.standard_normal((self.P, 6))
        u0 = float(self.rng.random())
        new = np.empty((self.P, 3))
        inc = np.empty(self.P)
        matched = np.zeros(self.P, np.bool_)
        match = np.empty((self.P, 3))
        near = np.empty(self.P, np.int64)
        k = c.cell * c.cell / (2 * c.sigma * c.sigma)
        cap = ((c.window + 0.5) * c.cell) ** 2 / (2 * c.sigma**2)
        cap_c = ((c.coarse_window + 0.5) * c.cell) ** 2 / (2 * c.sigma**2)
        m = self.maps
        propose(
            self.poses,
            self.scans.odom_pose[self.last_update].copy(),
            self.scans.odom_pose[i].copy(),
            bx,
            by,
            ux,
            uy,
            bxc,
            byc,
            uxc,
            uyc,
            m.table,
            m.tx0,
            m.ty0,
            m.lo,
            m.mx,
            m.my,
            m.inv_res,
            c.window,
            c.coarse_window,
            k,
            cap,
            cap_c,
            c.step_linear,
            c.step_angular,
            c.refinements,
            c.match_fine_levels,
            int(math.ceil(c.min_match_fraction * beams["n_fine"])),
            c.coarse_skip_fraction,
            np.array([c.alpha1, c.alpha2, c.alpha3, c.alpha4]),
            c.min_trans_std,
            c.min_rot_std,
            c.proposal_delta_linear,
            c.proposal_delta_angular,
            c.proposal_min_std_linear,
            c.proposal_min_std_angular,
            c.weight_gain,
            z,
            new,
            inc,
            matched,
            match,
            c.match_prior,
            c.proposal_covariance == "laplace",
            near,
        )
        self.last_prior = self.poses.copy()  # diagnostics of the last update: poses before it,
        self.last_match = match  # each particle's scan match, whether it was accepted,
        self.last_matched = matched  # and its log-weight increment
        self.last_inc = inc
        self.last_new = new.copy()
        self.logw += inc
        self.logw -= self.logw.max()
        self.logw_total += inc
        self.logw_total -= self.logw_total.max()
        parents = self.node.copy()
        self.poses = new
        at_match = np.where(matched[:, None], match, new)  # the mode; the sample where refused
        at_match[:, 2] = wrap_angle(at_match[:, 2])
        self._add_nodes(i, self.poses, parents, at_match)
        w = libm.exp(self.logw)
        w /= w.sum()
        neff = 1.0 / float(np.sum(w * w))
        self.neff.append(neff)
        self.matched_fraction.append(float(matched.mean()))
        # the share of beams near a wall at the match of the particle this update favoured
        self.beams_on_walls.append(int(near[np.argmax(self.logw)]) / max(beams["n_fine"], 1))
        if neff < c.resample_threshold * self.P:
            idx = low_variance_resample(w, u0)
            self.maps.resample(idx)
            self.poses = self.poses[idx].copy()
            self.node = self.node[idx].copy()
            self.logw = np.zeros(self.P)
            self.logw_total = self.logw_total[idx] - self.logw_total.max()
            self.resamplings += 1
            self.last_resampled = True
        else:
            self.last_resampled = False
        self._insert(i, beams)
        self.last_update = i
        self.updates.append(i)
        self.update_seconds.append(time.perf_counter() - t0)
        return True

    def _params(self) -> tuple:
        c = self.cfg
        k = c.cell * c.cell / (2 * c.sigma * c.sigma)
        cap = ((c.window + 0.5) * c.cell) ** 2 / (2 * c.sigma**2)
        cap_c = ((c.coarse_window + 0.5) * c.cell) ** 2 / (2 * c.sigma**2)
        return k, cap, cap_c

    def _match_between(self, i: int) -> None:
        """A scan between updates: match it against the currently best particle's map, from that
        particle's pose composed with the odometry; keep the result relative to the last update."""
        c = self.cfg
        b = self.best()
        j = self.last_update
        pred = compose(self.poses[b], relative(self.scans.odom_pose[j], self.scans.odom_pose[i]))
        beams = self._beams(i)
        bx, by, ux, uy = beams["fine"]
        bxc, byc, uxc, uyc = beams["coarse"]
        k, cap, cap_c = self._params()
        m = self.maps
        x, y, th, _, near = match_one(
            b,
            pred[0],
            pred[1],
            pred[2],
            bx,
            by,
            ux,
            uy,
            bxc,
            byc,
            uxc,
            uyc,
            m.table,
            m.tx0,
            m.ty0,
            m.lo,
            m.mx,
            m.my,
            m.inv_res,
            c.window,
            c.coarse_window,
            k,
            cap,
            cap_c,
            c.step_linear,
            c.step_angular,
            c.refinements,
            c.match_fine_levels,
            c.coarse_skip_fraction,
        )
        if near >= c.min_match_fraction * beams["n_fine"]:
            self.between[i] = relative(self.poses[b], np.array([x, y, th]))

    def _insert_first(self, beams: dict) -> None:
        # the tables of all particles are identical and empty: fill particle 0, then share
        self._insert_single(self.maps, beams, self.poses[0])
        self.maps.share_from(0)

    def _insert_single(self, maps: TileMaps, beams: dict, pose: np.ndarray) -> None:
        """Insert one scan's beams into particle 0's map of ``maps`` at ``pose`` (3,)."""
        c = self.cfg
        from muqi_graph.frontend.pf.grid import integrate_scans

        m = maps
        bx, by = beams["bx"], beams["by"]
        reach = float(np.sqrt(bx[beams["hit"]] ** 2 + by[beams["hit"]] ** 2).max(initial=1.0)) + 1.0
        x, y = pose[0], pose[1]
        m.ensure_covers(x - reach, y - reach, x + reach, y + reach)
        one = np.ascontiguousarray(np.asarray(pose, np.float64).reshape(1, 3))
        while (
            integrate_scans(
                0,
                one,
                self.lox,
                self.loy,
                bx,
                by,
                beams["hit"],
                beams["trace"],
                m.inv_res,
                c.l_occ,
                c.l_free,
                c.l_min,
                c.l_max,
                m.table,
                m.tx0,
                m.ty0,
                m.lo,
                m.mx,
                m.my,
                m.cnt,
                m.refcnt,
                m.free_stack,
                m.nfree,
                beams.get("w_occ"),
                beams.get("trace_frac"),
            )
            < 1
        ):
            m.grow_pool()

    def insert_one(self, maps: TileMaps, i: int, pose: np.ndarray) -> None:
        """Insert scan i into particle 0's map of ``maps`` at ``pose`` (3,) (a map rebuilt from a
        corrected path; share it with :meth:`TileMaps.share_from`)."""
        self._insert_single(maps, self._beams(i), pose)

    def reset(self, pose: np.ndarray, maps: TileMaps) -> None:
        """Every particle restarts at ``pose`` (3,) with the map ``maps`` (all particles' tables
        equal), equal weights, and a path that begins at the last update's scan (a loop closure
        corrected the path and rebuilt the map; :mod:`.loop_closure`)."""
        self.maps = maps
        self.poses = np.tile(np.asarray(pose, float), (self.P, 1))
        self.logw = np.zeros(self.P)
        self.logw_total = np.zeros(self.P)
        assert self.last_update is not None  # a loop closure follows an update
        self._add_nodes(self.last_update, self.poses, np.full(self.P, -1, np.int64))

    def best(self) -> int:
        """The reported particle (``pf.estimate``): highest weight, or the medoid (:meth:`medoid`).

        Called many times per scan (pose, map, planning); the medoid is recomputed only when the
        poses or weights changed (compared by content: callers and tests may set them directly)."""
        if self.cfg.estimate != "medoid":
            return self.best_weight()
        key = self.poses.tobytes() + self.logw.tobytes() + self.logw_total.tobytes()
        if key != self._medoid_key:
            self._medoid_key, self._medoid = key, self.medoid()
        return self._medoid

    def best_weight(self) -> int:
        """The particle with the highest weight; among equal weights (after resampling) the one
        whose path had the highest summed log-weight."""
        top = self.logw >= self.logw.max() - 1e-12
        return int(np.argmax(np.where(top, self.logw_total, -np.inf)))

    def medoid(self) -> int:
        """The particle nearest to the particles' weighted mean pose, in the Mahalanobis distance of
        their weighted covariance (x, y m, yaw rad; headings relative to the highest-weight
        particle's): each direction counts by how far the set spreads along it. Among equally near
        ones the highest summed log-weight.

        When the scans cannot tell the particles apart (a drift's axis, a nodding lidar's steep
        revolutions that see only the side walls) their weights differ by noise and the highest
        is any particle of the spread; the one at its centre is a consistent pose and map near the
        posterior mean. (Why the Mahalanobis distance: docs/decisions/pf-motion-model.md.)"""
        ref = self.best_weight()
        w = libm.exp(self.logw - self.logw.max())
        w /= w.sum()
        d = self.poses - self.poses[ref]
        d[:, 2] = wrap_angle(d[:, 2])
        dc = d - w @ d
        cov = (w[:, None] * dc).T @ dc + np.diag([1e-10, 1e-10, 1e-12])
        m = np.einsum("pi,ij,pj->p", dc, np.linalg.inv(cov), dc)
        near = m <= m.min() + 1e-9
        if near[ref]:
            return ref
        return int(np.argmax(np.where(near, self.logw_total, -np.inf)))

    def run(self, progress: Callable[[int], None] | None = None) -> PFResult:
        """Step through every scan (``progress(i)`` after scan i) and return the result."""
        t_start = time.perf_counter()
        n = len(self.scans)
        for i in range(n):
            self.step(i)
            if progress is not None:
                progress(i)
        return self.result(time.perf_counter() - t_start)

    def _health(self, upd: np.ndarray, up_poses: np.ndarray) -> dict:
        """The filter's own health over the run: the share of updates whose particles mostly had
        no good match, where N_eff was lowest, and the largest step of the reported path against
        the odometry's between two updates (m, s from the first scan); ``series``, per update
        (s from the first scan): N_eff, the share of particles whose match held, the share of the
        favoured particle's beams near a wall, and the reported path's step against the
        odometry's since the update before (m)."""
        t0 = float(self.scans.t[0])
        poor = [f < 0.5 for f in self.matched_fraction]
        out: dict = {"poor_match_share": float(np.mean(poor)) if poor else 0.0}
        if self.neff:
            k = int(np.argmin(self.neff))
            out |= {
                "neff_min": float(self.neff[k]),
                "neff_min_at_s": float(self.scans.t[self.updates[k + 1]]) - t0,
            }
        steps = [
            float(
                np.hypot(
                    *(
                        relative(up_poses[k - 1], up_poses[k])
                        - relative(self.scans.odom_pose[upd[k - 1]], self.scans.odom_pose[upd[k]])
                    )[:2]
                )
            )
            for k in range(1, len(upd))
        ]
        if steps:
            k = int(np.argmax(steps))
            out |= {
                "largest_step_vs_odometry_m": steps[k],
                "largest_step_at_s": float(self.scans.t[upd[k + 1]]) - t0,
            }

        def when(scans: Any) -> list[float]:
            return [round(float(self.scans.t[j]) - t0, 3) for j in scans]

        out["series"] = {
            "t_s": when(self.updates[1:]),  # the first update has no match, no weights
            "neff": [round(v, 2) for v in self.neff],
            "matched_fraction": [round(v, 4) for v in self.matched_fraction],
            "beams_on_walls": [round(v, 4) for v in self.beams_on_walls],
            "step_t_s": when(upd[1:]),
            "step_vs_odometry_m": [round(v, 4) for v in steps],
        }
        return out

    def _bridge(self, poses: np.ndarray, upd: np.ndarray, up_out: np.ndarray) -> None:
        """Correct, in place, the odometry-composed poses (n, 3) of the scans between each two
        consecutive updates ``upd`` (reported poses ``up_out`` (K, 3)) so that they end at the
        next update's pose: the gap between the odometry's motion over the interval and the
        reported one (in the first update's frame: x, y in m, heading in rad) is added in
        proportion to the odometry's accumulated |rotation| (heading) and path length (x, y)
        since the first update (each falling back to the other, then to the time, where the
        interval has none). Scans with a single match (``between``) keep it."""
        odom, t = self.scans.odom_pose, self.scans.t
        for k in range(len(upd) - 1):
            j, j2 = int(upd[k]), int(upd[k + 1])
            if j2 - j < 2:
                continue
            seg = odom[j : j2 + 1]
            step = np.diff(seg, axis=0)
            rot = np.concatenate([[0.0], np.cumsum(np.abs(wrap_angle(step[:, 2])))])
            path = np.concatenate([[0.0], np.cumsum(np.hypot(step[:, 0], step[:, 1]))])
            span = t[j : j2 + 1] - t[j]
            progs = []
            for first, second in ((path, rot), (rot, path)):
                for p in (first, second, span):
                    if p[-1] > 1e-9:
                        progs.append(p / p[-1])
                        break
                else:
                    progs.append(np.zeros_like(p))
            s_xy, s_th = progs
            # the gap, in the first update's frame, between the reported and odometry motions
            rel_odo = relative(seg[0], seg[-1])
            rel_out = relative(up_out[k], up_out[k + 1])
            g = rel_out - rel_odo
            g[2] = wrap_angle(g[2])
            for m in range(1, j2 - j):
                i = j + m
                if i in self.between:
                    continue
                r = relative(seg[0], seg[m])
                r = r + np.array([s_xy[m] * g[0], s_xy[m] * g[1], s_th[m] * g[2]])
                poses[i] = compose(up_out[k], r)

    def result(self, wall: float = 0.0) -> PFResult:
        """The best particle's trajectory at every scan, its update scans, maps and run statistics.

        Update scans get the path's reported poses (``trajectory_pose``); scans between updates
        the sampled pose composed with their match (``between``), else the reported pose composed
        with the odometry since (``between_odometry: bridged``: and bridged to the next update,
        :meth:`_bridge`); ``wall`` is the run's wall time, s.
        """
        b = self.best()
        upd, up_poses = self.path_of(b)
        _, up_out = self.path_of(b, reported=self.cfg.trajectory_pose == "match")
        n = len(self.scans)
        poses = np.empty((n, 3))
        k = 0
        for i in range(n):
            while k + 1 < len(upd) and upd[k + 1] <= i:
                k += 1
            if upd[k] > i:  # before the first update (cannot happen: scan 0 is the first)
                poses[i] = up_poses[0]
                continue
            j = upd[k]
            delta = self.between.get(i) if i != j else None
            if delta is not None:  # matched against the map, relative to the sampled pose
                poses[i] = compose(up_poses[k], delta)
            else:  # the update's reported pose and the odometry since
                odo = relative(self.scans.odom_pose[j], self.scans.odom_pose[i])
                poses[i] = compose(up_out[k], odo)
        if self.cfg.between_odometry == "bridged":
            self._bridge(poses, upd, up_out)
        us = np.array(self.update_seconds) if self.update_seconds else np.zeros(1)
        stats = {
            "scans": n,
            "updates": len(self.updates),
            "resamplings": self.resamplings,
            "particles": self.P,
            "best_particle": b,
            "wall_s": wall,
            "update_ms_median": float(np.median(us) * 1e3),
            "update_ms_p95": float(np.percentile(us, 95) * 1e3),
            "neff_min": float(min(self.neff)) if self.neff else float(self.P),
            "matched_fraction_mean": float(np.mean(self.matched_fraction))
            if self.matched_fraction
            else 1.0,
            "tiles_in_use": self.maps.tiles_in_use,
            "map_memory_mb": self.maps.memory_bytes() / 2**20,
            "health": self._health(upd, up_poses),
        }
        return PFResult(
            t=self.scans.t.copy(),
            poses=poses,
            update_scans=upd,
            best=b,
            maps=self.maps,
            stats=stats,
        )
