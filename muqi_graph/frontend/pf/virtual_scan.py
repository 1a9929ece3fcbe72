"""A virtual horizontal scan from one revolution of the nodding lidar, for the 2D PF SLAM.

The thesis fed gmapping only the scans taken at tilt 0. Here every beam of every revolution is
placed in 3D with its own tilt and robot pose (the geometry of :mod:`muqi_graph.backend.beams`,
thesis 3.1.3)::

    p_base(t_i) = T_base_motor @ R_y(phi(t_i)) @ T_z(d) @ (r cos a_i, r sin a_i, 0)

and then moved into the base frame at the scan's reference time (its last beam) with the
odometry increment between the two times (per-beam deskew). Two modes:

- ``band``: keep the beams whose 3D endpoint lies in a height band above the floor
  (``band_min`` .. ``band_max``, default 0.10-0.60 m: what the robot can hit; a thin slice, because
  a rough or leaning wall lies at other horizontal positions at other heights, and each nodding
  revolution samples other heights; floor, ceiling, beams, trays and door lintels fall outside).
  Free space is traced only along the beams whose endpoint is at most ``free_band_max`` (0.6 m)
  high: the laser origin (about 0.29 m) and such an endpoint bound the
  ray's height, so a low obstacle under a ray to a high endpoint is not erased;
- ``thesis``: keep only the beams measured with |tilt| < ``thesis_max_tilt_deg`` (the thesis'
  choice, for comparison).

The result is the kept endpoints' horizontal positions (x, y) in the base frame at the reference
time, which the PF uses as beams from the base origin: a variable number per revolution.

Beams without a return (``+inf``, REP 117: nothing within ``range_max``) carry free space too
(band mode, ``no_return_free_range`` > 0): such a ray is free as far as it stays in the free
height band (``band_min`` .. ``free_band_max``), at most ``no_return_free_range`` and at most the
range of its returning neighbours (``NO_RETURN_NEIGHBOURS`` beams either side: a lost return among
returning neighbours is a dropout, not open space). Without it, a long drift is known only where
beams ended on its walls within the lidar's range: a wedge with its tip a few metres ahead, and
the explorer's frontier sits just in front of the robot. These *open* rays are returned as
``open_points`` (their free ends), never as obstacles or for matching.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.geometry import interpolate_planar, tilted_beam_in_motor


@dataclass(frozen=True)
class VirtualScan:
    """Endpoints (M, 2) in base_link at time ``t`` (s), m; ``free`` (M,) bool: trace free space
    along the beam (its endpoint is low enough); ``n_beams`` valid beams of the revolution;
    ``ranges`` (M,): the measured (3D, slanted) range of each kept beam, m (its noise grows with
    it)."""

    t: float
    points: np.ndarray
    n_beams: int
    free: np.ndarray | None = None
    median_abs_tilt: float = 0.0
    ranges: np.ndarray | None = None
    open_points: np.ndarray | None = None  # (K, 2) free ends of no-return rays, base frame at t, m

    def beyond(self, min_range: float) -> VirtualScan:
        """The same scan without the endpoints closer than ``min_range`` (m) to the base origin:
        what :func:`virtual_scan` gives with that ``min_horizontal_range`` (the free ends of rays
        without a return are cut at 0.5 m or more there, so they stay)."""
        far = np.hypot(self.points[:, 0], self.points[:, 1]) >= min_range
        return replace(
            self,
            points=self.points[far],
            free=None if self.free is None else self.free[far],
            ranges=None if self.ranges is None else self.ranges[far],
        )


NO_RETURN_NEIGHBOURS = 2  # beams either side whose returns bound a no-return ray's free length


def no_return_lengths(
    r: np.ndarray,
    valid: np.ndarray,
    z0: np.ndarray,
    dz: np.ndarray,
    max_range: float,
    z_min: float,
    z_max: float,
    neighbours: int = NO_RETURN_NEIGHBOURS,
) -> np.ndarray:
    """Free length (B,) m along every beam of a revolution without a return (``r == +inf``).

    The other beams get 0. The length is the shortest of ``max_range``, where the ray leaves
    [z_min, z_max], and the range of any beam within ``neighbours`` indices (a returning neighbour
    bounds it; a too-close or invalid neighbour makes it 0).

    Args:
        r: (B,) measured ranges, m (+inf: no return, -inf: too close, NaN: invalid).
        valid: (B,) bool, the beams with a usable return.
        z0: (B,) height of the laser origin above the floor, m.
        dz: (B,) vertical component of each beam's unit direction.
        max_range: longest free length, m.
        z_min: bottom of the free height band, m.
        z_max: top of the free height band, m.
        neighbours: beams either side whose ranges bound a no-return ray's length.
    """
    n = r.size
    L = np.zeros(n)
    open_ = np.isposinf(r)
    if not open_.any() or max_range <= 0:
        return L
    bound = np.where(valid, r, np.where(open_, np.inf, 0.0))
    nb = np.full(n, np.inf)
    for k in range(1, neighbours + 1):
        nb = np.minimum(nb, np.roll(bound, k))
        nb = np.minimum(nb, np.roll(bound, -k))
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(dz > 1e-12, (z_max - z0) / dz, np.inf)
        down = np.where(dz < -1e-12, (z_min - z0) / dz, np.inf)
    inside = (z0 >= z_min) & (z0 <= z_max)
    L = np.where(open_ & inside, np.minimum(np.minimum(max_range, nb), np.minimum(up, down)), 0.0)
    return np.maximum(L, 0.0)


def virtual_scan(
    ranges: np.ndarray,
    t0: float,
    angle_min: float,
    angle_increment: float,
    time_increment: float,
    range_min: float,
    range_max: float,
    tilt_at,
    odom_t: np.ndarray,
    odom_xyyaw: np.ndarray,
    motor_offset: tuple[float, float, float],
    laser_offset: float,
    cfg: NavConfig,
    beams: RevolutionBeams | None = None,
) -> VirtualScan:
    """The virtual horizontal scan of one revolution.

    Args:
        ranges: (B,) m, beam i at time ``t0 + i * time_increment``, bearing
            ``angle_min + i * angle_increment``.
        t0: time of the first beam, s.
        angle_min: bearing of the first beam in the laser frame, rad.
        angle_increment: bearing step between beams, rad.
        time_increment: time step between beams, s.
        range_min: shortest valid range, m.
        range_max: longest valid range, m.
        tilt_at: callable, times (N,) s -> tilt (N,) rad.
        odom_t: recent odometry times (K,), s, K >= 1.
        odom_xyyaw: recent odometry poses (K, 3) (x, y, yaw) in the odom frame.
        motor_offset: tilt_motor origin in base_link, m.
        laser_offset: d, the laser origin along the motor's Z axis, m.
        cfg: navigation settings (scan mode, height bands, ranges; module doc).
        beams: this revolution's :func:`revolution_beams` (the same arguments), so that its beams
            are placed and deskewed once for every virtual scan of it (default: placed here).
    """
    r = np.asarray(ranges, np.float64)
    n = r.size
    idx = np.arange(n)
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    t_ref = t0 + (n - 1) * time_increment
    open_pts = None
    if cfg.scan_mode == "band" and cfg.no_return_free_range > 0 and np.isposinf(r).any():
        # free ends of the rays without a return (module doc)
        tb = t0 + idx * time_increment
        phb = np.asarray(tilt_at(tb), np.float64)
        ab = angle_min + idx * angle_increment
        z0 = np.cos(phb) * laser_offset + motor_offset[2]  # the laser origin's height (range 0)
        L = no_return_lengths(
            r,
            valid,
            z0,
            -np.sin(phb) * np.cos(ab),
            min(cfg.no_return_free_range, range_max),
            cfg.band_min,
            cfg.free_band_max,
        )
        j = np.nonzero(L > 0)[0]
        if j.size:
            ox, oy, _ = _beam_in_base(L[j], ab[j], phb[j], laser_offset, motor_offset)
            bxo, byo = _deskew(ox, oy, tb[j], t_ref, odom_t, odom_xyyaw)
            keep_o = np.hypot(bxo, byo) >= max(cfg.min_horizontal_range, 0.5)
            open_pts = np.column_stack([bxo[keep_o], byo[keep_o]])
    if not valid.any():
        return VirtualScan(t_ref, np.zeros((0, 2)), 0, np.zeros(0, bool), open_points=open_pts)
    if beams is None:
        beams = revolution_beams(
            r,
            t0,
            angle_min,
            angle_increment,
            time_increment,
            range_min,
            range_max,
            tilt_at,
            odom_t,
            odom_xyyaw,
            motor_offset,
            laser_offset,
        )
    rv = beams.ranges[beams.valid]
    phi = beams.tilt[beams.valid]
    med_tilt = float(np.median(np.abs(phi)))
    px, py, pz = beams.ends[beams.valid].T
    bxy = beams.ends_ref[beams.valid]
    if cfg.scan_mode == "band":
        keep = (pz >= cfg.band_min) & (pz <= cfg.band_max)
    else:
        keep = np.abs(phi) < math.radians(cfg.thesis_max_tilt_deg)
    if not keep.any():
        return VirtualScan(
            t_ref,
            np.zeros((0, 2)),
            int(valid.sum()),
            np.zeros(0, bool),
            med_tilt,
            open_points=open_pts,
        )
    pz, rk = pz[keep], rv[keep]
    bx, by = bxy[keep, 0], bxy[keep, 1]
    far = np.hypot(bx, by) >= cfg.min_horizontal_range
    free = (pz <= cfg.free_band_max) if cfg.scan_mode == "band" else np.ones(len(pz), bool)
    return VirtualScan(
        t_ref,
        np.column_stack([bx[far], by[far]]),
        int(valid.sum()),
        free[far],
        med_tilt,
        rk[far],
        open_pts,
    )


@dataclass(frozen=True)
class RevolutionBeams:
    """The beams of one revolution that have a valid return or none (``+inf``), in beam order,
    placed once for both the virtual scan and the traversability grid: ``t_ref`` s (the last
    beam's time), ``valid`` (N,) bool (a valid return), ``ranges`` (N,) m (``range_max`` where
    there is no return), ``tilt`` (N,) rad, ``ends`` (N, 3) m in base_link at each beam's own time,
    ``ends_ref`` and ``origins_ref`` (N, 3) m: the endpoints and the laser origins in base_link at
    ``t_ref`` (per-beam deskew by odometry; the base taken as level, z above its floor plane)."""

    t_ref: float
    valid: np.ndarray
    ranges: np.ndarray
    tilt: np.ndarray
    ends: np.ndarray
    ends_ref: np.ndarray
    origins_ref: np.ndarray

    def rays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(origins (N, 3), ends (N, 3), hit (N,) bool)`` at ``t_ref``, for the traversability
        grid: a ray without a return ends at ``range_max`` along it (``hit`` False)."""
        return self.origins_ref, self.ends_ref, self.valid


