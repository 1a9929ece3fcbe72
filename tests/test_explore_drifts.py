"""Exploring long drifts: free space along beams without a return, frontier gains, the mission budget."""

from __future__ import annotations

import math

import numpy as np
import pytest

from muqi_graph.config import load_config
from muqi_graph.frontend.nav.explorer import Explorer, _map_obstacles_near
from muqi_graph.frontend.nav.frontier import find_frontiers, geodesic, unknown_area_near
from muqi_graph.frontend.nav.grid_plan import build_plan_grid
from muqi_graph.frontend.nav.settings import NavConfig
from muqi_graph.frontend.pf.online import OnlineParticleFilter, ScanStore
from muqi_graph.frontend.pf.virtual_scan import no_return_lengths, virtual_scan

MOUNT = ((0.0, 0.0, 0.25), 0.04)


RAYS_ON = NavConfig(
    no_return_free_range=4.0
)  # the open rays are off by default (nav/settings.py); tested on


def _level_scan(ranges: np.ndarray, tilt: float = 0.0, cfg: NavConfig | None = None):
    n = ranges.size
    return virtual_scan(
        ranges.astype(np.float32),
        0.0,
        -math.pi,
        2 * math.pi / n,
        1e-4,
        0.15,
        6.0,
        lambda t: np.full_like(t, tilt),
        np.array([0.0, 1.0]),
        np.zeros((2, 3)),
        MOUNT[0],
        MOUNT[1],
        cfg or RAYS_ON,
    )


def test_no_return_length_is_bounded_by_range_height_band_and_returning_neighbours():
    r = np.array(
        [
            np.inf,
            np.inf,
            np.inf,
            np.inf,
            np.inf,
            2.0,
            np.inf,
            3.0,
            np.inf,
            np.inf,
            -np.inf,
            np.inf,
            np.inf,
            np.inf,
            np.inf,
            np.inf,
        ]
    )
    valid = np.isfinite(r)
    z0 = np.full(r.size, 0.29)
    dz = np.zeros(r.size)
    dz[14] = 0.1  # climbs: leaves the band (0.6 m) after 3.1 m
    dz[15] = -0.1  # descends: reaches 0.1 m after 1.9 m
    L = no_return_lengths(r, valid, z0, dz, 4.0, 0.1, 0.6, neighbours=2)
    assert L[1] == pytest.approx(4.0)  # open on both sides: the range limit
    assert L[4] == pytest.approx(2.0) and L[6] == pytest.approx(
        2.0
    )  # a lost return next to a 2 m wall
    assert L[5] == 0.0 and L[7] == 0.0  # returns are not open rays
    assert (
        L[8] == 0.0 and L[9] == 0.0 and L[11] == 0.0 and L[12] == 0.0
    )  # a too-close neighbour (-inf)
    assert L[13] == pytest.approx(4.0)
    assert L[14] == pytest.approx(3.1)
    assert L[15] == pytest.approx(1.9)
    z_out = np.full(r.size, 0.8)  # laser above the free band: nothing
    assert not no_return_lengths(r, valid, z_out, np.zeros(r.size), 4.0, 0.1, 0.6).any()


def test_virtual_scan_open_rays_are_free_ends_not_points():
    n = 360
    ranges = np.full(n, np.inf)
    ranges[:180] = 1.5  # a wall behind, open ahead (bearings -180 .. 0 deg)
    vs = _level_scan(ranges)
    assert len(vs.points) == 180  # the returns only
    op = vs.open_points
    assert op is not None and len(op) > 150
    rh = np.hypot(op[:, 0], op[:, 1])
    assert np.all(rh <= 4.0 + 1e-9)
    assert np.median(rh) == pytest.approx(4.0)
    assert np.all(np.arctan2(op[:, 1], op[:, 0]) > -1e-6)  # only where there was no return
    off = _level_scan(ranges, cfg=NavConfig(no_return_free_range=0.0))
    assert off.open_points is None
    # tilted 30 deg: the forward rays descend and leave the free band within a metre; the rays
    # along the tilt axis (bearing +-90 deg) stay level
    steep = _level_scan(ranges, tilt=math.radians(30.0)).open_points
    b = np.degrees(np.arctan2(steep[:, 1], steep[:, 0]))
    rs = np.hypot(steep[:, 0], steep[:, 1])
    assert not (rs[b < 30] >= 1.0).any()
    assert rs[np.abs(b - 90) < 2].min() == pytest.approx(4.0, abs=0.01)


