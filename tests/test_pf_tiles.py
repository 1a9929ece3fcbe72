"""Copy-on-write map tiles shared between particles."""

from __future__ import annotations

import math

import numpy as np

from muqi_graph.frontend.pf.grid import TILE, TileMaps, integrate_scans


def scan(n=181, r=4.0):
    a = np.linspace(-math.pi / 2, math.pi / 2, n)
    bx, by = r * np.cos(a), r * np.sin(a)
    ones = np.ones(n, np.bool_)
    return bx, by, ones, ones


def insert_one(m: TileMaps, p: int, pose, bx, by, hit, trace):
    """Insert into particle p only (a one-particle view of the tables)."""
    view = m.table[p : p + 1]
    while (
        integrate_scans(
            0,
            np.array([pose], float),
            0.0,
            0.0,
            bx,
            by,
            hit,
            trace,
            m.inv_res,
            0.85,
            -0.4,
            -4,
            4,
            view,
            m.tx0,
            m.ty0,
            m.lo,
            m.mx,
            m.my,
            m.cnt,
            m.refcnt,
            m.free_stack,
            m.nfree,
        )
        < 1
    ):
        m.grow_pool()
        view = m.table[p : p + 1]


def test_share_resample_and_copy_on_write():
    P = 30
    m = TileMaps(P, 0.05, capacity=8)
    m.ensure_covers(-20, -20, 20, 20)
    bx, by, hit, trace = scan()
    insert_one(m, 0, (0.0, 0.0, 0.0), bx, by, hit, trace)
    one_map = m.tiles_in_use
    assert one_map > 0
    m.share_from(0)
    assert m.tiles_in_use == one_map  # 30 particles, one map
    assert np.all(m.table == m.table[0])
    probe_x = np.array([4.0, 2.0, 0.0])
    probe_y = np.array([0.0, 0.0, 3.99])
    before = [m.logodds_at(p, probe_x, probe_y).copy() for p in range(P)]
    # particle 7 writes a different scan: only it changes, and only its touched tiles are copied
    insert_one(m, 7, (1.0, 0.5, 0.3), *scan(r=2.5))
    after = [m.logodds_at(p, probe_x, probe_y) for p in range(P)]
    assert not np.array_equal(after[7], before[7])
    for p in range(P):
        if p != 7:
            np.testing.assert_array_equal(after[p], before[p])
    assert m.tiles_in_use < 2 * one_map + 1
    shared = (m.table[0] == m.table[7]) & (m.table[0] >= 0)
    assert shared.any()  # untouched tiles still shared
    # resampling: everybody takes particle 7's map -> tile references, no cell copies
    m.resample(np.full(P, 7))
    assert np.all(m.table == m.table[7])
    used = np.unique(m.table[m.table >= 0])
    assert m.tiles_in_use == used.size
    assert np.all(m.refcnt[used] == P)
    # memory of 30 particles after resampling is one map
    assert m.memory_bytes() < 1.1 * (used.size * TILE * TILE * 16) + m.table.nbytes + 1


def test_integrate_all_particles_and_pool_growth():
    P = 5
    m = TileMaps(P, 0.05, capacity=1)
    bx, by, hit, trace = scan(r=10.0)
    poses = np.array([[0.1 * p, 0, 0] for p in range(P)], float)
    m.integrate(poses, 0.0, 0.0, bx, by, hit, trace, 0.85, -0.4, -4.0, 4.0)
    assert m.capacity >= m.tiles_in_use > 0
    for p in range(P):
        # the end point at 10 m ahead is occupied, the middle of the beam is free
        assert m.logodds_at(p, np.array([10.0 + 0.1 * p + 0.01]), np.array([0.0]))[0] > 0
        assert m.logodds_at(p, np.array([5.0]), np.array([0.0]))[0] < 0
    lo, cnt, x0, y0 = m.dense(0)
    assert lo.shape[0] % TILE == 0 and (lo > 0).sum() > 100
