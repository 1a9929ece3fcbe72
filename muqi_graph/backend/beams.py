"""Place every lidar beam in 3D with its own time, tilt and robot pose (per-beam deskew).

For beam i of a scan stamped ``t``: time ``t_i = t + i * time_increment``; tilt ``phi(t_i)`` from
the tilt stream; robot pose ``T_odom_base(t_i)`` interpolated on SE(3) from odometry; and::

    p_odom = T_odom_base(t_i) @ T_base_motor @ R_y(phi(t_i)) @ T_z(d) @ (r cos a_i, r sin a_i, 0)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from muqi_graph.backend.ingest import PoseStream, ScanArrays


@dataclass
class BeamCloud:
    """Valid beams placed in the pose stream's frame.

    ``points`` (P, 3) m; ``origins`` (P, 3) laser positions at each beam's time, m; ``t`` (P,) s;
    ``scan_index`` (P,) int; ``beam_index`` (P,) int.
    """

    points: np.ndarray
    origins: np.ndarray
    t: np.ndarray
    scan_index: np.ndarray
    beam_index: np.ndarray


def tilt_hold(tilt_t: np.ndarray, tilt: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Tilt (rad) at times ``t`` by zero-order hold: the last sample at or before each time.

    Right for a stepper that publishes every step (it does not move between steps); times before
    the first sample get the first sample.
    """
    idx = np.searchsorted(tilt_t, t, side="right") - 1
    return tilt[np.clip(idx, 0, len(tilt) - 1)]


def interpolate_poses(stream: PoseStream, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SE(3) poses at times ``t`` (s): translation linear, rotation slerp; clamped at the ends.

    Returns (R (P, 3, 3), p (P, 3)).
    """
    tc = np.clip(t, stream.t[0], stream.t[-1])
    rot = Slerp(stream.t, Rotation.from_quat(stream.quat))(tc)
    p = np.stack([np.interp(tc, stream.t, stream.xyz[:, k]) for k in range(3)], axis=1)
    return rot.as_matrix(), p


def place_beams(scans: ScanArrays, poses: PoseStream, tilt_t: np.ndarray | None, tilt: np.ndarray | None,
                T_base_motor: np.ndarray, laser_offset: float, scan_indices: np.ndarray | None = None) -> BeamCloud:
    """Every valid beam of the chosen scans in the frame of ``poses``.

    Args:
        scans: the scans; invalid beams (non-finite or outside [range_min, range_max]) are dropped.
        poses: base_link poses over time (odometry or an optimised trajectory).
        tilt_t, tilt: the tilt stream (s, rad); None for a fixed, level lidar.
        T_base_motor: (4, 4) motor frame in base_link.
        laser_offset: d, the laser origin along the motor's Z axis, m.
        scan_indices: which scans (default all).
    """
    idx = np.arange(len(scans.t)) if scan_indices is None else np.asarray(scan_indices)
    ranges = scans.ranges[idx].astype(np.float64)
    k, n = ranges.shape
    valid = np.isfinite(ranges) & (ranges >= scans.range_min) & (ranges <= scans.range_max)
    si, bi = np.nonzero(valid)
    r = ranges[si, bi]
    t = scans.t[idx][si] + bi * scans.time_increment
    a = scans.angle_min + bi * scans.angle_increment
    phi = tilt_hold(tilt_t, tilt, t) if tilt_t is not None and tilt is not None and len(tilt_t) else np.zeros_like(t)
    c, s = np.cos(phi), np.sin(phi)
    # in the motor frame: R_y(phi) @ (T_z(d) @ p_laser) with p_laser = (r cos a, r sin a, 0)
    lx, ly, lz = r * np.cos(a), r * np.sin(a), np.full_like(r, laser_offset)
    pm = np.stack([c * lx + s * lz, ly, -s * lx + c * lz], axis=1)
    om = np.stack([s * laser_offset, np.zeros_like(r), c * laser_offset], axis=1)
    Rm, tm = T_base_motor[:3, :3], T_base_motor[:3, 3]
    pb = pm @ Rm.T + tm
    ob = om @ Rm.T + tm
    R, p = interpolate_poses(poses, t)
    points = np.einsum("pij,pj->pi", R, pb) + p
    origins = np.einsum("pij,pj->pi", R, ob) + p
    return BeamCloud(points, origins, t, idx[si], bi)
