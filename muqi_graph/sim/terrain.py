"""The floor under the simulated base: where its wheels and casters rest, its z, roll and pitch,
and the steps and drop-offs that stop it.

Frames (REP-103/105): world, m, z up; ``base_link`` x forward, y left, z up, its origin on the
floor midway between the wheels. The body's orientation is ``R = R_z(yaw) R_y(pitch) R_x(roll)``
(ROS's fixed-axis roll-pitch-yaw), so a nose-up pitch is negative.

The Kobuki stands on four contacts (``sim.terrain``): the two wheels at (0, +-b) and the front and
back casters on the x axis. Their floor heights are found by vertical rays cast down from above
the base (one vectorised cast per query) at the contacts' horizontal footprint, that is
(x, y) + R_z(yaw) (cx, cy). Every height is the exact height of the hit triangle's plane at that
footprint, computed in float64 from the mesh's vertices (the ray caster's float32 distance is only
used to find the triangle), so a floor at z = 0 gives exactly z = 0, roll = pitch = 0.

The body's pose from the four heights (h_l, h_r, h_f, h_b), wheel track 2b, casters at x = a_f and
x = a_b (a_f > 0 > a_b)::

    pitch = atan((h_b - h_f) / (a_f - a_b))            rise per metre ahead s = -tan(pitch)
    roll  = atan((h_l - h_r) / (2 b) * cos(pitch))      the body's y axis lies in the floor plane
    z     = max((h_l + h_r) / 2, h_b - a_b s)           on the wheels, or on the casters in a dip

On a plane these are the plane's own slope and height exactly; where the casters' line passes
above the wheels (a dip, the foot of a ramp) the casters carry the body and the wheels hang in
their suspension.

A step or a drop-off is judged per contact from its height change between two control steps:
a leaky bucket ``riser = max(0, riser + dh - ds tan(max_slope))`` (ds: the contact's horizontal
travel) holds how much more it climbed than the steepest drivable slope allows; ``drop`` the same
for falls. Either above ``max_step`` (the Kobuki data sheet's 12 mm), no floor under a contact,
or a body tilted beyond ``max_slope_deg`` stops the base as a wall does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from muqi_graph.hardware.settings import RobotConfig
from muqi_graph.sim.settings import TerrainConfig
from muqi_graph.sim.world import World

LEFT, RIGHT, FRONT, BACK = 0, 1, 2, 3  # contact order


def contact_offsets(robot: RobotConfig, terrain: TerrainConfig) -> np.ndarray:
    """(4, 2) body-frame (x, y) of the contacts, m: left wheel, right wheel, front, back caster."""
    b = 0.5 * robot.wheel_separation
    return np.array(
        [[0.0, b], [0.0, -b], [terrain.caster_front_x, 0.0], [terrain.caster_back_x, 0.0]]
    )


def triangle_plane(world: World, tid: int) -> tuple[float, float, float, float, float] | None:
    """(v0x, v0y, v0z m, dz/dx, dz/dy) of triangle ``tid``'s plane in float64 from the mesh's
    vertices; None where the triangle is vertical."""
    v0, v1, v2 = (world.vertices[i] for i in world.triangles[tid])
    ax, ay, az = (float(v) for v in v1 - v0)
    bx, by, bz = (float(v) for v in v2 - v0)
    nx, ny, nz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    if abs(nz) > 1e-9 * math.sqrt(nx * nx + ny * ny + nz * nz):
        return (float(v0[0]), float(v0[1]), float(v0[2]), -nx / nz, -ny / nz)
    return None


def plane_height(plane: tuple[float, float, float, float, float], x: float, y: float) -> float:
    """Height (m) of ``plane`` (:func:`triangle_plane`) at (x, y)."""
    x0, y0, z0, gx, gy = plane
    # + 0.0: a -0.0 becomes 0.0 (a level floor's z must be the flat model's, sign too)
    return z0 + (gx * (x - x0) + gy * (y - y0)) + 0.0


def floor_heights(world: World, xy: np.ndarray, z_top: float) -> np.ndarray:
    """Exact floor heights (N,) m under the points ``xy`` (N, 2), world frame.

    A ray is cast straight down from ``z_top`` (m) at each point; the height is that of the plane
    of the triangle it hits at (x, y) (:func:`plane_height`; the ray's float32 distance where the
    triangle is vertical). ``-inf`` where nothing is below.
    """
    n = xy.shape[0]
    t_hit, ids = world.cast_hits(
        np.column_stack([xy, np.full(n, float(z_top))]), np.tile([0.0, 0.0, -1.0], (n, 1))
    )
    z = np.full(n, -np.inf)
    for k in np.nonzero(np.isfinite(t_hit))[0]:
        plane = triangle_plane(world, int(ids[k]))
        x, y = float(xy[k, 0]), float(xy[k, 1])
        z[k] = float(z_top) - t_hit[k] if plane is None else plane_height(plane, x, y)
    return z


def rotation_rpy(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations R_z(yaw) R_y(pitch) R_x(roll) of (N,) angles, rad.

    Written element by element so that with roll = pitch = 0 every entry is exactly that of
    R_z(yaw) (no summation whose order could change a last bit).
    """
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty((len(yaw), 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def base_to_world(
    pose: np.ndarray, o_b: np.ndarray, d_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and directions (N, 3) each from base_link into the world.

    Args:
        pose: (N, 6) body poses (x, y, yaw, z, roll, pitch), world frame, m and rad.
        o_b: (N, 3) origins in base_link, m.
        d_b: (N, 3) unit directions in base_link.

    With roll = pitch = 0 the result is bit for bit the planar transform
    (x + c o_x - s o_y, y + s o_x + c o_y, z + o_z).
    """
    if not pose[:, 4:6].any():  # level: the same products and sums without the zero terms
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        o_w = np.empty_like(o_b)
        d_w = np.empty_like(d_b)
        o_w[:, 0] = pose[:, 0] + c * o_b[:, 0] - s * o_b[:, 1]
        o_w[:, 1] = pose[:, 1] + s * o_b[:, 0] + c * o_b[:, 1]
        o_w[:, 2] = pose[:, 3] + o_b[:, 2]
        d_w[:, 0] = c * d_b[:, 0] - s * d_b[:, 1]
        d_w[:, 1] = s * d_b[:, 0] + c * d_b[:, 1]
        d_w[:, 2] = d_b[:, 2]
        return o_w, d_w
    R = rotation_rpy(pose[:, 2], pose[:, 5], pose[:, 4])
    o_w = np.empty_like(o_b)
    d_w = np.empty_like(d_b)
    for i in range(3):
        o_w[:, i] = pose[:, i if i < 2 else 3] + R[:, i, 0] * o_b[:, 0]
        o_w[:, i] += R[:, i, 1] * o_b[:, 1]
        o_w[:, i] += R[:, i, 2] * o_b[:, 2]
        d_w[:, i] = R[:, i, 0] * d_b[:, 0] + R[:, i, 1] * d_b[:, 1]
        d_w[:, i] += R[:, i, 2] * d_b[:, 2]
    return o_w, d_w


def tilt_frame(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) the smallest rotation taking world z onto the body's z axis (exactly I when level).

    The collision fan is cast in the body's plane with it: world-fixed azimuths tilted with the
    body, so that on a level floor the fan is exactly today's horizontal one.
    """
    if roll == 0.0 and pitch == 0.0:
        return np.eye(3)
    R = rotation_rpy(np.array([yaw]), np.array([pitch]), np.array([roll]))[0]
    n = R[:, 2]
    kx, ky = -n[1], n[0]  # k = e_z x n
    K = np.array([[0.0, 0.0, ky], [0.0, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + K + (K @ K) / (1.0 + n[2])


def fan_clearance(
    world: World,
    position: tuple[float, float, float],
    tilt: np.ndarray,
    heights: np.ndarray,
    n_rays: int = 24,
) -> float:
    """Shortest distance (m) from the body's vertical axis to the world along a fan of rays.

    ``n_rays`` rays at each of ``heights`` (m above base_link, along the body's z axis), in the
    body's plane: world directions ``tilt @ (cos a, sin a, 0)``. With ``tilt = I`` this is exactly
    :meth:`World.horizontal_clearance` at ``z = position[2]``.

    Args:
        world: what the fan hits.
        position: (x, y, z) of base_link, world frame, m.
        tilt: (3, 3) from :func:`tilt_frame`.
        heights: (H,) m.
        n_rays: rays per height.
    """
    x, y, z = position
    angles = np.arange(n_rays) * (2.0 * np.pi / n_rays)
    ca, sa = np.cos(angles), np.sin(angles)
    dirs = np.stack(
        [
            tilt[0, 0] * ca + tilt[0, 1] * sa,
            tilt[1, 0] * ca + tilt[1, 1] * sa,
            tilt[2, 0] * ca + tilt[2, 1] * sa,
        ],
        axis=1,
    )
    h = np.asarray(heights, dtype=np.float64)
    origins = np.repeat(
        np.stack([x + tilt[0, 2] * h, y + tilt[1, 2] * h, z + tilt[2, 2] * h], axis=1),
        n_rays,
        axis=0,
    )
    dist, _ = world.cast(origins, np.tile(dirs, (len(h), 1)))
    return float(dist.min())


@dataclass(frozen=True)
class Stance:
    """The base resting on the floor at one planar pose.

    Attributes:
        z: height of base_link, world frame, m. roll, pitch: rad (R_z R_y R_x; nose-up < 0).
        heights: the 4 floor heights under the contacts (left, right, front, back), m.
        contacts: the 4 contacts' footprints (x, y), world frame, m.
        riser, drop: the 4 leaky buckets of the contacts (module docstring), m.
        cause: why the base cannot stand here ("step", "drop-off", "slope"), or None.
    """

    z: float
    roll: float
    pitch: float
    heights: tuple[float, ...]
    contacts: list[tuple[float, float]]
    riser: tuple[float, ...]
    drop: tuple[float, ...]
    cause: str | None = None


class Terrain:
    """Stances of the base on a world's floor (the module docstring has the model).

    Scalar work on the four contacts is done with ``math`` (numpy's per-call overhead would be
    most of a control step's cost); each hit triangle's plane is computed once and cached.

    Args:
        world: the floor. robot: the wheel track. config: ``sim.terrain``.
    """

    def __init__(self, world: World, robot: RobotConfig, config: TerrainConfig) -> None:
        self.world = world
        self.config = config
        self.offsets = contact_offsets(robot, config)
        self._offsets = [(float(a), float(b)) for a, b in self.offsets]
        self._b = 0.5 * robot.wheel_separation
        self._span = config.caster_front_x - config.caster_back_x
        self._tan_slope = math.tan(math.radians(config.max_slope_deg))
        self._cos_tilt = math.cos(math.radians(config.max_slope_deg))
        self._planes: dict[int, tuple[float, float, float, float, float] | None] = {}
        self._rays = np.zeros((4, 6), dtype=np.float32)
        self._rays[:, 5] = -1.0
        # open3d's view of the same memory: filling _rays fills the tensor the scene casts
        self._rays_t = world._o3d.core.Tensor.from_numpy(self._rays)
        self._caps = getattr(world, "cap_mask", None)

    def footprints(self, x: float, y: float, yaw: float) -> list[tuple[float, float]]:
        """World (x, y) of the 4 contacts of a base at planar pose (x, y, yaw), m."""
        c, s = math.cos(yaw), math.sin(yaw)
        return [(x + c * a - s * b, y + s * a + c * b) for a, b in self._offsets]

    def _plane(self, tid: int) -> tuple[float, float, float, float, float] | None:
        """(v0x, v0y, v0z, dz/dx, dz/dy) of triangle ``tid``; None when vertical or an end cap."""
        if tid in self._planes:
            return self._planes[tid]
        capped = self._caps is not None and self._caps[tid]
        plane = None if capped else triangle_plane(self.world, tid)
        self._planes[tid] = plane
        return plane

    def heights(self, p: list[tuple[float, float]], z_top: float) -> list[float]:
        """Floor heights (4) m under the 4 footprints ``p`` (x, y), sought down from ``z_top`` m:
        as :func:`floor_heights` (``-inf``: none, or an end cap)."""
        rays = self._rays
        rays[:, :2] = p
        rays[:, 2] = z_top
        out = self.world._scene.cast_rays(self._rays_t)
        t_hit = out["t_hit"].numpy().tolist()
        ids = out["primitive_ids"].numpy().tolist()
        h = []
        for i in range(4):
            if not math.isfinite(t_hit[i]):
                h.append(-math.inf)
                continue
            plane = self._plane(int(ids[i]))
            if plane is None:
                if self._caps is not None and self._caps[int(ids[i])]:
                    h.append(-math.inf)
                else:
                    h.append(float(z_top) - t_hit[i])
                continue
            h.append(plane_height(plane, p[i][0], p[i][1]))
        return h

    def pose_from_heights(self, h: list[float]) -> tuple[float, float, float]:
        """(z m, roll rad, pitch rad) of the body on contact heights (4) (module docstring)."""
        hl, hr, hf, hb = h
        pitch = math.atan((hb - hf) / self._span)
        slope = (hf - hb) / self._span  # rise per metre ahead
        roll = math.atan((hl - hr) / (2.0 * self._b) * math.cos(pitch))
        z_wheels = 0.5 * hl + 0.5 * hr
        z_casters = hb + slope * (0.0 - self.config.caster_back_x)
        return max(z_wheels, z_casters), roll, pitch

    def stance(self, x: float, y: float, yaw: float, z_ref: float) -> Stance:
        """The base at (x, y, yaw) without history (start, kidnap); ``z_ref``: a height near the
        floor there (m), the rays start ``probe_height`` above it."""
        p = self.footprints(x, y, yaw)
        h = self.heights(p, z_ref + self.config.probe_height)
        zero = (0.0,) * 4
        if not all(math.isfinite(v) for v in h):
            return Stance(z_ref, 0.0, 0.0, tuple(h), p, zero, zero, "drop-off")
        z, roll, pitch = self.pose_from_heights(h)
        return Stance(z, roll, pitch, tuple(h), p, zero, zero)

    def advance(self, prev: Stance, x: float, y: float, yaw: float) -> Stance:
        """The stance after moving from ``prev`` to (x, y, yaw); ``cause`` says if it cannot."""
        p = self.footprints(x, y, yaw)
        h = self.heights(p, prev.z + self.config.probe_height)
        if not all(math.isfinite(v) for v in h):
            return Stance(
                prev.z, prev.roll, prev.pitch, tuple(h), p, prev.riser, prev.drop, "drop-off"
            )
        riser, drop = [], []
        q = prev.contacts
        for i in range(4):
            ds = math.hypot(p[i][0] - q[i][0], p[i][1] - q[i][1])
            dh = h[i] - prev.heights[i]
            allow = ds * self._tan_slope
            riser.append(max(0.0, prev.riser[i] + dh - allow))
            drop.append(max(0.0, prev.drop[i] - dh - allow))
        z, roll, pitch = self.pose_from_heights(h)
        cause = None
        step = self.config.max_step
        if max(riser) > step:
            cause = "step"
        elif max(drop) > step:
            cause = "drop-off"
        elif math.cos(roll) * math.cos(pitch) < self._cos_tilt:  # the body z axis' tilt
            cause = "slope"
        return Stance(z, roll, pitch, tuple(h), p, tuple(riser), tuple(drop), cause)
