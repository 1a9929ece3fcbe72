"""Rigid-body helpers on 4 x 4 homogeneous transforms, and planar arc integration.

Conventions: ``T_a_b`` maps coordinates in frame ``b`` into frame ``a``; angles in radians;
quaternions as (x, y, z, w) like ROS messages. Functions broadcast over a leading batch dimension
where they say so.
"""

from __future__ import annotations

import math

import numpy as np


def rot_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +Z by ``yaw`` rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform(
    rotation: np.ndarray, translation: np.ndarray | tuple[float, float, float]
) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a (4, 4) rigid transform (transpose rotation, no general matrix inverse)."""
    Ti = np.eye(4)
    Ti[:3, :3] = T[:3, :3].T
    Ti[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return Ti


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """(4, 4) transform of a planar pose (x, y in m, yaw in rad) at height ``z``."""
    return transform(rot_z(yaw), (x, y, z))


def quat_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation about +Z."""
    return (0.0, 0.0, float(np.sin(yaw / 2.0)), float(np.cos(yaw / 2.0)))


def quats_from_matrices(R: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (x, y, z, w), w >= 0, of (N, 3, 3) rotation matrices (one scipy call)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(R).reshape(-1, 3, 3)).as_quat()
    return np.where(q[:, 3:4] < 0, -q, q)


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w), w >= 0, of a (3, 3) rotation matrix."""
    q = quats_from_matrices(R)[0]
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def matrix_from_quat(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) rotation of a quaternion (x, y, z, w); normalised first."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([x, y, z, w]).as_matrix()


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def compose_planar(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar pose a * b (3,) (x m, y m, yaw rad): b, given in a's frame, in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array(
        [
            a[0] + c * b[0] - s * b[1],
            a[1] + s * b[0] + c * b[1],
            math.atan2(math.sin(a[2] + b[2]), math.cos(a[2] + b[2])),
        ]
    )


def relative_planar(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Planar pose of b in a's frame (a^-1 * b), (3,) (x m, y m, yaw rad)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array(
        [
            c * dx + s * dy,
            -s * dx + c * dy,
            math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2])),
        ]
    )


def transform_planar(pose: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points (M, 2) of a frame at planar ``pose`` (x, y, yaw) expressed in the parent frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.column_stack(
        [pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]]
    )


def interpolate_planar(t_src: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Planar poses (N, 3) at times ``t`` (N,) from poses (M, 3) at ``t_src`` (M,): linear in x, y
    and the unwrapped yaw, clamped at the ends (the yaw stays unwrapped)."""
    yaw = np.unwrap(poses[:, 2])
    x = np.interp(t, t_src, poses[:, 0])
    y = np.interp(t, t_src, poses[:, 1])
    th = np.interp(t, t_src, yaw)
    return np.stack([x, y, th], axis=1)


