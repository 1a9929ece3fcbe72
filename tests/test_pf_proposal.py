"""The improved proposal's covariance: the grid's weighted spread against the Laplace form (the
likelihood's fitted curvature plus the motion model's information), in a straight corridor whose
scans fix the pose across it and in heading but not along it (but for the cells of the map)."""

from __future__ import annotations

import numpy as np
import pytest

from muqi_graph.frontend.pf.grid import TileMaps, integrate_scans
from muqi_graph.frontend.pf.matcher import (
    _grid_hessian,
    _laplace_covariance,
    _quadratic_fit_matrix,
    propose,
)
from muqi_graph.frontend.pf.motion import motion_gaussian, odometry_deltas
from tests.test_pf_matcher_speed import CELL, corridor_scan, params

GRID = [(ix, iy, it) for ix in (-1, 0, 1) for iy in (-1, 0, 1) for it in (-1, 0, 1)]


def test_grid_hessian_recovers_a_known_quadratic():
    dl, da = 0.02, 0.01
    H = np.array([[400.0, 50.0, 10.0], [50.0, 900.0, -20.0], [10.0, -20.0, 5000.0]])
    pts = np.array([(ix * dl, iy * dl, it * da) for ix, iy, it in GRID])
    a = 3.0 + pts @ np.array([1.0, 2.0, 3.0]) - 0.5 * np.einsum("pi,ij,pj->p", pts, H, pts)
    assert np.allclose(_grid_hessian(a, _quadratic_fit_matrix(), dl, da), H)
    # a likelihood more informative than the prior: the covariance is the inverse of the total
    Si = np.diag([100.0, 100.0, 1000.0])
    assert np.allclose(
        _laplace_covariance(a, _quadratic_fit_matrix(), dl, da, Si), np.linalg.inv(H)
    )


def test_laplace_covariance_never_below_the_prior_where_the_likelihood_is_flat_or_convex():
    dl, da = 0.02, 0.01
    pts = np.array([(ix * dl, iy * dl, it * da) for ix, iy, it in GRID])
    Si = np.diag([1.0 / 0.07**2, 1.0 / 0.07**2, 1.0 / 0.03**2])
    # the target is the prior alone along x, and the likelihood is convex (a dip) in y
    H = Si + np.diag([0.0, -5000.0, 20000.0])
    a = -0.5 * np.einsum("pi,ij,pj->p", pts, H, pts)
    C = _laplace_covariance(a, _quadratic_fit_matrix(), dl, da, Si)
    assert C[0, 0] == pytest.approx(0.07**2, rel=1e-6)  # the motion model's spread
    assert C[1, 1] == pytest.approx(0.07**2, rel=1e-6)  # a dip is no information: clipped
    assert C[2, 2] == pytest.approx(1.0 / (Si[2, 2] + 20000.0), rel=1e-6)


def shared_corridor_map(n: int, half_width: float = 1.0, length: float = 8.0) -> TileMaps:
    """The corridor of ``test_pf_matcher_speed.corridor_map`` (walls y = +-half_width) built in
    particle 0's map and shared by all ``n`` particles."""
    m = TileMaps(n, CELL)
    for x in np.linspace(-length / 2 + 1.0, length / 2 - 1.0, 5):
        bx, by, _, _ = corridor_scan((x, 0.0, 0.0), half_width)
        ones = np.ones(bx.size, np.bool_)
        m.ensure_covers(x - 4.0, -4.0, x + 4.0, 4.0)
        pose = np.array([[x, 0.0, 0.0]])
        args = (bx, by, ones, ones, m.inv_res, 0.85, -0.4, -4.0, 4.0)
        while (
            integrate_scans(
                0,
                pose,
                0.0,
                0.0,
                *args,
                m.table,
                m.tx0,
                m.ty0,
                m.lo,
                m.mx,
                m.my,
                m.cnt,
                m.refcnt,
                m.free_stack,
                m.nfree,
                None,
                None,
            )  # fmt: skip
            < 1
        ):
            m.grow_pool()
    m.share_from(0)
    return m


def _propose_in_corridor(laplace: bool, n: int = 400):
    """n copies of the particle at the true pose (0, 0, 0) of a corridor along x, moved 0.3 m
    along it by the odometry: their new poses (n, 3) and the motion model's covariance (3, 3)."""
    m = shared_corridor_map(n)
    table, tx0, ty0, lo, mx, my, inv_res, window, k, cap = params(m)
    _, _, _, _, _, _, _, cwin, _, cap_c = params(m, window=2)
    true = (0.3, 0.0, 0.0)
    fine = corridor_scan(true)
    coarse = tuple(np.ascontiguousarray(v[::2]) for v in fine)
    poses = np.zeros((n, 3))
    o0, o1 = np.zeros(3), np.array([0.3, 0.0, 0.0])
    alphas = np.array([0.05, 0.01, 0.05, 0.01])
    z = np.random.default_rng(0).standard_normal((n, 6))
    out, logw = np.empty((n, 3)), np.empty(n)
    matched, match = np.zeros(n, np.bool_), np.empty((n, 3))
    propose(
        poses, o0, o1, *fine, *coarse, table, tx0, ty0, lo, mx, my, inv_res, window, cwin, k,
        cap, cap_c, 0.05, 0.05, 4, 1, 1, 0.8, alphas, 0.005, 0.003, 0.02, 0.01, 0.002, 0.001,
        0.05, z, out, logw, matched, match, True, laplace,
    )  # fmt: skip
    assert matched.all()
    S = motion_gaussian(0.0, *odometry_deltas(*o0, *o1), *alphas, 0.005, 0.003)
    return out, S


def test_laplace_proposal_is_wider_than_the_grid_where_the_grid_truncates_it():
    grid, S = _propose_in_corridor(False)
    lap, _ = _propose_in_corridor(True)
    sd_grid, sd_lap, sd_motion = grid.std(0), lap.std(0), np.sqrt(np.diag(S))
    # the grid's weighted spread is bounded by its own extent (+-2 cm, +-0.01 rad) ...
    assert sd_grid[0] < 0.2 * sd_motion[0]
    # ... the Laplace form is wider on every axis (the map's cells still give the likelihood some
    # curvature along the axis: it does not spread as far as the motion model there) ...
    assert sd_lap[0] > 1.2 * sd_grid[0] and sd_lap[0] < sd_motion[0]
    assert sd_lap[1] > 1.5 * sd_grid[1] and sd_lap[2] > 1.5 * sd_grid[2]
    # ... and stays tight where the scan sees: across the corridor and in heading
    assert sd_lap[1] < 0.01 and sd_lap[2] < 0.005
    assert abs(np.median(lap[:, 1])) < 0.01 and abs(np.median(lap[:, 2])) < 0.005
