"""The matcher's speed-ups keep its answers: the exact early exit of score_pose, its constant
windows against a plain reference, the beam subset of the large hill-climbing steps; and the
noise-weighted hits of the online map."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.frontend.pf.grid import TileMaps
from muqi_graph.frontend.pf.matcher import hill_climb, score_pose
from muqi_graph.frontend.pf.online import hit_weights
from muqi_graph.hardware.settings import LidarConfig

CELL = 0.05


def room_scan(pose, n=360, half=(3.0, 2.0)):
    """Endpoints (robot frame) of a scan from ``pose`` in the rectangular room [-hx, hx] x [-hy, hy]."""
    x, y, th = pose
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    dx, dy = np.cos(th + a), np.sin(th + a)
    with np.errstate(divide="ignore"):
        tx = np.where(dx > 0, (half[0] - x) / dx, (-half[0] - x) / dx)
        ty = np.where(dy > 0, (half[1] - y) / dy, (-half[1] - y) / dy)
    r = np.minimum(np.abs(tx), np.abs(ty))
    return r * np.cos(a), r * np.sin(a), np.cos(a), np.sin(a)


def room_map():
    m = TileMaps(1, CELL)
    for pose in [(0.0, 0.0, 0.0), (0.5, -0.3, 0.4), (-0.8, 0.6, -1.0), (1.2, 0.5, 2.0)]:
        bx, by, _, _ = room_scan(pose)
        ones = np.ones(bx.size, np.bool_)
        m.integrate(np.array([pose], float), 0.0, 0.0, bx, by, ones, ones, 0.85, -0.4, -4.0, 4.0)
    return m


def params(m, window=1, sigma=0.05):
    k = CELL * CELL / (2 * sigma * sigma)
    cap = ((window + 0.5) * CELL) ** 2 / (2 * sigma**2)
    return (m.table, m.tx0, m.ty0, m.lo, m.mx, m.my, m.inv_res, window, k, cap)


def test_score_pose_bound_is_exact():
    m = room_map()
    bx, by, ux, uy = (np.ascontiguousarray(v[::3]) for v in room_scan((0.1, 0.2, 0.3)))
    P = params(m)
    good, near = score_pose(0, 0.1, 0.2, 0.3, bx, by, ux, uy, *P)
    bad, _ = score_pose(0, 0.25, 0.2, 0.35, bx, by, ux, uy, *P)
    assert good > bad and near > 0.9 * bx.size
    # a bound below the score changes nothing; above it, the partial sum returned is below the bound
    assert score_pose(0, 0.1, 0.2, 0.3, bx, by, ux, uy, *P, good - 1.0) == (good, near)
    early, _ = score_pose(0, 0.25, 0.2, 0.35, bx, by, ux, uy, *P, good)
    assert early < good and early >= bad


def reference_score(m, x, y, th, bx, by, ux, uy, window, k, cap):
    """score_pose written plainly (per beam, per window cell, the map read cell by cell)."""

    def cell(cx, cy):
        jx, jy = (cx >> 6) - m.tx0, (cy >> 6) - m.ty0
        if not (0 <= jy < m.table.shape[1] and 0 <= jx < m.table.shape[2]):
            return None
        t = m.table[0, jy, jx]
        return None if t < 0 else (t, cy & 63, cx & 63)

    c, s = math.cos(th), math.sin(th)
    total, near = 0.0, 0
    for b in range(bx.size):
        ex = (x + c * bx[b] - s * by[b]) * m.inv_res
        ey = (y + s * bx[b] + c * by[b]) * m.inv_res
        du = (1.5 * (c * ux[b] - s * uy[b]), 1.5 * (s * ux[b] + c * uy[b]))
        ix, iy = math.floor(ex), math.floor(ey)
        best = cap
        for oy in range(-window, window + 1):
            for ox in range(-window, window + 1):
                here = cell(ix + ox, iy + oy)
                if here is None or m.lo[here] <= 0.0:
                    continue
                qx, qy = ix + ox + float(m.mx[here]), iy + oy + float(m.my[here])
                d2 = ((ex - qx) ** 2 + (ey - qy) ** 2) * k
                free = cell(math.floor(qx - du[0]), math.floor(qy - du[1]))
                if d2 < best and free is not None and m.lo[free] < 0.0:
                    best = d2
        total -= best
        near += best < cap
    return total, near


def test_score_pose_windows_match_the_plain_reference():
    # windows 1 and 2 take score_pose's constant-window branches, 3 the general one
    m = room_map()
    bx, by, ux, uy = (np.ascontiguousarray(v[::2]) for v in room_scan((0.1, 0.2, 0.3)))
    for window in (1, 2, 3):
        P = params(m, window)
        k, cap = P[-2], P[-1]
        for pose in [(0.1, 0.2, 0.3), (0.13, 0.17, 0.32), (-0.4, 0.9, 0.1)]:
            got = score_pose(0, *pose, bx, by, ux, uy, *P)
            want = reference_score(m, *pose, bx, by, ux, uy, window, k, cap)
            assert got[1] == want[1]
            assert got[0] == pytest.approx(want[0], rel=1e-9, abs=1e-9)


def test_hill_climb_beam_subset_finds_the_pose():
    m = room_map()
    true = (0.1, 0.2, 0.3)
    bx, by, ux, uy = (np.ascontiguousarray(v[::3]) for v in room_scan(true))
    half = tuple(np.ascontiguousarray(v[::2]) for v in (bx, by, ux, uy))
    P = params(m)
    start = (true[0] + 0.04, true[1] - 0.03, true[2] + 0.03)
    out = {}
    for fine_levels in (0, 1, 3):
        x, y, th, score, near = hill_climb(
            0, *start, bx, by, ux, uy, *half, *P, 0.025, 0.025, 3, fine_levels
        )
        assert math.hypot(x - true[0], y - true[1]) < 0.01 and abs(th - true[2]) < 0.005
        # the returned score is that of all beams at the returned pose
        assert (score, near) == score_pose(0, x, y, th, bx, by, ux, uy, *P)
        out[fine_levels] = (x, y, th)
    # with every level on all beams the subset is never used
    other = tuple(np.ascontiguousarray(v[:5]) for v in (bx, by, ux, uy))
    assert hill_climb(0, *start, bx, by, ux, uy, *other, *P, 0.025, 0.025, 3, 3)[:3] == out[3]


def test_hit_weights_follow_the_lidar_noise():
    lidar = LidarConfig()  # 0.5 % of the range up to 3 m, 1 % beyond
    w = hit_weights(np.array([0.5, 1.5, 2.0, 3.0, 5.0]), lidar, 0.0075)
    np.testing.assert_allclose(w, [1.0, 1.0, 0.75, 0.5, 0.15])
    assert hit_weights(np.array([5.0]), lidar, 0.0) is None


def test_weighted_hit_adds_a_fraction_of_l_occ():
    m = TileMaps(1, CELL)
    bx, by = np.array([2.02, 0.02]), np.array([0.02, 2.02])
    hit = np.ones(2, np.bool_)
    m.integrate(
        np.zeros((1, 3)),
        0.0,
        0.0,
        bx,
        by,
        hit,
        np.zeros(2, np.bool_),
        0.8,
        -0.4,
        -4.0,
        4.0,
        np.array([1.0, 0.25]),
    )
    np.testing.assert_allclose(m.logodds_at(0, bx, by), [0.8, 0.2], rtol=1e-6)


def test_virtual_scan_keeps_the_measured_ranges():
    from muqi_graph.frontend.nav.settings import NavConfig
    from muqi_graph.frontend.pf.virtual_scan import virtual_scan

    n = 360
    tilt = math.radians(40.0)
    vs = virtual_scan(
        np.full(n, 1.5, np.float32),
        0.0,
        -math.pi,
        2 * math.pi / n,
        1e-4,
        0.15,
        6.0,
        lambda t: np.full_like(t, tilt),
        np.array([0.0, 1.0]),
        np.zeros((2, 3)),
        (0.0, 0.0, 0.25),
        0.04,
        NavConfig(),
    )
    assert 0 < len(vs.points) < n and vs.ranges.shape == (len(vs.points),)
    np.testing.assert_allclose(vs.ranges, 1.5, rtol=1e-6)
    # tilted beams: the horizontal distance is shorter than the measured range
    assert np.all(np.hypot(vs.points[:, 0], vs.points[:, 1]) <= 1.5 + 0.05)


def test_trace_fraction_stops_free_space_short_of_the_endpoint():
    from muqi_graph.frontend.pf.online import range_sigma, trace_fractions

    lidar = LidarConfig()
    pts = np.array([[5.0, 0.0]])
    frac = trace_fractions(pts, range_sigma(np.array([5.0]), lidar), 2.0)
    np.testing.assert_allclose(frac, [(5.0 - 2 * 0.05) / 5.0])
    assert trace_fractions(pts, np.array([0.05]), 0.0) is None
    # a wall cell at 5 m survives an overshooting beam when the trace stops 10 cm short
    for tf, survives in ((None, False), (frac, True)):
        m = TileMaps(1, CELL)
        one = np.ones(1, np.bool_)
        m.integrate(
            np.zeros((1, 3)),
            0.0,
            0.0,
            np.array([5.01]),
            np.array([0.01]),
            one,
            one,
            0.85,
            -0.4,
            -4.0,
            4.0,
        )
        for _ in range(3):  # three returns 6 cm behind the wall, free space traced up to them
            m.integrate(
                np.zeros((1, 3)),
                0.0,
                0.0,
                np.array([5.07]),
                np.array([0.01]),
                np.zeros(1, np.bool_),
                one,
                0.85,
                -0.4,
                -4.0,
                4.0,
                None,
                tf,
            )
        assert (m.logodds_at(0, np.array([5.01]), np.array([0.01]))[0] > 0) == survives
        assert m.logodds_at(0, np.array([2.5]), np.array([0.01]))[0] < 0


def corridor_map(half_width=1.0, length=6.0):
    """A map of two parallel walls y = +-half_width, x in [-length/2, length/2], seen from inside."""
    m = TileMaps(1, CELL)
    for x in np.linspace(-length / 2 + 1.0, length / 2 - 1.0, 5):
        bx, by, ux, uy = corridor_scan((x, 0.0, 0.0), half_width)
        ones = np.ones(bx.size, np.bool_)
        m.integrate(
            np.array([(x, 0.0, 0.0)], float), 0.0, 0.0, bx, by, ones, ones, 0.85, -0.4, -4.0, 4.0
        )
    return m


def corridor_scan(pose, half_width=1.0, max_range=3.0, n=360):
    """End points (robot frame) of the beams of ``pose`` that hit a side wall within max_range."""
    x, y, th = pose
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    dy = np.sin(th + a)
    with np.errstate(divide="ignore"):
        r = np.where(dy > 0, (half_width - y) / dy, (-half_width - y) / dy)
    ok = np.isfinite(r) & (r > 0) & (r < max_range)
    r, a = r[ok], a[ok]
    return (
        np.ascontiguousarray(r * np.cos(a)),
        np.ascontiguousarray(r * np.sin(a)),
        np.ascontiguousarray(np.cos(a)),
        np.ascontiguousarray(np.sin(a)),
    )


def test_motion_prior_keeps_a_corridor_match_at_the_prediction_along_its_axis():
    from muqi_graph.frontend.pf.matcher import hill_climb_prior

    m = corridor_map()
    P = params(m)
    true = (0.0, 0.0, 0.0)
    bx, by, ux, uy = corridor_scan(true)
    half = tuple(np.ascontiguousarray(v[::2]) for v in (bx, by, ux, uy))
    pred = (0.06, 0.04, 0.02)  # 6 cm along the axis (the scan cannot see it), 4 cm across, 1.1 deg
    Si = np.linalg.inv(np.diag([0.03**2, 0.03**2, 0.02**2]))
    x, y, th, score, near = hill_climb_prior(
        0, *pred, bx, by, ux, uy, *half, *P, 0.025, 0.025, 4, 1, *pred, Si
    )
    # across the corridor and in heading the scan wins over the prior ...
    assert abs(y - true[1]) < 0.01 and abs(th - true[2]) < 0.005
    # ... along it the prior holds the match at the prediction
    assert abs(x - pred[0]) < 0.01
    assert (score, near) == score_pose(0, x, y, th, bx, by, ux, uy, *P)
    # a zero inverse covariance is the likelihood alone: the same as hill_climb
    none = hill_climb_prior(
        0, *pred, bx, by, ux, uy, *half, *P, 0.025, 0.025, 4, 1, *pred, np.zeros((3, 3))
    )
    assert none == hill_climb(0, *pred, bx, by, ux, uy, *half, *P, 0.025, 0.025, 4, 1)
