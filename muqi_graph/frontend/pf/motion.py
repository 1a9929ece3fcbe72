"""Odometry motion model (Thrun, Burgard, Fox: Probabilistic Robotics, section 5.4).

The relative motion between two odometry poses is decomposed into ``(rot1, trans, rot2)``;
``sample_motion_odometry`` is table 5.6 with the variance form ``sample(b^2)`` (a zero-mean
normal of variance ``b^2``), plus optional variance floors. Backward motion (``|rot1| > pi/2``)
is written as a negative translation with ``rot1 - pi``, and a translation below 1e-6 m has
``rot1 = 0``, so the model stays well defined for reversing and for turning in place.

``motion_gaussian`` linearizes the same model around the prediction (first-order propagation of
the three independent noises, plus the floors): the proposal of the particle filter evaluates
``p(x_t | x_{t-1}, u)`` with it, because Thrun's exact density (table 5.5) degenerates when the
translation is small (the direction ``rot1`` of a 1 cm motion is arbitrary).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def wrap(a: float) -> float:
    """Angle ``a`` (rad) wrapped into [-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


@njit(cache=True)
def odometry_deltas(
    o0x: float, o0y: float, o0t: float, o1x: float, o1y: float, o1t: float
) -> tuple:
    """(rot1, trans, rot2) of the motion from odometry pose o0 to o1 (trans < 0: backwards)."""
    dx = o1x - o0x
    dy = o1y - o0y
    trans = math.sqrt(dx * dx + dy * dy)
    if trans < 1e-6:
        return 0.0, 0.0, wrap(o1t - o0t)
    rot1 = wrap(math.atan2(dy, dx) - o0t)
    if abs(rot1) > math.pi / 2:
        rot1 = wrap(rot1 + math.pi)
        trans = -trans
    rot2 = wrap(o1t - o0t - rot1)
    return rot1, trans, rot2


@njit(cache=True)
def motion_variances(
    rot1: float,
    trans: float,
    rot2: float,
    a1: float,
    a2: float,
    a3: float,
    a4: float,
    min_trans_std: float,
    min_rot_std: float,
) -> tuple:
    """Variances of the (rot1, trans, rot2) noises (Thrun table 5.6, variance form), with floors."""
    v1 = a1 * rot1 * rot1 + a2 * trans * trans + min_rot_std * min_rot_std
    v2 = a3 * trans * trans + a4 * (rot1 * rot1 + rot2 * rot2) + min_trans_std * min_trans_std
    v3 = a1 * rot2 * rot2 + a2 * trans * trans + min_rot_std * min_rot_std
    return v1, v2, v3


@njit(cache=True)
def sample_motion_odometry(
    x: float,
    y: float,
    th: float,
    rot1: float,
    trans: float,
    rot2: float,
    a1: float,
    a2: float,
    a3: float,
    a4: float,
    min_trans_std: float,
    min_rot_std: float,
    z0: float,
    z1: float,
    z2: float,
) -> tuple:
    """Thrun table 5.6 with standard normals z0..z2 given (so callers control the randomness)."""
    v1, v2, v3 = motion_variances(rot1, trans, rot2, a1, a2, a3, a4, min_trans_std, min_rot_std)
    r1 = rot1 - math.sqrt(v1) * z0
    t = trans - math.sqrt(v2) * z1
    r2 = rot2 - math.sqrt(v3) * z2
    return x + t * math.cos(th + r1), y + t * math.sin(th + r1), wrap(th + r1 + r2)


@njit(cache=True)
def predict(x: float, y: float, th: float, rot1: float, trans: float, rot2: float) -> tuple:
    """Noise-free pose (x, y, theta) after the motion (rot1, trans, rot2) from (x, y, th)."""
    return x + trans * math.cos(th + rot1), y + trans * math.sin(th + rot1), wrap(th + rot1 + rot2)


@njit(cache=True)
def motion_gaussian(
    th: float,
    rot1: float,
    trans: float,
    rot2: float,
    a1: float,
    a2: float,
    a3: float,
    a4: float,
    min_trans_std: float,
    min_rot_std: float,
) -> np.ndarray:
    """3x3 covariance of the predicted pose (x, y, theta), first-order, with isotropic floors."""
    v1, v2, v3 = motion_variances(rot1, trans, rot2, a1, a2, a3, a4, 0.0, 0.0)
    c = math.cos(th + rot1)
    s = math.sin(th + rot1)
    J = np.array([[-trans * s, c, 0.0], [trans * c, s, 0.0], [1.0, 0.0, 1.0]])
    D = np.array([[v1, 0.0, 0.0], [0.0, v2, 0.0], [0.0, 0.0, v3]])
    S = J @ D @ J.T
    S[0, 0] += min_trans_std * min_trans_std
    S[1, 1] += min_trans_std * min_trans_std
    S[2, 2] += 2.0 * min_rot_std * min_rot_std
    return S


def sample_motion_batch(
    pose: np.ndarray,
    odo0: np.ndarray,
    odo1: np.ndarray,
    alphas: tuple[float, float, float, float],
    rng: np.random.Generator,
    n: int,
    min_trans_std: float = 0.0,
    min_rot_std: float = 0.0,
) -> np.ndarray:
    """N samples of the pose after the odometry motion odo0 -> odo1 from ``pose`` (for tests)."""
    rot1, trans, rot2 = odometry_deltas(*odo0, *odo1)
    z = rng.standard_normal((n, 3))
    out = np.empty((n, 3))
    for i in range(n):
        out[i] = sample_motion_odometry(
            pose[0],
            pose[1],
            pose[2],
            rot1,
            trans,
            rot2,
            *alphas,
            min_trans_std,
            min_rot_std,
            z[i, 0],
            z[i, 1],
            z[i, 2],
        )
    return out