def tilted_beam_in_motor(
    rng: np.ndarray,
    bearing: np.ndarray,
    cos_tilt: np.ndarray,
    sin_tilt: np.ndarray,
    laser_offset: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z) (N,) each, m, in the nodding motor's frame, of beams of range ``rng`` (N,) m at
    ``bearing`` (N,) rad in the laser's plane, the mount tilted by phi about the motor's Y axis
    (``cos_tilt``, ``sin_tilt`` (N,): cos phi, sin phi, which callers also need for the laser
    origin), the laser ``laser_offset`` m along the motor's Z axis (thesis 3.1.3):
    ``R_y(phi) @ (T_z(laser_offset) @ (rng cos bearing, rng sin bearing, 0))``. The laser origin
    is the same at ``rng`` 0: ``(sin phi, 0, cos phi) * laser_offset``."""
    lx, ly = rng * np.cos(bearing), rng * np.sin(bearing)
    return cos_tilt * lx + sin_tilt * laser_offset, ly, -sin_tilt * lx + cos_tilt * laser_offset


def umeyama_rigid(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R (3, 3) and translation t (3,) minimising sum |R src_i + t - dst_i|^2 (no scale;
    Umeyama 1991), for (N, 3) point sets ``src`` and ``dst`` in correspondence."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, _, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, mu_d - R @ mu_s


def principal_spread(xyz: np.ndarray) -> np.ndarray:
    """(3,) standard deviations of positions (M, 3) along their principal axes, largest first, m."""
    d = np.asarray(xyz, dtype=np.float64) - np.mean(xyz, axis=0)
    return np.sqrt(np.maximum(np.linalg.eigvalsh(d.T @ d / max(len(d), 1))[::-1], 0.0))


def integrate_arc(
    x: float, y: float, yaw: float, d: float, dyaw: float
) -> tuple[float, float, float]:
    """Pose after driving distance ``d`` (m) while turning ``dyaw`` (rad) along a circular arc."""
    if abs(dyaw) < 1e-9:
        mid = yaw + 0.5 * dyaw
        return x + d * math.cos(mid), y + d * math.sin(mid), yaw + dyaw
    radius = d / dyaw
    return (
        x + radius * (math.sin(yaw + dyaw) - math.sin(yaw)),
        y - radius * (math.cos(yaw + dyaw) - math.cos(yaw)),
        yaw + dyaw,
    )


def integrate_arc_batch(
    x: np.ndarray, y: np.ndarray, yaw: np.ndarray, v: np.ndarray, w: np.ndarray, dt: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`integrate_arc` with constant ``v`` (m/s), ``w`` (rad/s) for ``dt`` (s)."""
    dyaw = w * dt
    d = v * dt
    straight = np.abs(dyaw) < 1e-9
    safe = np.where(straight, 1.0, dyaw)
    radius = d / safe
    xa = x + radius * (np.sin(yaw + dyaw) - np.sin(yaw))
    ya = y - radius * (np.cos(yaw + dyaw) - np.cos(yaw))
    mid = yaw + 0.5 * dyaw
    xs = x + d * np.cos(mid)
    ys = y + d * np.sin(mid)
    return np.where(straight, xs, xa), np.where(straight, ys, ya), yaw + dyaw


def hat(w: np.ndarray) -> np.ndarray:
    """The skew-symmetric matrix (3, 3) of ``w`` (3,): ``hat(w) @ v`` is ``w x v``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    """V(w) of SE(3): the translation of exp(u, w) is V(w) @ u."""
    theta = float(np.linalg.norm(w))
    W = hat(w)
    if theta < 1e-8:
        return np.eye(3) + 0.5 * W
    return (
        np.eye(3)
        + (1.0 - np.cos(theta)) / theta**2 * W
        + (theta - np.sin(theta)) / theta**3 * (W @ W)
    )


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """(4, 4) exp of a twist ``xi`` (6,) = (u m, w rad)."""
    u, w = np.asarray(xi[:3], dtype=float), np.asarray(xi[3:], dtype=float)
    theta = float(np.linalg.norm(w))
    W = hat(w)
    T = np.eye(4)
    if theta < 1e-8:
        T[:3, :3] = np.eye(3) + W
    else:
        T[:3, :3] = (
            np.eye(3) + np.sin(theta) / theta * W + (1.0 - np.cos(theta)) / theta**2 * (W @ W)
        )
    T[:3, 3] = _left_jacobian(w) @ u
    return T


def se3_log(T: np.ndarray) -> np.ndarray:
    """The twist (6,) (u m, w rad) whose exp is the rigid transform ``T`` (4, 4)."""
    from scipy.spatial.transform import Rotation

    w = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return np.concatenate([np.linalg.solve(_left_jacobian(w), T[:3, 3]), w])


def se3_power(T: np.ndarray, a: float) -> np.ndarray:
    """``exp(a * log(T))`` for a rigid transform ``T``: the fraction ``a`` of the screw motion."""
    return se3_exp(a * se3_log(T))
