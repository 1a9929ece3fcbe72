"""RPLidar A2 on the nodding mount: every beam cast at its own time, pose and tilt.

Geometry of beam i (REP-103, counter-clockwise bearing ``a_i`` in the laser plane)::

    T_world_laser(t_i) = T_world_base(t_i) @ T_base_motor @ R_y(phi(t_i)) @ T_z(d)
    ray = T_world_laser(t_i) applied to origin and direction (cos a_i, sin a_i, 0)

The robot's own body (a cylinder of ``body_radius`` up to ``body_height``) is in the way of beams
that point down at steep tilts; those returns are real and the offline side must remove them.
"""

from __future__ import annotations

import numpy as np

from muqi_graph.hardware.settings import LidarConfig, TiltConfig
from muqi_graph.sim.world import World


def laser_rays_in_base(
    bearings: np.ndarray, tilts: np.ndarray, tilt: TiltConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and unit directions in base_link, (N, 3) each.

    Args:
        bearings: (N,) beam angle in the laser plane, rad.
        tilts: (N,) tilt angle phi at each beam's time, rad.
        tilt: mount extrinsics (motor offset in base_link, laser offset d along motor Z).
    """
    c, s = np.cos(tilts), np.sin(tilts)
    d = tilt.laser_offset
    mx, my, mz = tilt.motor_offset
    # R_y(phi) @ (0, 0, d) = (d sin phi, 0, d cos phi)
    origins = np.stack([mx + d * s, np.full_like(s, my), mz + d * c], axis=1)
    cb, sb = np.cos(bearings), np.sin(bearings)
    # R_y(phi) @ (cos a, sin a, 0) = (c cos a, sin a, -s cos a)
    dirs = np.stack([c * cb, sb, -s * cb], axis=1)
    return origins, dirs


def body_hit_distance(
    origins: np.ndarray, dirs: np.ndarray, radius: float, height: float
) -> np.ndarray:
    """Distance (m) along each ray to the body cylinder; inf if missed.

    The body is {x^2 + y^2 <= R^2, 0 <= z <= H}. Rays start outside the body (above its top).
    Both the top disc and the side are tested.
    """
    n = origins.shape[0]
    best = np.full(n, np.inf)
    if height <= 0:
        return best
    ox, oy, oz = origins.T
    dx, dy, dz = dirs.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_top = (height - oz) / dz
        px, py = ox + t_top * dx, oy + t_top * dy
        top_ok = (t_top > 0) & (px * px + py * py <= radius * radius)
        best = np.where(top_ok, t_top, best)
        a = dx * dx + dy * dy
        b = 2 * (ox * dx + oy * dy)
        cc = ox * ox + oy * oy - radius * radius
        disc = b * b - 4 * a * cc
        root = np.sqrt(np.maximum(disc, 0.0))
        t_side = (-b - root) / (2 * a)
        z_side = oz + t_side * dz
        side_ok = (disc >= 0) & (a > 1e-12) & (t_side > 0) & (z_side >= 0) & (z_side <= height)
    return np.where(side_ok & (t_side < best), t_side, best)


class BeamTable:
    """The beams of one revolution in base_link for every whole tilt step, computed once.

    A stepper's tilt is always ``k * step`` (k an integer), so the rays in base_link and the
    distances to the robot's body of a revolution only take ``(number of steps) x (beams)``
    values: :meth:`lookup` gathers them instead of recomputing them for every scan. Every entry
    is what :func:`laser_rays_in_base` and :func:`body_hit_distance` give for that beam (the same
    element-wise operations), so a scan is bit for bit what the direct computation gives; a tilt
    that is not on the table (a faulty mount) makes :meth:`lookup` return None.

    Args:
        bearings: (B,) beam angles in the laser plane, rad.
        tilt: the mount (extrinsics, step size and limits).
        body_radius, body_height: the body cylinder (m); ``body_height <= 0``: no body.
    """

    def __init__(
        self, bearings: np.ndarray, tilt: TiltConfig, body_radius: float, body_height: float
    ) -> None:
        step = np.deg2rad(tilt.step_deg)
        k_min = int(np.floor(tilt.min_deg / tilt.step_deg)) - 1
        k_max = int(np.ceil(tilt.max_deg / tilt.step_deg)) + 1
        k = np.arange(k_min, k_max + 1, dtype=np.int64)
        self.step = step
        self.k_min = k_min
        self.angles = k * step  # as NoddingTilt computes them: (whole steps) * step
        n_tilt, n_beam = len(k), len(bearings)
        o, d = laser_rays_in_base(np.tile(bearings, n_tilt), np.repeat(self.angles, n_beam), tilt)
        self.origins = o.reshape(n_tilt, n_beam, 3)
        self.dirs = d.reshape(n_tilt, n_beam, 3)
        self.body = body_hit_distance(o, d, body_radius, body_height).reshape(n_tilt, n_beam)
        self._beam = np.arange(n_beam)

    def lookup(self, tilts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(origins (B, 3), directions (B, 3) in base_link, body distances (B,) m) of one
        revolution whose beam i has tilt ``tilts[i]`` (rad); None unless every tilt is a whole
        step on the table."""
        tilts = np.ascontiguousarray(tilts, dtype=np.float64)
        if tilts.shape != self._beam.shape or not np.isfinite(tilts).all():
            return None
        j = np.rint(tilts / self.step).astype(np.int64) - self.k_min
        if j.min() < 0 or j.max() >= len(self.angles):
            return None
        # bit for bit (a -0.0 is not 0.0 here: its sine's sign would differ)
        if not np.array_equal(self.angles[j].view(np.int64), tilts.view(np.int64)):
            return None
        b = self._beam
        return self.origins[j, b], self.dirs[j, b], self.body[j, b]


class RPLidarSim:
    """Turns beam geometry into LaserScan ranges with the A2's noise, limits and dropouts.

    Args:
        config: lidar settings; rng: the simulation's random generator.
    """

    def __init__(self, config: LidarConfig, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        n = config.beams_per_turn
        self.angle_increment = 2.0 * np.pi / n
        self.angle_min = -np.pi
        self.bearings = self.angle_min + self.angle_increment * np.arange(n)

    def measure(
        self,
        world: World,
        origins_w: np.ndarray,
        dirs_w: np.ndarray,
        body_distance: np.ndarray | None = None,
    ) -> np.ndarray:
        """Ranges (N,) float32 for rays in the world frame; +inf no return, -inf too close.

        Args:
            world: what the beams hit.
            origins_w: (N, 3) ray origins, world frame, m.
            dirs_w: (N, 3) unit ray directions, world frame.
            body_distance: (N,) distance to the robot's own body along each ray, or None.
        """
        cfg = self.config
        dist, normals = world.cast(origins_w, dirs_w)
        cos_inc = np.abs(np.einsum("ij,ij->i", normals, dirs_w))
        if body_distance is not None:
            on_body = body_distance < dist
            if on_body.any():
                dist = np.where(on_body, body_distance, dist)
                cos_inc[on_body] = 1.0
        n = dist.shape[0]
        # draw every random number for every beam, so the stream does not depend on the hits
        noise = self.rng.standard_normal(n)
        u_graze = self.rng.random(n)
        u_drop = self.rng.random(n)
        finite = np.isfinite(dist)
        sigma = np.where(
            dist <= cfg.range_noise_knee, cfg.range_noise_near, cfg.range_noise_far
        ) * np.where(finite, dist, 0.0)
        ranges = np.where(finite, dist + sigma * noise, np.inf)
        if cfg.grazing_cos > 0:
            p_graze = cfg.grazing_dropout * np.clip(1.0 - cos_inc / cfg.grazing_cos, 0.0, 1.0)
        else:
            p_graze = np.zeros(n)
        lost = (u_graze < p_graze) | (u_drop < cfg.random_dropout)
        ranges[lost | (ranges > cfg.range_max)] = np.inf
        ranges[ranges < cfg.range_min] = -np.inf
        return ranges.astype(np.float32)
