"""Rigid-body helpers on 4 x 4 homogeneous transforms.

Conventions: ``T_a_b`` maps coordinates in frame ``b`` into frame ``a``; angles in radians;
quaternions as (x, y, z, w) like ROS messages. Functions broadcast over a leading batch dimension
where they say so.
"""

from __future__ import annotations

import numpy as np


def rot_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +Z by ``yaw`` rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(pitch: float) -> np.ndarray:
    """(3, 3) rotation about +Y by ``pitch`` rad."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_y_batch(pitch: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations about +Y for ``pitch`` of shape (N,) in rad."""
    c, s = np.cos(pitch), np.sin(pitch)
    out = np.zeros((pitch.shape[0], 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 2] = s
    out[:, 1, 1] = 1.0
    out[:, 2, 0] = -s
    out[:, 2, 2] = c
    return out


def transform(rotation: np.ndarray, translation: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """(4, 4) transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """(4, 4) transform of a planar pose (x, y in m, yaw in rad) at height ``z``."""
    return transform(rot_z(yaw), (x, y, z))


def planar_poses(xyyaw: np.ndarray) -> np.ndarray:
    """(N, 4, 4) transforms of planar poses ``xyyaw`` of shape (N, 3)."""
    n = xyyaw.shape[0]
    c, s = np.cos(xyyaw[:, 2]), np.sin(xyyaw[:, 2])
    T = np.zeros((n, 4, 4))
    T[:, 0, 0] = c
    T[:, 0, 1] = -s
    T[:, 1, 0] = s
    T[:, 1, 1] = c
    T[:, 2, 2] = 1.0
    T[:, 3, 3] = 1.0
    T[:, 0, 3] = xyyaw[:, 0]
    T[:, 1, 3] = xyyaw[:, 1]
    return T


def translation_z(d: float) -> np.ndarray:
    """(4, 4) pure translation by ``d`` m along +Z."""
    T = np.eye(4)
    T[2, 3] = d
    return T


def quat_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of a rotation about +Z."""
    return (0.0, 0.0, float(np.sin(yaw / 2.0)), float(np.cos(yaw / 2.0)))


def quat_from_matrix(R: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w), w >= 0, of a (3, 3) rotation matrix."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()
    if q[3] < 0:
        q = -q
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def matrix_from_quat(x: float, y: float, z: float, w: float) -> np.ndarray:
    """(3, 3) rotation of a quaternion (x, y, z, w); normalised first."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([x, y, z, w]).as_matrix()


def yaw_from_quat(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad) of a quaternion (x, y, z, w), assuming roll = pitch = 0."""
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
