"""The lidar gyro (backend/lidar_gyro.py) on a synthetic nodding scan of a box room."""

from __future__ import annotations

import numpy as np

from muqi_graph.backend import lidar_gyro as lg
from muqi_graph.backend.sweeps import Sweep

ROOM = (-3.0, 5.0, -2.0, 3.5, 0.0, 2.5)  # x0, x1, y0, y1, z0, z1 of the box, m (world)
LASER_Z = 0.3


def _yaw(t: np.ndarray) -> np.ndarray:
    """The base's true yaw (rad): standing, then a 60 deg turn in 1 s at 3 s, then standing."""
    return np.deg2rad(60.0) * np.clip(t - 3.0, 0.0, 1.0)


def _box_hits(origin: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ranges (N,) from ``origin`` (3,) along unit directions ``d`` (N, 3) to the room's inside."""
    lo, hi = np.array(ROOM[0::2]), np.array(ROOM[1::2])
    with np.errstate(divide="ignore"):
        far = np.where(d > 0, (hi - origin) / d, (lo - origin) / d)
    return np.min(np.where(np.isfinite(far) & (far > 0), far, np.inf), axis=1)


def _sweeps(duration: float = 12.0) -> list[Sweep]:
    """Half-nod sweeps (+-88 deg in 4.4 s) of the room from a base at (0.5, 0.3) turning as
    :func:`_yaw`; beams every deg, one scan per 0.1 s; points in base_link at beam time."""
    rate = 3600.0  # beams per s
    t = np.arange(0.0, duration, 1.0 / rate)
    half = 4.4
    phase = (t % (2 * half)) / half
    tilt = np.deg2rad(88.0) * np.where(phase < 1.0, 2 * phase - 1.0, 3.0 - 2 * phase)
    phi = 2 * np.pi * ((t * 10.0) % 1.0)
    # the scan plane tilted about base y: at tilt 0 horizontal
    d_base = np.stack([np.cos(phi) * np.cos(tilt), np.sin(phi), np.cos(phi) * np.sin(tilt)], axis=1)
    yaw = _yaw(t)
    c, s = np.cos(yaw), np.sin(yaw)
    d_world = np.stack(
        [c * d_base[:, 0] - s * d_base[:, 1], s * d_base[:, 0] + c * d_base[:, 1], d_base[:, 2]],
        axis=1,
    )
    origin = np.array([0.5, 0.3, LASER_Z])
    r = _box_hits(origin, d_world)
    pts = d_base * r[:, None] + np.array([0.0, 0.0, LASER_Z])
    out = []
    bounds = np.arange(0.0, duration + 1e-9, half)
    for i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        sel = (t >= a) & (t < b)
        ref = 0.5 * (a + b)
        p = pts[sel]
        out.append(Sweep(i, ref, a, t[sel][-1], (0, 0), p, np.zeros_like(p), t[sel] - ref))
    return out


def test_scan_tilt_of_a_tilted_plane() -> None:
    rng = np.random.default_rng(0)
    uv = rng.uniform(-2, 2, size=(200, 2))
    tilt = np.deg2rad(30.0)
    p = np.stack([uv[:, 0] * np.cos(tilt), uv[:, 1], uv[:, 0] * np.sin(tilt)], axis=1)
    assert abs(np.rad2deg(lg.scan_tilt(p)) - 30.0) < 0.1
    line = np.stack([uv[:, 0], np.zeros(200), np.zeros(200)], axis=1)
    assert lg.scan_tilt(line) == np.pi / 2


def test_heading_follows_a_turn_in_a_box_room() -> None:
    h = lg.lidar_heading(_sweeps())
    truth = _yaw(h.t) - _yaw(h.t[:1])
    err = np.rad2deg(np.abs(h.pose[:, 2] - truth))
    assert h.sighted.mean() > 0.3
    assert err[h.sighted].max() < 1.0, err[h.sighted].max()
    assert abs(np.rad2deg(h.pose[-1, 2]) - 60.0) < 1.0


def test_rotation_stream_is_the_yaw() -> None:
    h = lg.LidarHeading(
        np.array([0.0, 0.1]),
        np.array([[0.0, 0.0, 0.0], [0.0, 0.0, np.pi / 2]]),
        np.array([True, True]),
        np.zeros(2),
    )
    rot = h.rotation("base")
    assert np.allclose(rot.quat[1], [0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    assert np.allclose(rot.xyz, 0.0)
