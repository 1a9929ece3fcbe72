"""The ground robot's roll/pitch prior, only as strong as the terrain allows.

A ground robot on a level, planar floor is level: the pose graph holds every pose's roll and
pitch near zero (``GraphConfig.ground_prior_sigma_deg``). On a ramp, a graded or rubble floor,
that prior fights the truth. So each sweep gets its own prior:

* **gravity** where the bag's IMU has an accelerometer (``gravity_up``: the mean specific force
  over the sweep, in base_link, is "up" for a base that moves slowly): the prior holds the base's
  up axis along that direction with ``GraphConfig.gravity_sigma_deg``;
* else **the floor under the robot** (:func:`floor_plane`): a plane fitted to the deskewed
  sweep's points below the base (base_link at the sweep's reference time; z up, the floor near
  z = 0). Its normal gives the base's roll and pitch relative to the local floor; with the
  trajectory estimate's attitude it gives the floor's slope in the odometry frame. The terrain
  tilt ``tau`` is the larger of the two. A level (``tau <= floor_level_tolerance_deg``) and
  planar (residual RMS <= ``floor_rough_tolerance_m``) floor keeps the configured sigma; a sloped
  one widens it to ``hypot(sigma, tau)`` (the base may be tilted by as much as the floor is), a
  rough one (RMS above the tolerance) further by ``atan(rms / FOOTPRINT_HALF_M)`` (as much as the
  wheels' footprint rocks on that roughness). A sweep that sees no floor under the robot gets no
  prior, nor does one on a ramp: a floor sloped more than ``floor_slope_free_deg`` in the
  odometry frame. There "level" is simply false, and any level prior, however wide, pulls the
  climb flatter (measured on the ``ramp`` world, 8 deg: with ``hypot(sigma, tau)`` the optimised
  ramp came out 6.1-6.5 deg and the upper level 41 cm low). Below that slope the widened prior
  stays: the estimate's own drift tilts level floors by up to 2.6 deg (mine, 900 s), and there
  the prior is what holds it.

Angles: rad unless named ``_deg``. Frames: base_link of each sweep, odometry frame (REP-105).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from muqi_graph.backend.settings import GraphConfig

FLOOR_MIN_RADIUS_M = 0.4  # m: closer points are the robot's own body and mount
FLOOR_MAX_RADIUS_M = 2.0  # m, horizontal distance from base_link: "under the robot"
FLOOR_BAND_M = (-0.35, 0.2)  # m, base_link z of the floor candidates
FLOOR_MAX_TILT_DEG = 30.0  # a plane tilted more than this from base_link's z is no floor
FLOOR_INLIER_M = 0.03  # m, RANSAC inlier distance
FLOOR_ROUGH_BAND_M = 0.15  # m: the floor's roughness is measured on the candidates this close
FLOOR_MIN_POINTS = 150  # inliers of an accepted floor
FLOOR_MIN_SECTORS = 3  # of 4 quadrants around the base holding inliers (a plane, not a strip)
RANSAC_ITERATIONS = 64
FOOTPRINT_HALF_M = 0.12  # m, half the Kobuki's wheel separation: how far roughness tilts it


@dataclass(frozen=True)
class FloorPlane:
    """The floor under the robot in one sweep.

    ``normal``: (3,) unit, up (z > 0), base_link. ``roll``, ``pitch``: of the base relative to
    the floor, rad (ZYX convention: ``normal = R^T e_z`` for ``R = R_y(pitch) R_x(roll)``).
    ``offset``: the plane's height below base_link along the normal, m (``n . p + offset = 0``).
    ``rms``: the floor's roughness, m: the robust (median absolute) standard deviation of the
    candidates' distances to the plane within ``FLOOR_ROUGH_BAND_M``. ``inliers``: the points
    within ``FLOOR_INLIER_M`` of it."""

    normal: np.ndarray
    roll: float
    pitch: float
    offset: float
    rms: float
    inliers: int

    @property
    def tilt(self) -> float:
        """Angle between the floor's normal and base_link's z, rad."""
        return float(np.arccos(np.clip(self.normal[2], -1.0, 1.0)))


def roll_pitch_of_normal(normal: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) rad of a base whose floor's up normal (3,) in base_link is ``normal``."""
    n = np.asarray(normal, dtype=float) / np.linalg.norm(normal)
    return float(np.arctan2(n[1], n[2])), float(np.arctan2(-n[0], np.hypot(n[1], n[2])))


