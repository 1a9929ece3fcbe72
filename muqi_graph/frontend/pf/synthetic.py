"""A synthetic 2D world for tests and benches: a polygon room with an inner block, scans ray-cast
analytically against its walls (+ Gaussian range noise), and odometry that drifts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from muqi_graph.io.carmen import FLASER_MAX_RANGE, LaserScans

# outer room: 12 x 8 m with a notch; inner block 4 x 2 m in the middle (counter-clockwise)
ROOM = np.array([[0, 0], [12, 0], [12, 5], [10, 5], [10, 8], [0, 8]], float)
BLOCK = np.array([[4, 3], [8, 3], [8, 5], [4, 5]], float)


def wall_segments() -> np.ndarray:
    """Walls of the room and the block as segments (S, 4): (x0, y0, x1, y1), m."""
    segs = []
    for poly in (ROOM, BLOCK):
        for i in range(len(poly)):
            segs.append([*poly[i], *poly[(i + 1) % len(poly)]])
    return np.array(segs)


def raycast(pose: np.ndarray, angles: np.ndarray, segs: np.ndarray, max_range: float) -> np.ndarray:
    """Exact ranges from pose (x, y, theta) along the beam angles (laser frame) to the walls."""
    ox, oy, th = pose
    d = np.stack([np.cos(th + angles), np.sin(th + angles)], 1)  # (B, 2)
    a = segs[:, :2]
    e = segs[:, 2:] - a  # (S, 2)
    # solve o + t d = a + u e
    den = d[:, None, 0] * e[None, :, 1] - d[:, None, 1] * e[None, :, 0]  # (B, S)
    ax = a[None, :, 0] - ox
    ay = a[None, :, 1] - oy
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * e[None, :, 1] - ay * e[None, :, 0]) / den
        u = (ax * d[:, None, 1] - ay * d[:, None, 0]) / den
    ok = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0) & (u <= 1)
    t = np.where(ok, t, np.inf)
    r = t.min(axis=1)
    return np.where(r < max_range, r, FLASER_MAX_RANGE)


def point_wall_distance(p: np.ndarray, segs: np.ndarray | None = None) -> np.ndarray:
    """Distance of points (N, 2) to the nearest wall segment."""
    segs = wall_segments() if segs is None else segs
    a = segs[None, :, :2]
    e = segs[None, :, 2:] - segs[None, :, :2]
    q = p[:, None, :] - a
    u = np.clip((q * e).sum(-1) / (e * e).sum(-1), 0, 1)
    return np.linalg.norm(q - u[..., None] * e, axis=-1).min(axis=1)


@dataclass
class SyntheticRun:
    """Scans with drifting odometry (:func:`make_run`) and the true poses they were cast from."""

    scans: LaserScans
    truth: np.ndarray  # (N, 3)


def _route() -> list[tuple[float, float]]:
    return [(2.0, 1.5), (10.0, 1.5), (10.0, 6.5), (2.0, 6.5), (2.0, 1.5), (6.0, 1.5)]


def make_run(
    seed: int = 0,
    step: float = 0.15,
    range_noise: float = 0.01,
    n_beams: int = 361,
    odom_scale_error: float = 0.02,
    odom_heading_drift: float = 0.004,
    odom_noise: float = 0.003,
    max_range: float = 30.0,
    dt: float = 0.2,
) -> SyntheticRun:
    """Drive the route (one loop around the block) in steps of ``step`` m (turning in place at the
    corners, <= 0.35 rad per scan); odometry integrates the true increments with a scale error,
    a heading drift per scan (rad) and noise."""
    rng = np.random.default_rng(seed)
    segs = wall_segments()
    route = _route()
    poses = [np.array([route[0][0], route[0][1], 0.0])]
    for wx, wy in route[1:]:
        while True:
            x, y, th = poses[-1]
            dx, dy = wx - x, wy - y
            dist = math.hypot(dx, dy)
            if dist < 1e-6:
                break
            want = math.atan2(dy, dx)
            dth = math.atan2(math.sin(want - th), math.cos(want - th))
            if abs(dth) > 1e-6:
                s = float(np.clip(dth, -0.35, 0.35))
                poses.append(np.array([x, y, th + s]))
                continue
            s = min(step, dist)
            poses.append(np.array([x + s * math.cos(th), y + s * math.sin(th), th]))
    truth = np.array(poses)
    n = len(truth)
    # odometry: integrate the true increments (rot1, trans, rot2) with errors
    odom = np.empty_like(truth)
    odom[0] = truth[0]
    for i in range(1, n):
        a, b = truth[i - 1], truth[i]
        c, s = math.cos(a[2]), math.sin(a[2])
        lx = c * (b[0] - a[0]) + s * (b[1] - a[1])
        ly = -s * (b[0] - a[0]) + c * (b[1] - a[1])
        dth = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        lx = lx * (1 + odom_scale_error) + rng.normal(0, odom_noise)
        ly = ly + rng.normal(0, odom_noise)
        dth = dth * (1 + odom_scale_error) + odom_heading_drift + rng.normal(0, odom_noise)
        o = odom[i - 1]
        c, s = math.cos(o[2]), math.sin(o[2])
        odom[i] = [o[0] + c * lx - s * ly, o[1] + s * lx + c * ly, o[2] + dth]
    angles = -math.pi / 2 + math.pi / (n_beams - 1) * np.arange(n_beams)
    ranges = np.empty((n, n_beams), np.float32)
    for i in range(n):
        r = raycast(truth[i], angles, segs, max_range)
        hit = r < FLASER_MAX_RANGE
        r[hit] += rng.normal(0, range_noise, hit.sum())
        ranges[i] = r
    t = 1000.0 + dt * np.arange(n)
    scans = LaserScans(
        t=t,
        logger_t=t - t[0],
        ranges=ranges,
        start_angle=np.full(n, -math.pi / 2),
        resolution=np.full(n, math.pi / (n_beams - 1)),
        max_range=np.full(n, FLASER_MAX_RANGE),
        laser_pose=odom.copy(),
        odom_pose=odom,
        line=np.arange(1, n + 1),
        kind=["FLASER"] * n,
    )
    return SyntheticRun(scans, truth)


def write_clf(path, scans: LaserScans) -> None:
    """Write scans as FLASER lines of a CARMEN log."""
    with open(path, "w", encoding="ascii") as f:
        f.write("# synthetic log\n")
        for i in range(len(scans)):
            r = " ".join(f"{v:.3f}" for v in scans.ranges[i])
            lp = " ".join(f"{v:.6f}" for v in scans.laser_pose[i])
            op = " ".join(f"{v:.6f}" for v in scans.odom_pose[i])
            f.write(
                f"FLASER {scans.n_beams} {r} {lp} {op} {scans.t[i]:.6f} "
                f"synth {scans.logger_t[i]:.6f}\n"
            )