def revolution_beams(
    ranges: np.ndarray,
    t0: float,
    angle_min: float,
    angle_increment: float,
    time_increment: float,
    range_min: float,
    range_max: float,
    tilt_at,
    odom_t: np.ndarray,
    odom_xyyaw: np.ndarray,
    motor_offset: tuple[float, float, float],
    laser_offset: float,
) -> RevolutionBeams:
    """Every beam of one revolution with a valid return or none, in 3D (:class:`RevolutionBeams`).

    Arguments as :func:`virtual_scan`. Too close and invalid beams are left out.
    """
    r = np.asarray(ranges, np.float64)
    n = r.size
    valid = np.isfinite(r) & (r >= range_min) & (r <= range_max)
    keep = valid | np.isposinf(r)
    t_ref = t0 + (n - 1) * time_increment
    i = np.nonzero(keep)[0]
    t = t0 + i * time_increment
    a = angle_min + i * angle_increment
    phi = np.asarray(tilt_at(t), np.float64) if len(i) else np.zeros(0)
    rr = np.where(valid[i], r[i], range_max)
    ex, ey, ez = _beam_in_base(rr, a, phi, laser_offset, motor_offset)
    ox, oy, oz = _beam_in_base(np.zeros_like(rr), a, phi, laser_offset, motor_offset)
    bx, by = _deskew(np.r_[ex, ox], np.r_[ey, oy], np.r_[t, t], t_ref, odom_t, odom_xyyaw)
    m = len(i)
    return RevolutionBeams(
        t_ref,
        valid[i],
        rr,
        phi,
        np.column_stack([ex, ey, ez]),
        np.column_stack([bx[:m], by[:m], ez]),
        np.column_stack([bx[m:], by[m:], oz]),
    )