def _fit(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(up normal (3,), offset) of the least-squares plane of (N, 3) points."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[2] if vt[2, 2] >= 0 else -vt[2]
    return n, float(-n @ c)


def floor_plane(points: np.ndarray, seed: int = 0) -> FloorPlane | None:
    """The floor under the robot from a sweep's points (N, 3), base_link, m; None when there is
    none (fewer than ``FLOOR_MIN_POINTS`` inliers, or not around the base).

    Candidates: within ``FLOOR_MIN_RADIUS_M``..``FLOOR_MAX_RADIUS_M`` horizontally and in the
    height band ``FLOOR_BAND_M``. RANSAC (``RANSAC_ITERATIONS`` planes of 3 points, ``seed``)
    keeps the plane tilted at most ``FLOOR_MAX_TILT_DEG`` with the most inliers (within
    ``FLOOR_INLIER_M``), preferring the lower of two planes with as many (the floor is the
    lowest surface there); a least-squares fit to them refines it."""
    p = np.asarray(points, dtype=float)
    p = p[np.isfinite(p).all(axis=1)]
    r = np.hypot(p[:, 0], p[:, 1])
    p = p[
        (r >= FLOOR_MIN_RADIUS_M)
        & (r <= FLOOR_MAX_RADIUS_M)
        & (p[:, 2] >= FLOOR_BAND_M[0])
        & (p[:, 2] <= FLOOR_BAND_M[1])
    ]
    if len(p) < FLOOR_MIN_POINTS:
        return None
    rng = np.random.default_rng(seed)
    cos_max = np.cos(np.radians(FLOOR_MAX_TILT_DEG))
    best: tuple[int, float] = (0, np.inf)  # (inliers, -offset: the plane's height)
    best_mask = np.zeros(len(p), dtype=bool)
    for _ in range(RANSAC_ITERATIONS):
        a, b, c = p[rng.choice(len(p), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            continue
        n = n / norm if n[2] >= 0 else -n / norm
        if n[2] < cos_max:
            continue
        mask = np.abs((p - a) @ n) < FLOOR_INLIER_M
        count, height = int(mask.sum()), float(n @ a)
        if count > best[0] * 1.05 or (count >= best[0] * 0.95 and height < best[1] - 0.05):
            best, best_mask = (count, height), mask
    if best[0] < FLOOR_MIN_POINTS:
        return None
    n, d = _fit(p[best_mask])
    inl = np.abs(p @ n + d) < FLOOR_INLIER_M
    if inl.sum() < FLOOR_MIN_POINTS or n[2] < cos_max:
        return None
    q = p[inl]
    sectors = {(int(x >= 0), int(y >= 0)) for x, y in q[:, :2]}
    if len(sectors) < FLOOR_MIN_SECTORS:
        return None
    n, d = _fit(q)
    # roughness from every candidate near the plane, robustly (the inliers alone are cut at
    # FLOOR_INLIER_M and would make any floor look smooth)
    resid = p @ n + d
    near = np.abs(resid) < FLOOR_ROUGH_BAND_M
    rms = float(1.4826 * np.median(np.abs(resid[near])))
    roll, pitch = roll_pitch_of_normal(n)
    return FloorPlane(n, roll, pitch, d, rms, int(inl.sum()))


def gravity_up(
    t_sweeps: np.ndarray, t: np.ndarray, accel: np.ndarray, half_window_s: float
) -> np.ndarray:
    """(K, 3) unit "up" in base_link at each sweep time ``t_sweeps`` (K,) s: the mean
    accelerometer reading ``accel`` (M, 3) m/s^2 (specific force: +g up at rest) at times ``t``
    (M,) s within ``half_window_s`` of it; NaN rows where there is no reading."""
    out = np.full((len(t_sweeps), 3), np.nan)
    for k, tk in enumerate(np.asarray(t_sweeps, dtype=float)):
        lo, hi = np.searchsorted(t, [tk - half_window_s, tk + half_window_s])
        if hi > lo:
            g = np.asarray(accel[lo:hi], dtype=float).mean(axis=0)
            norm = float(np.linalg.norm(g))
            if norm > 1.0:  # m/s^2: a reading, not a zero-filled field
                out[k] = g / norm
    return out


def has_accelerometer(accel: np.ndarray | None) -> bool:
    """Whether an IMU's linear accelerations (M, 3) are measured (not all zero, REP-145's
    "not provided")."""
    return accel is not None and len(accel) > 0 and bool(np.any(np.abs(accel) > 1e-6))


@dataclass
class AttitudePriors:
    """Per-sweep attitude priors for the pose graph.

    ``up_body``: (K, 3) the direction in base_link that the prior holds along the odometry
    frame's +z (e_z for the floor's prior: "the base is level"; gravity's up for the IMU's).
    ``sigma``: (K,) rad, NaN where a sweep gets no prior. ``source``: "gravity", "floor" or
    "constant". ``floors``: the fitted floor of each sweep (None where none; empty unless
    "floor"). ``tilt``: (K,) terrain tilt tau, rad (NaN where unknown)."""

    up_body: np.ndarray
    sigma: np.ndarray
    source: str
    floors: list[FloorPlane | None]
    tilt: np.ndarray

    def priors(self) -> list[tuple[int, np.ndarray, float]]:
        """(sweep index, up in base_link (3,), sigma rad) of every sweep with a prior."""
        return [(k, self.up_body[k], float(s)) for k, s in enumerate(self.sigma) if np.isfinite(s)]

    def first_uneven(self, cfg: GraphConfig) -> bool:
        """Whether the first sweep (the graph's gauge) is not on a level, planar floor: its prior
        is gravity's, widened or none (the base may start tilted; its planar odometry's first
        pose is level all the same)."""
        if not len(self.sigma) or self.source in ("constant", "none"):
            return False
        if self.source == "gravity":
            return True
        return not self.sigma[0] <= np.radians(cfg.ground_prior_sigma_deg or 0.0) * (1 + 1e-9)

    def summary(self, cfg: GraphConfig) -> dict[str, object]:
        """Counts for metrics.json: sweeps with a floor, level / sloped / rough ones, no prior,
        and the median and largest prior sigma (deg)."""
        s = self.sigma[np.isfinite(self.sigma)]
        base = np.radians(cfg.ground_prior_sigma_deg or 0.0)
        out: dict[str, object] = {
            "source": self.source,
            "sweeps": int(len(self.sigma)),
            "without_prior": int(np.sum(~np.isfinite(self.sigma))),
            "weakened": int(np.sum(s > base * (1 + 1e-9))),
            "on_slope_without_prior": int(
                np.sum(
                    ~np.isfinite(self.sigma) & (self.tilt > np.radians(cfg.floor_slope_free_deg))
                )
            )
            if self.source == "floor"
            else 0,
            "sigma_deg_median": float(np.degrees(np.median(s))) if len(s) else None,
            "sigma_deg_max": float(np.degrees(s.max())) if len(s) else None,
        }
        if self.source == "floor":
            tilt = self.tilt[np.isfinite(self.tilt)]
            out["sweeps_with_floor"] = int(sum(f is not None for f in self.floors))
            out["terrain_tilt_deg_median"] = (
                float(np.degrees(np.median(tilt))) if len(tilt) else None
            )
            out["terrain_tilt_deg_max"] = float(np.degrees(tilt.max())) if len(tilt) else None
        return out


def floor_sigma(tilt: float, rms: float, cfg: GraphConfig) -> float:
    """Prior sigma (rad) on a floor tilted ``tilt`` rad with residual RMS ``rms`` m (module
    docstring); ``cfg.ground_prior_sigma_deg`` must be set."""
    base = float(np.radians(cfg.ground_prior_sigma_deg or 0.0))
    level = tilt <= np.radians(cfg.floor_level_tolerance_deg)
    if level and rms <= cfg.floor_rough_tolerance_m:
        return base
    rough = np.arctan(rms / FOOTPRINT_HALF_M) if rms > cfg.floor_rough_tolerance_m else 0.0
    return float(np.hypot(np.hypot(base, tilt), rough))


def attitude_priors(
    sweep_points: list[np.ndarray],
    attitudes: list[np.ndarray],
    cfg: GraphConfig,
    gravity: np.ndarray | None = None,
    floors: list[FloorPlane | None] | None = None,
) -> AttitudePriors:
    """Per-sweep roll/pitch priors (module docstring).

    ``sweep_points``: each sweep's points (N_k, 3), base_link at its reference time, m (only
    read for the floor's prior). ``attitudes``: (3, 3) rotation of each sweep's base_link in the
    odometry frame from the trajectory estimate (for the floor's slope there). ``gravity``:
    (K, 3) up in base_link from an accelerometer (:func:`gravity_up`), or None.
    ``cfg.ground_prior`` "constant" gives ``cfg.ground_prior_sigma_deg`` on every sweep (the
    earlier rule); ``cfg.ground_prior_sigma_deg`` None: no prior (but gravity's, where given).
    ``floors``: the sweeps' floor planes fitted before (an earlier result's ``floors``: they
    depend on the points only, not on ``attitudes``), in place of fitting them again."""
    k = len(attitudes)
    ez = np.tile([0.0, 0.0, 1.0], (k, 1))
    none = np.full(k, np.nan)
    if gravity is not None and np.isfinite(gravity).all(axis=1).any():
        ok = np.isfinite(gravity).all(axis=1)
        up = np.where(ok[:, None], gravity, ez)
        sigma = np.where(ok, np.radians(cfg.gravity_sigma_deg), np.nan)
        return AttitudePriors(up, sigma, "gravity", [], none.copy())
    if cfg.ground_prior_sigma_deg is None:
        return AttitudePriors(ez, none.copy(), "none", [], none.copy())
    if cfg.ground_prior == "constant":
        sigma = np.full(k, np.radians(cfg.ground_prior_sigma_deg))
        return AttitudePriors(ez, sigma, "constant", [], none.copy())
    if floors is None:
        floors = [floor_plane(pts, seed=i) for i, pts in enumerate(sweep_points)]
    sigma, tilt = none.copy(), none.copy()
    for i, (f, R) in enumerate(zip(floors, attitudes)):
        if f is None:
            continue
        n_odom = np.asarray(R, dtype=float) @ f.normal
        slope = float(np.arccos(np.clip(n_odom[2], -1.0, 1.0)))
        tilt[i] = max(f.tilt, slope)
        if slope > np.radians(cfg.floor_slope_free_deg):
            continue  # a ramp: "level" is no prior there, only a pull off the slope
        sigma[i] = floor_sigma(tilt[i], f.rms, cfg)
    return AttitudePriors(ez, sigma, "floor", floors, tilt)