def test_open_rays_clear_the_map_but_mark_no_wall():
    cfg = load_config(None, {}).pf.model_copy(update={"particles": 2})
    store = ScanStore()
    ang = np.linspace(-0.3, 0.3, 40)
    ends = np.column_stack([3.0 * np.cos(ang), 3.0 * np.sin(ang)])
    store.append(0.0, np.zeros(3), ends, np.ones(40, bool), True, None, None, np.zeros(40, bool))
    pf = OnlineParticleFilter(cfg, store)
    pf.step(0)
    lo, _, x0, y0 = pf.maps.dense(pf.best())
    r = int((0.0 - y0) / cfg.cell)
    row = lo[r]
    xs = x0 + (np.arange(row.size) + 0.5) * cfg.cell
    along = (xs > 0.3) & (xs < 2.8)
    assert np.all(row[along] < 0)  # free along the open rays
    assert not (lo > 0).any()  # and no occupied cell anywhere


def _drift(length_known: float, x0: float = 0.0, y0: float = -1.0):
    """A 4 m wide drift along +x, known (free) from its closed end at x = 0 to ``length_known``, walls
    at y = 0 and 4 m; the rock beyond the walls is unknown."""
    cell = 0.05
    W, H = int(30 / cell), int(6 / cell)
    lo = np.zeros((H, W), np.float32)
    y = (np.arange(H) + 0.5) * cell - 1.0
    x = (np.arange(W) + 0.5) * cell
    known_x = x < length_known
    inside = (y > 0.0) & (y < 4.0)
    lo[np.ix_(inside, known_x)] = -3.0
    wall = (np.abs(y - 0.0) < cell) | (np.abs(y - 4.0) < cell)
    lo[np.ix_(wall, known_x)] = 3.0
    lo[np.ix_(inside, x < 0.1)] = 3.0
    return build_plan_grid(lo, x0, y0, cell, 0.1, 0.25)


def test_frontier_gains_equal_the_disk_convolution_at_the_frontier_cells():
    from scipy import ndimage

    g = _drift(8.0)
    geo = geodesic(g, g.cell_of(1.0, 2.0))
    cfg = NavConfig()
    fr = find_frontiers(g, geo, cfg)
    assert len(fr) > 10
    k = int(math.ceil(cfg.gain_radius / g.cell))
    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    disk = ((yy**2 + xx**2) <= k * k).astype(np.float32)
    ref = (
        ndimage.convolve((~g.known).astype(np.float32), disk, mode="constant", cval=1.0) * g.cell**2
    )
    assert np.allclose(fr.gains, ref[fr.cells[:, 0], fr.cells[:, 1]])
    x, _ = g.center(*fr.best())
    assert 7.0 < x < 8.1  # at the end of the known part of the drift


def test_unknown_area_near_counts_a_disk():
    unknown = np.ones((50, 50), bool)
    a = unknown_area_near(unknown, np.array([25]), np.array([25]), 1.0, 0.1)
    assert a[0] == pytest.approx(math.pi, rel=0.05)
    unknown[:, 25:] = False
    b = unknown_area_near(unknown, np.array([25]), np.array([25]), 1.0, 0.1)
    assert b[0] == pytest.approx(math.pi / 2, rel=0.1)


def test_map_obstacles_near_match_the_whole_grid_search():
    g = _drift(20.0)
    occ = np.argwhere(g.occupied)
    mx, my = g.center(occ[:, 0], occ[:, 1])
    for pose in ((5.0, 2.0, 0.0), (0.2, 0.3, 1.0), (19.5, 3.9, 0.0), (-5.0, -5.0, 0.0)):
        ref = np.column_stack([mx, my])[np.hypot(mx - pose[0], my - pose[1]) < 3.0]
        got = _map_obstacles_near(g, pose, 3.0)
        assert sorted(map(tuple, np.round(got, 6))) == sorted(map(tuple, np.round(ref, 6)))


@pytest.mark.parametrize("max_duration, returns", [(60.0, True), (1000.0, False)])
def test_exploration_turns_home_when_the_way_back_needs_the_rest_of_the_mission(
    max_duration, returns
):
    # a drift from its closed end (home at x = 0, 1 m from it) known up to x = 20 m; the robot at
    # x = 15 m: home is ~15 m away, 1.5 * 15 m / 0.3 m/s ~ 75 s (the geodesic cost is a little more)
    grid = _drift(20.0, x0=-1.0, y0=-3.0)
    ex = Explorer(load_config(None, {}), max_duration)
    ex.slam.plan_grid = lambda t, max_age=1.0: grid
    ex.state = "explore"
    ex._choose(0.0, (15.0, 0.0, 0.0))
    assert (ex.state == "return") is returns
    if not returns:
        assert ex.goal is not None and ex.goal[0] > 18.0
        assert 70.0 < ex._return_estimate_s < 110.0
