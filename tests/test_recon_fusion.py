"""Voxel fusion on synthetic beams with a known answer."""

from __future__ import annotations

import numpy as np

from muqi_graph.recon.fusion import VoxelAccumulator, fuse_points, merge_grids
from muqi_graph.voxel_keys import pack_keys, unpack_keys


def test_keys_round_trip() -> None:
    ijk = np.array([[0, 0, 0], [-5, 7, 123456], [2**20 - 1, -(2**20), 3]])
    assert np.array_equal(unpack_keys(pack_keys(ijk)), ijk)


def test_means_counts_and_weights_known_answer() -> None:
    vs = 0.1
    # voxel (0,0,0): three points, weights 1, 1, 2; voxel (3,-1,0): one point
    pts = np.array(
        [[0.01, 0.02, 0.03], [0.05, 0.06, 0.07], [0.09, 0.01, 0.05], [0.35, -0.05, 0.02]]
    )
    org = np.array([[1.0, 0, 0], [3.0, 0, 0], [5.0, 0, 0], [0.0, 2.0, 0]])
    w = np.array([1.0, 1.0, 2.0, 1.0])
    g = fuse_points(pts, org, w, np.zeros(3), vs)
    assert len(g) == 2
    ijk = unpack_keys(g.keys)
    a = int(np.nonzero((ijk == [0, 0, 0]).all(axis=1))[0][0])
    b = 1 - a
    assert np.array_equal(ijk[b], [3, -1, 0])
    assert g.count[a] == 3 and g.count[b] == 1
    assert np.allclose(g.means[a], (pts[0] + pts[1] + 2 * pts[2]) / 4)
    assert np.allclose(g.means[b], pts[3])
    assert np.allclose(g.sensor_means[a], [3.0, 0, 0])
    assert np.isclose(g.weight[a], 4.0)
    # second moments: weighted covariance about the mean
    d = pts[:3] - g.means[a]
    cov = (w[:3, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / 4
    c = g.centers[a]
    m1 = g.m1[a]
    M = np.zeros((3, 3))
    for k, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        M[i, j] = M[j, i] = g.m2[a, k]
    mu_local = m1 / 4
    assert np.allclose(M / 4 - np.outer(mu_local, mu_local), cov)
    assert np.allclose(c + mu_local, g.means[a])


def test_chunks_merge_to_the_same_grid_far_from_origin() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 2, size=(20000, 3)) + [500000.0, 7000000.0, 300.0]
    org = pts + rng.normal(size=pts.shape)
    w = rng.uniform(0.5, 2, size=len(pts))
    acc = VoxelAccumulator(0.05)
    for s in range(0, len(pts), 3000):
        acc.add(pts[s : s + 3000], org[s : s + 3000], w[s : s + 3000])
    g = acc.result()
    one = fuse_points(pts, org, w, acc.origin, 0.05)
    assert np.array_equal(g.keys, one.keys) and np.array_equal(g.count, one.count)
    assert np.allclose(g.means, one.means, atol=1e-9, rtol=0)
    assert g.count.sum() == len(pts)
    # brute force: the mean of every voxel
    ijk = np.floor((pts - acc.origin) / 0.05).astype(np.int64)
    k = pack_keys(ijk)
    i = np.searchsorted(g.keys, k)
    sums = np.zeros((len(g), 3))
    np.add.at(sums, i, w[:, None] * pts)
    wsum = np.bincount(i, weights=w)
    assert np.allclose(g.means, sums / wsum[:, None], atol=1e-7, rtol=0)
    assert merge_grids([g]) is g
