"""The KISS-ICP adapter's fitness (``odometry.near_fraction``): the same figure as the k-d tree it
replaced, on random clouds, on points exactly at the radius, and through ``run_kiss_icp``."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from muqi_graph.backend import odometry
from muqi_graph.backend.odometry import near_fraction, run_kiss_icp
from muqi_graph.backend.settings import KissConfig
from muqi_graph.backend.sweeps import Sweep


def _tree_fraction(reference: np.ndarray, query: np.ndarray, radius: float) -> float:
    """What the adapter computed before: a k-d tree of the map, nearest within the radius."""
    dist, _ = cKDTree(reference).query(query, k=1, distance_upper_bound=radius)
    return float(np.mean(np.isfinite(dist)))


@pytest.mark.parametrize("seed", range(6))
def test_random_clouds_match_the_tree(seed: int) -> None:
    rng = np.random.default_rng(seed)
    radius = float(rng.choice([0.05, 0.08, 0.3]))
    centre = rng.uniform(-200.0, 200.0, 3)  # far from the origin, as a long mission's map
    ref = centre + rng.normal(0.0, 1.0, (int(rng.integers(50, 4000)), 3))
    query = ref[rng.integers(0, len(ref), 800)] + rng.normal(0.0, radius, (800, 3))
    expected = _tree_fraction(ref, query, radius)
    assert 0.05 < expected < 0.95  # both hits and misses are tested
    assert near_fraction(ref, query, radius) == expected


def test_points_at_the_radius_match_the_tree() -> None:
    """A reference point at the radius along an axis (and one ulp either side): strictly closer
    counts, as in the k-d tree."""
    rng = np.random.default_rng(7)
    radius = 0.08
    query = np.round(rng.uniform(-3.0, 3.0, (3000, 3)), 2)
    axes = np.eye(3)[rng.integers(0, 3, len(query))] * rng.choice([-1.0, 1.0], (len(query), 1))
    scale = rng.choice([1.0 - 2e-16, 1.0 - 1e-16, 1.0, 1.0 + 1e-16, 1.0 + 2e-16], (len(query), 1))
    ref = query + axes * radius * scale
    d = ref - query
    assert np.sum(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2] == radius**2) > 20
    expected = _tree_fraction(ref, query, radius)
    assert 0.0 < expected < 1.0
    assert near_fraction(ref, query, radius) == expected


def test_empty_inputs_and_the_wide_map_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(3)
    ref = rng.uniform(0.0, 2.0, (500, 3))
    query = rng.uniform(0.0, 2.0, (300, 3))
    assert np.isnan(near_fraction(ref[:0], query, 0.1))
    assert np.isnan(near_fraction(ref, query[:0], 0.1))
    grid = near_fraction(ref, query, 0.1)
    monkeypatch.setattr(odometry, "GRID_MAX_CELLS", 8)  # too wide for the grid: the k-d tree
    assert near_fraction(ref, query, 0.1) == grid == _tree_fraction(ref, query, 0.1)


def test_run_kiss_icp_fitness_is_the_tree_figure(monkeypatch: pytest.MonkeyPatch) -> None:
    """Through the adapter: the same poses and fitness as with the k-d tree (forced fallback)."""
    rng = np.random.default_rng(0)
    lo, hi = np.array([-3.0, -2.0, 0.0]), np.array([4.0, 3.0, 2.5])
    room = []
    for axis in range(3):
        for bound in (lo, hi):
            p = rng.uniform(lo, hi, (1500, 3))
            p[:, axis] = bound[axis]
            room.append(p)
    pillar = rng.uniform([1.8, -1.2, 0.0], [2.2, -0.8, 2.5], (1500, 3))
    pillar[:, 0] = np.where(rng.random(len(pillar)) < 0.5, 1.8, 2.2)
    world = np.concatenate([*room, pillar])
    sweeps = []
    for k in range(5):
        T = np.eye(4)
        T[:3, 3] = (0.15 * k, 0.05 * k, 0.0)
        pts = world - T[:3, 3] + rng.normal(0.0, 0.005, world.shape)
        n = len(pts)
        sweeps.append(
            Sweep(k, float(k), k - 0.5, k + 0.5, (k, k + 1), pts, np.zeros((n, 3)), np.zeros(n), T)
        )
    grid = run_kiss_icp(sweeps, KissConfig())
    monkeypatch.setattr(odometry, "GRID_MAX_CELLS", 0)
    tree = run_kiss_icp(sweeps, KissConfig())
    assert np.isnan(grid.fitness[0]) and np.isnan(tree.fitness[0])
    assert grid.fitness[1:] == tree.fitness[1:]
    assert all(0.5 < f <= 1.0 for f in grid.fitness[1:])
    assert all(np.array_equal(a, b) for a, b in zip(grid.poses, tree.poses, strict=True))
