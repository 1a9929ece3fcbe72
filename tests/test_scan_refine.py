"""The 2D ICP's grid neighbours against brute force (muqi_graph.frontend.scan_refine)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from muqi_graph.frontend.scan_refine import MAX_GATE, LineMap, _nearest, icp, line_normals


def _scan_like(seed: int) -> np.ndarray:
    """Points (K, 2) of two noisy walls and some clutter, a few metres across."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 4, 150)
    wall_a = np.column_stack([t, 0.002 * rng.standard_normal(150)])
    wall_b = np.column_stack([3 + 0.002 * rng.standard_normal(100), rng.uniform(0, 3, 100)])
    clutter = rng.uniform(-1, 5, (40, 2))
    return np.concatenate([wall_a, wall_b, clutter])


@pytest.mark.parametrize("gate", [0.02, 0.1, 0.17, MAX_GATE])
def test_grid_nearest_is_the_nearest_within_the_gate(gate: float) -> None:
    pts = _scan_like(0)
    lines = LineMap.of([pts])
    rng = np.random.default_rng(1)
    queries = np.concatenate([pts + rng.normal(0, 0.1, pts.shape), rng.uniform(-2, 6, (300, 2))])
    d, j = cKDTree(pts).query(queries, distance_upper_bound=gate)
    ox, oy = lines.origin
    for q, (dist, idx) in enumerate(zip(d, j)):
        got = _nearest(
            *queries[q], lines.points, ox, oy, lines.rows, lines.start, lines.order, gate
        )
        assert got == (idx if np.isfinite(dist) else -1), (q, got, idx, dist)


def test_line_normals_are_those_of_the_nearest_neighbours() -> None:
    """Normals and on-a-line flags as from each point's 5 nearest by a k-d tree."""
    pts = _scan_like(2)
    normals, good = line_normals(pts)
    d, idx = cKDTree(pts).query(pts, k=5)
    for q in range(len(pts)):
        c = pts[idx[q]] - pts[idx[q]].mean(axis=0)
        w, v = np.linalg.eigh(c.T @ c / 5)
        on_line = np.sqrt(max(w[0], 0)) < 0.3 * np.sqrt(w[1]) and d[q, -1] < 1.0
        assert good[q] == on_line, q
        if on_line:
            assert abs(abs(normals[q] @ v[:, 0]) - 1) < 1e-9, q
    assert good[:250].mean() > 0.9


def test_icp_refuses_a_gate_wider_than_the_grid_allows() -> None:
    lines = LineMap.of([_scan_like(3)])
    with pytest.raises(ValueError, match="MAX_GATE"):
        icp(lines, _scan_like(3), np.zeros(3), gate=MAX_GATE + 0.1)