def _beam_in_base(
    rng: np.ndarray,
    bearing: np.ndarray,
    tilt: np.ndarray,
    laser_offset: float,
    motor_offset: tuple[float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z) in base_link, m, of beams of range ``rng`` (N,) m at ``bearing`` (N,) rad in the
    laser's plane, the mount tilted by ``tilt`` (N,) rad about the motor axis; the laser sits
    ``laser_offset`` m above the axis, the motor at ``motor_offset`` in base_link."""
    x, y, z = tilted_beam_in_motor(rng, bearing, np.cos(tilt), np.sin(tilt), laser_offset)
    return x + motor_offset[0], y + motor_offset[1], z + motor_offset[2]


def _deskew(
    px: np.ndarray,
    py: np.ndarray,
    t: np.ndarray,
    t_ref: float,
    odom_t: np.ndarray,
    odom_xyyaw: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Points (x, y) in the base frame at their beam times t -> the base frame at t_ref (odom)."""
    if len(odom_t) >= 2:
        poses = interpolate_planar(odom_t, odom_xyyaw, np.append(t, t_ref))
    else:
        poses = np.repeat(np.asarray(odom_xyyaw, float).reshape(1, 3), len(t) + 1, axis=0)
    ref = poses[-1]
    pi = poses[:-1]
    ci, si = np.cos(pi[:, 2]), np.sin(pi[:, 2])
    wx = pi[:, 0] + ci * px - si * py
    wy = pi[:, 1] + si * px + ci * py
    cr, sr = math.cos(ref[2]), math.sin(ref[2])
    dx, dy = wx - ref[0], wy - ref[1]
    return cr * dx + sr * dy, -sr * dx + cr * dy
