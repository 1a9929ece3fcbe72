"""Wheel odometry lifted onto the estimated attitude, for missions that drive over slopes.

A differential base's odometry is planar: (x, y, yaw) in the odometry plane, integrated from the
distance each wheel rolled and the heading change (the Kobuki's and our simulator's alike, and it
stays so). Its increments are right in the *body* frame: the distance rolled along the floor and
the turn about the body's z. On a constant slope the planar stream's body-frame increments are
exactly the base's (forward along its own x), so the per-beam deskew, KISS-ICP's prior and the
wheel factors are right there; where the slope *changes* (the foot and top of a ramp) the stream
keeps the base's pitch constant while the truth pitches by the whole ramp angle within one sweep,
and that sweep is placed bent.

:func:`lift_odometry` composes the body-frame increments with a roll/pitch estimate at each
odometry time (linear in time between the sweeps' estimates, held outside them)::

    R(t_j)     = R_z(yaw_odom(t_j)) R_y(pitch(t_j)) R_x(roll(t_j))
    p(t_{j+1}) = p(t_j) + R(t_j) d_j,    d_j = the planar increment's (dx, dy, 0) in the body

so the translation follows the slope and the attitude changes between the sweeps as the estimate
says. Yaw stays the odometry's. Frames: the odometry frame (REP-105), base_link; m, rad.

Measured on the ``ramp`` world (1200 s, seed 0, finish of one prepared mission each): with the
planar stream and no level prior on the ramp the upper level's sweeps came out 17 cm low; on the
lifted stream (the sweeps and KISS-ICP run again) 6.6 cm, sweep ATE 1.47 cm, loops 31 of 31.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from muqi_graph.backend.ingest import PoseStream


def roll_pitch(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(roll, pitch) rad of rotations (..., 3, 3) in the ZYX convention (R = Rz Ry Rx)."""
    R = np.asarray(R, dtype=float)
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    return roll, pitch


def lift_odometry(odom: PoseStream, t_att: np.ndarray, R_att: np.ndarray) -> PoseStream:
    """The planar odometry ``odom`` lifted onto the attitude estimate (module docstring).

    ``t_att`` (K,) s, increasing: times of the attitude estimates; ``R_att`` (K, 3, 3): the
    base's rotation in the odometry frame at those times (only its roll and pitch are used).
    Returns a stream at ``odom.t`` in ``odom.frame_id``, starting at ``odom``'s first pose with
    its yaw at every time, roll and pitch interpolated linearly in time from the estimates.
    """
    t = np.asarray(odom.t, dtype=float)
    R_odom = Rotation.from_quat(odom.quat).as_matrix()  # (M, 3, 3)
    yaw = np.arctan2(R_odom[:, 1, 0], R_odom[:, 0, 0])
    roll_k, pitch_k = roll_pitch(R_att)
    roll = np.interp(t, t_att, roll_k)
    pitch = np.interp(t, t_att, pitch_k)
    R = Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()
    # body-frame planar increments of the odometry: (dx, dy) in base_link at t_j
    dp = np.diff(odom.xyz, axis=0)
    d_body = np.einsum("mji,mj->mi", R_odom[:-1], dp)  # R_odom^T dp
    d_body[:, 2] = 0.0
    steps = np.einsum("mij,mj->mi", R[:-1], d_body)
    xyz = np.vstack([odom.xyz[:1], odom.xyz[:1] + np.cumsum(steps, axis=0)])
    quat = Rotation.from_matrix(R).as_quat()
    return PoseStream(t, xyz, quat, odom.frame_id)
